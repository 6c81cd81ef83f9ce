//! The synthetic benchmark: deterministic per seed, written scenes load back, and the set has
//! the statistics of the paper's Table I.

use ecmsim::generate::{GenerateConfig, WORKING_DISTANCE_MM, generate_scene, generate_set};
use ecmsim::scene::SceneSet;
use ecmsim::stats::MeanStd;
use rayon::prelude::*;

#[test]
fn same_seed_same_bytes_other_seed_other_scenes() {
    let cfg = GenerateConfig {
        count: 3,
        test: 1,
        seed: 11,
        ..GenerateConfig::default()
    };
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    generate_set(&cfg, a.path(), || {}).unwrap();
    generate_set(&cfg, b.path(), || {}).unwrap();
    for name in [
        "manifest.toml",
        "scene-000/points.ply",
        "scene-002/trajectory.txt",
        "scene-001/scene.toml",
    ] {
        let (x, y) = (
            std::fs::read(a.path().join(name)).unwrap(),
            std::fs::read(b.path().join(name)).unwrap(),
        );
        assert!(x == y, "{name} differs between two runs with the same seed");
    }
    let other = generate_scene(
        &GenerateConfig {
            seed: 12,
            ..cfg.clone()
        },
        0,
    );
    let same = generate_scene(&cfg, 0);
    assert_ne!(other.points.positions.len(), same.points.positions.len());

    let set = SceneSet::load(a.path()).unwrap();
    assert_eq!(set.scenes.len(), 3);
    assert_eq!(set.split("train").unwrap(), vec![0, 1]);
    assert_eq!(set.split("test").unwrap(), vec![2]);
    assert_eq!(set.scenes[0].cloud.len(), same.points.positions.len());
}

#[test]
fn final_view_is_fixed_by_the_instrument_tips() {
    for i in 0..10 {
        let g = generate_scene(&GenerateConfig::default(), i);
        let end = g.trajectory.endpoint();
        let aim = g.tips.iter().sum::<nalgebra::Vector3<f64>>() / g.tips.len() as f64;
        let in_camera = end.inverse_transform_point(&aim.into());
        // The tips' midpoint sits on the optical axis at the working distance, up to the hand
        // noise the generator adds (well inside the 2 mm success radius).
        assert!(
            in_camera.x.abs() < 1.5 && in_camera.y.abs() < 1.5,
            "scene {i}: {in_camera:?}"
        );
        assert!(
            (in_camera.z - WORKING_DISTANCE_MM).abs() < 2.0,
            "scene {i}: {in_camera:?}"
        );
        // Horizon level: the camera's x axis is horizontal.
        let x_axis = end.rotation * nalgebra::Vector3::x();
        assert!(x_axis.z.abs() < 0.05, "scene {i}: {x_axis:?}");
    }
}

#[test]
fn benchmark_matches_table_one() {
    let cfg = GenerateConfig::default();
    let rows: Vec<(f64, f64, f64, usize)> = (0..cfg.count)
        .into_par_iter()
        .map(|i| {
            let g = generate_scene(&cfg, i);
            (
                g.points.positions.len() as f64 / 1e5,
                g.trajectory.path_length(),
                g.trajectory.duration(),
                g.trajectory.len(),
            )
        })
        .collect();
    let col = |k: usize| MeanStd::of(&rows.iter().map(|r| [r.0, r.1, r.2][k]).collect::<Vec<_>>());
    let (points, distance, duration) = (col(0), col(1), col(2));
    // Paper, total row: 1.91±0.50 ×1e5 points, 8.23±4.25 mm, 0.49±0.28 s.
    assert!(
        (points.mean - 1.91).abs() < 0.1 && (points.std - 0.50).abs() < 0.12,
        "points {points}"
    );
    assert!(
        (distance.mean - 8.23).abs() < 0.8 && (distance.std - 4.25).abs() < 1.0,
        "distance {distance}"
    );
    assert!(
        (duration.mean - 0.49).abs() < 0.06 && (duration.std - 0.28).abs() < 0.08,
        "duration {duration}"
    );
    assert!(
        rows.iter().all(|r| r.3 >= 5),
        "every raw trajectory has several frames"
    );
}
