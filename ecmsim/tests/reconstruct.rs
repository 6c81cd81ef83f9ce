//! Reconstruction on rendered clips of generated scenes: the camera path (ATE against the
//! generator's trajectory) and the cloud (chamfer distance to the generator's cloud).

mod common;

use ecmsim::reconstruct::eval::{chamfer, trajectory_error, transformed};
use ecmsim::reconstruct::{ReconstructConfig, reconstruct};
use ecmsim::render::CpuRenderer;
use ecmsim::rgbd::{DepthNoise, RgbdClip, write_scene_clip};
use ecmsim::scene::SceneSet;

fn run(noise: Option<&DepthNoise>) -> (ecmsim::reconstruct::eval::TrajectoryError, (f64, f64), usize) {
    let set = SceneSet::load(common::scene_set()).unwrap();
    let scene = &set.scenes[0];
    let dir = tempfile::tempdir().unwrap();
    let mut renderer = CpuRenderer::new(320, 256);
    let frames = write_scene_clip(scene, &mut renderer, noise, dir.path()).unwrap();
    let clip = RgbdClip::open(dir.path(), None).unwrap();
    assert_eq!(clip.frames.len(), frames);
    let r = reconstruct(&clip, &ReconstructConfig::default(), |_| {}).unwrap();
    // The reconstruction's world is the first camera's: compare in the generator's world.
    let truth_cloud: Vec<[f32; 3]> = (0..scene.cloud.len()).map(|i| scene.cloud.position(i)).collect();
    let ours = transformed(&r.positions, &scene.trajectory.poses[0]);
    let e = trajectory_error(&r.trajectory.poses, &scene.trajectory.poses);
    for f in &r.frames {
        eprintln!(
            "frame {} residual {:.3} inliers {:.3} it {}",
            f.frame, f.residual_mm, f.inlier_ratio, f.iterations
        );
    }
    (e, chamfer(&ours, &truth_cloud), r.positions.len())
}

#[test]
fn clean_depth_gives_the_generators_path() {
    let (e, (ours_to_truth, truth_to_ours), n) = run(None);
    eprintln!("clean: {e:?}, chamfer {ours_to_truth:.3} / {truth_to_ours:.3} mm, {n} points");
    assert!(e.ate_rmse_mm <= 0.5, "{e:?}");
}

#[test]
fn noisy_depth_stays_within_2_mm() {
    let (e, (ours_to_truth, truth_to_ours), n) = run(Some(&DepthNoise::default()));
    eprintln!("noisy: {e:?}, chamfer {ours_to_truth:.3} / {truth_to_ours:.3} mm, {n} points");
    assert!(e.ate_rmse_mm <= 2.0, "{e:?}");
}

/// The parallel parts (ICP's chunked sums, the two pipeline lanes) give the same bytes on one
/// thread as on four, and a model rebuilt only every third frame still tracks the path.
#[test]
fn the_result_does_not_depend_on_threads_and_a_stale_model_still_tracks() {
    let set = SceneSet::load(common::scene_set()).unwrap();
    let scene = &set.scenes[0];
    let dir = tempfile::tempdir().unwrap();
    write_scene_clip(scene, &mut CpuRenderer::new(160, 128), None, dir.path()).unwrap();
    let clip = RgbdClip::open(dir.path(), None).unwrap();
    let on = |threads: usize, cfg: &ReconstructConfig| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| reconstruct(&clip, cfg, |_| {}).unwrap())
    };
    let cfg = ReconstructConfig::default();
    let (one, four) = (on(1, &cfg), on(4, &cfg));
    // Every rotation is a unit quaternion (a trajectory file with one that is not is rejected).
    for p in &one.trajectory.poses {
        let q = p.rotation.quaternion();
        assert!((q.norm() - 1.0).abs() < 1e-12, "|q| = {}", q.norm());
    }
    assert_eq!(one.positions, four.positions);
    assert_eq!(one.colors, four.colors);
    assert_eq!(one.trajectory.poses, four.trajectory.poses);
    let stale = on(
        2,
        &ReconstructConfig {
            model_every: 3,
            ..cfg
        },
    );
    let e = trajectory_error(&stale.trajectory.poses, &scene.trajectory.poses);
    assert!(e.ate_rmse_mm <= 0.5, "{e:?}");
    assert_ne!(
        stale.trajectory.poses, one.trajectory.poses,
        "model_every changed nothing"
    );
}
