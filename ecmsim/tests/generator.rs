//! The synthetic benchmark: deterministic per seed, written scenes load back, and the set has
//! the statistics of the paper's Table I.

use ecmsim::generate::{GenerateConfig, generate_scene, generate_set};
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
fn the_val_split_has_a_stream_of_its_own_and_changes_no_other_scene() {
    let base = GenerateConfig {
        count: 3,
        test: 1,
        seed: 11,
        points: (2e4, 1e3),
        ..GenerateConfig::default()
    };
    let with_val = GenerateConfig {
        val: 2,
        ..base.clone()
    };
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    generate_set(&base, a.path(), || {}).unwrap();
    generate_set(&with_val, b.path(), || {}).unwrap();
    for name in [
        "scene-000/points.ply",
        "scene-001/trajectory.txt",
        "scene-002/points.ply",
    ] {
        assert!(
            std::fs::read(a.path().join(name)).unwrap() == std::fs::read(b.path().join(name)).unwrap(),
            "{name} changed when the val split was added"
        );
    }
    let set = SceneSet::load(b.path()).unwrap();
    assert_eq!(set.split("train").unwrap(), vec![0, 1]);
    assert_eq!(set.split("test").unwrap(), vec![2]);
    assert_eq!(set.split("val").unwrap(), vec![3, 4]);
    let names: Vec<&str> = set.scenes.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(
        names,
        ["scene-000", "scene-001", "scene-002", "val-000", "val-001"]
    );
    // Not the scene a larger set would have at that index, nor another val scene.
    let bigger = generate_scene(
        &GenerateConfig {
            count: 4,
            ..base.clone()
        },
        3,
    );
    let (v0, v1) = (generate_scene(&with_val, 3), generate_scene(&with_val, 4));
    assert_ne!(bigger.points.positions, v0.points.positions);
    assert_ne!(v0.points.positions, v1.points.positions);
    assert_eq!(set.scenes[3].cloud.len(), v0.points.positions.len());
}

#[test]
fn final_view_is_the_view_rules_fixed_point() {
    use ecmsim::episode::{EpisodeConfig, Task};
    use ecmsim::generate::{GOAL_TOLERANCE, RuleCamera};
    use ecmsim::view_goal::{WORKING_DISTANCE_MM, correction};
    use nalgebra::Vector3;
    let summary_redraws: usize = (0..12)
        .map(|i| {
            let g = generate_scene(&GenerateConfig::default(), i);
            let (tips, redraws) = (g.tips.clone(), g.redraws);
            let meta = g.meta.clone();
            let scene = g.into_scene(format!("scene-{i:03}"));
            let goal = *Task::new(&scene, &EpisodeConfig::default()).unwrap().goal();
            let mut camera = RuleCamera::new(
                scene.cloud.clone(),
                &meta.intrinsics,
                meta.near as f32,
                meta.far as f32,
            );
            // The scored goal's own view asks for (almost) no correction...
            let e = camera.estimate(&goal, tips.len(), "goal").unwrap();
            let (mm, rad) = correction(&e);
            assert!(
                mm < GOAL_TOLERANCE && rad.to_degrees() < GOAL_TOLERANCE,
                "scene {i}: the rule moves the goal by {mm:.3} mm / {:.3}°",
                rad.to_degrees()
            );
            // ...and that view is what the rule says in words: the true tips' mean (the jaw ends'
            // midpoints) near the image centre at about the working distance — the rule's tip is
            // the visible distal end, a few mm up the jaws towards the camera — and the shafts
            // entering from the bottom edge.
            let aim = tips.iter().sum::<Vector3<f64>>() / tips.len() as f64;
            let p = goal.inverse_transform_point(&aim.into());
            assert!(p.x.abs() < 2.0 && p.y.abs() < 2.0, "scene {i}: aim at {p:?}");
            assert!((p.z - WORKING_DISTANCE_MM).abs() < 4.0, "scene {i}: aim at {p:?}");
            let down: Vector3<f64> = e.shafts.iter().sum();
            let angle = down.y.atan2(down.x).to_degrees();
            assert!(
                (angle - 90.0).abs() < 1.0,
                "scene {i}: shafts point {angle:.1}° from image right"
            );
            // The expert starts with the rule computable too.
            camera
                .estimate(&scene.trajectory.poses[0], tips.len(), "start")
                .unwrap();
            redraws
        })
        .sum();
    // Redraws happen (a view without enough tissue, an instrument split in two) but are rare.
    assert!(summary_redraws <= 6, "{summary_redraws} redraws in 12 scenes");
}

#[test]
fn splits_include_test_large_and_the_summary_counts_redraws() {
    let cfg = GenerateConfig {
        count: 6,
        test: 2,
        test_large: 3,
        seed: 3,
        points: (4e4, 1e4),
        ..GenerateConfig::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let summary = generate_set(&cfg, dir.path(), || {}).unwrap();
    let redraws: usize = (0..6).map(|i| generate_scene(&cfg, i).redraws).sum();
    assert_eq!(summary.redraws, redraws);
    let set = SceneSet::load(dir.path()).unwrap();
    assert_eq!(set.split("train").unwrap(), vec![0]);
    assert_eq!(set.split("test").unwrap(), vec![1, 2]);
    assert_eq!(set.split("test-large").unwrap(), vec![3, 4, 5]);
    assert_eq!(set.manifest.format, ecmsim::scene::SCENE_SET_FORMAT);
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
