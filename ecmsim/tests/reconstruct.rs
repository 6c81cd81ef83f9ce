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

/// A rendered clip of `scene` at 160×128 in `dir`, and its frames' depth and RGB files.
fn small_clip(scene: &ecmsim::scene::Scene, dir: &std::path::Path) -> RgbdClip {
    write_scene_clip(scene, &mut CpuRenderer::new(160, 128), None, dir).unwrap();
    RgbdClip::open(dir, None).unwrap()
}

fn write_depth(path: &std::path::Path, values: &[u16]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut enc = png::Encoder::new(file, 160, 128);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_be_bytes()).collect();
    enc.write_header().unwrap().write_image_data(&bytes).unwrap();
}

/// Frames with no depth, or with another scene's images, are skipped (in neither the scene nor
/// the trajectory), and the rest still give the generator's path.
#[test]
fn frames_without_depth_or_from_another_scene_are_skipped() {
    use ecmsim::reconstruct::checks::Skip;
    let set = SceneSet::load(common::scene_set()).unwrap();
    let (scene, other) = (&set.scenes[0], &set.scenes[1]);
    let (dir, other_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let clip = small_clip(scene, dir.path());
    let theirs = small_clip(other, other_dir.path());
    let n = clip.frames.len();
    assert!(n >= 8, "{n} frames");
    write_depth(&clip.frames[0].depth, &vec![0; 160 * 128]);
    let intruder = n / 2;
    for (mine, from) in [
        (&clip.frames[intruder].depth, &theirs.frames[intruder].depth),
        (&clip.frames[intruder].rgb, &theirs.frames[intruder].rgb),
    ] {
        std::fs::copy(from, mine).unwrap();
    }
    let r = reconstruct(&clip, &ReconstructConfig::default(), |_| {}).unwrap();
    assert!(matches!(
        r.frames[0].skipped,
        Some(Skip::Depth {
            measured_fraction: 0.0,
            ..
        })
    ));
    assert!(
        matches!(r.frames[intruder].skipped, Some(Skip::Alignment { .. })),
        "{:?}",
        r.frames[intruder]
    );
    let skipped: Vec<usize> = (0..n).filter(|&i| r.frames[i].skipped.is_some()).collect();
    assert_eq!(skipped, [0, intruder]);
    assert_eq!(r.kept.len(), n - 2);
    assert_eq!(r.trajectory.len(), n - 2);
    assert_eq!(r.trajectory.timestamps[0], clip.frames[1].depth_time);
    let truth: Vec<_> = r.kept.iter().map(|&i| scene.trajectory.poses[i]).collect();
    let e = trajectory_error(&r.trajectory.poses, &truth);
    assert!(e.ate_rmse_mm <= 0.5, "{e:?}");
}

/// Metres read as millimetres (a depth scale 1000 times too small, here ten) stop the run at the
/// first frame, with the scale that would fit; too many empty frames stop it at the end.
#[test]
fn a_wrong_depth_scale_and_too_many_bad_frames_are_errors() {
    use ecmsim::rgbd::RgbdError;
    let set = SceneSet::load(common::scene_set()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut clip = small_clip(&set.scenes[0], dir.path());
    let right = clip.camera.depth_units_per_mm;
    clip.camera.depth_units_per_mm = right / 10.0;
    let err = reconstruct(&clip, &ReconstructConfig::default(), |_| {}).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, RgbdError::DepthScale { frame: 0, .. }), "{text}");
    assert!(
        text.contains(&clip.frames[0].depth.display().to_string()),
        "{text}"
    );
    assert!(
        text.contains(&format!("with depth_units_per_mm = {right} ")),
        "{text}"
    );
    clip.camera.depth_units_per_mm = right;
    let n = clip.frames.len();
    for f in &clip.frames[..n / 3] {
        write_depth(&f.depth, &vec![0; 160 * 128]);
    }
    let mut seen = 0;
    let err = reconstruct(&clip, &ReconstructConfig::default(), |_| seen += 1).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, RgbdError::Frames { .. }), "{text}");
    assert!(
        text.contains(&format!("{} of {n} frames skipped", n / 3)),
        "{text}"
    );
    assert!(text.contains("no depth (every pixel 0 or NaN)"), "{text}");
    assert_eq!(seen, n, "every frame is reported before the run fails");
}

fn read_depth(path: &std::path::Path) -> Vec<u16> {
    let mut reader = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()))
        .read_info()
        .unwrap();
    let mut bytes = vec![0; reader.output_buffer_size().unwrap()];
    reader.next_frame(&mut bytes).unwrap();
    bytes
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect()
}

/// A patch matched 20 % too near in two neighbouring frames (a stereo matcher's wrong
/// disparities, which a similar view can repeat) floats in front of the tissue after fusion. The
/// view check, asking the stereo default's fraction of the depth maps to agree, drops it, because
/// the other frames see the tissue through it, and keeps most of the cloud. The statistical outlier test is off here: on this
/// small clip it removes a one-frame patch itself, which it does not on the stereo clips.
#[test]
fn points_that_other_frames_contradict_are_dropped_by_the_view_check() {
    use ecmsim::reconstruct::views::{STEREO_MIN_AGREEMENT, ViewCheck};
    let set = SceneSet::load(common::scene_set()).unwrap();
    let scene = &set.scenes[0];
    let dir = tempfile::tempdir().unwrap();
    let clip = small_clip(scene, dir.path());
    let wrong = [clip.frames.len() / 2, clip.frames.len() / 2 + 1];
    for &f in &wrong {
        let mut depth = read_depth(&clip.frames[f].depth);
        // The top of the view, which is tissue (the instruments enter from the bottom edge).
        for y in 4..34 {
            for x in 60..100 {
                depth[y * 160 + x] = (f64::from(depth[y * 160 + x]) * 0.8) as u16;
            }
        }
        write_depth(&clip.frames[f].depth, &depth);
    }
    let truth: Vec<[f64; 3]> = (0..scene.cloud.len())
        .map(|i| scene.cloud.position(i).map(f64::from))
        .collect();
    let truth: kiddo::ImmutableKdTree<f64, 3> = kiddo::ImmutableKdTree::new_from_slice(&truth);
    let floating = |min_agreement: f64| {
        let cfg = ReconstructConfig {
            outlier_std: 1e9,
            views: ViewCheck {
                min_agreement,
                ..ViewCheck::default()
            },
            ..ReconstructConfig::default()
        };
        let r = reconstruct(&clip, &cfg, |_| {}).unwrap();
        assert!(
            wrong.iter().all(|&f| r.frames[f].skipped.is_none()),
            "the frames themselves are kept"
        );
        let world = transformed(&r.positions, &scene.trajectory.poses[0]);
        let far = world
            .iter()
            .filter(|p| {
                truth
                    .nearest_one::<kiddo::SquaredEuclidean>(&p.map(f64::from))
                    .distance
                    > 2.0 * 2.0
            })
            .count();
        (far, r.positions.len(), r.unconfirmed_removed)
    };
    let (far_off, n_off, removed_off) = floating(0.0);
    let (far_on, n_on, removed_on) = floating(STEREO_MIN_AGREEMENT);
    eprintln!("off: {far_off} of {n_off} points > 2 mm off; on: {far_on} of {n_on} ({removed_on} removed)");
    assert_eq!(removed_off, 0);
    assert!(far_off > 1000, "the patch should float: {far_off} points");
    assert!(
        far_on * 20 < far_off,
        "{far_on} of {far_off} floating points left"
    );
    // The fraction also drops what too few frames see at all (the clip's periphery): a fifth of
    // this clip, the price docs/rgbd.md states for stereo's default.
    assert!(
        n_on as f64 >= 0.75 * n_off as f64,
        "{n_on} of {n_off} points kept"
    );
}
