//! TUM RGB-D files read as TUM defines them: groundtruth.txt in metres at its own rate, paired
//! with the frames by time (associate.py's rule), our writer's metres reading back, a file in
//! millimetres refused; and frames whose images cannot be used skipped with their file and
//! reason, within `--max-skipped`.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use ecmsim::pose::{Pose, pose_to_tum};
use ecmsim::reconstruct::checks::Skip;
use ecmsim::reconstruct::eval::trajectory_error;
use ecmsim::reconstruct::{ReconstructConfig, reconstruct};
use ecmsim::render::CpuRenderer;
use ecmsim::rgbd::{RgbdClip, RgbdError, read_groundtruth, write_clip, write_scene_clip};
use ecmsim::scene::SceneSet;
use ecmsim::trajectory::Trajectory;

fn ecmsim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ecmsim"))
        .args(args)
        .env("RUST_LOG", "warn")
        .env("ECMSIM_SKIP_GPU_TESTS", "1")
        .output()
        .expect("the ecmsim binary runs")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Scene 0 of the test set rendered at 160×128 into `dir`, and the scene's true poses.
fn rendered(dir: &Path) -> (RgbdClip, Vec<Pose>) {
    let set = SceneSet::load(common::scene_set()).unwrap();
    let scene = &set.scenes[0];
    write_scene_clip(scene, &mut CpuRenderer::new(160, 128), None, dir).unwrap();
    (RgbdClip::open(dir, None).unwrap(), scene.trajectory.poses.clone())
}

/// The pose at time `t` of the path through `poses` at `times` (linear in position, slerp in
/// rotation; held beyond the ends).
fn pose_at(times: &[f64], poses: &[Pose], t: f64) -> Pose {
    let n = times.len();
    if t <= times[0] {
        return poses[0];
    }
    if t >= times[n - 1] {
        return poses[n - 1];
    }
    let k = times.partition_point(|&x| x <= t) - 1;
    let a = (t - times[k]) / (times[k + 1] - times[k]);
    poses[k].lerp_slerp(&poses[k + 1], a)
}

fn write_depth16(path: &Path, w: u32, h: u32, values: &[u16]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut enc = png::Encoder::new(file, w, h);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_be_bytes()).collect();
    enc.write_header().unwrap().write_image_data(&bytes).unwrap();
}

fn write_grey8(path: &Path, w: u32, h: u32, values: &[u8]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut enc = png::Encoder::new(file, w, h);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(values).unwrap();
}

/// A folder as a TUM sequence is: frames at 30 Hz named by their stamps, depth ±9 ms from RGB,
/// no associations.txt, no intrinsics.toml, and groundtruth.txt in metres at 100 Hz on stamps
/// of its own. The frames' images show the true pose at their depth stamps.
#[test]
fn a_tum_sequence_pairs_its_100_hz_groundtruth_by_time() {
    let root = tempfile::tempdir().unwrap();
    let (clip, truth) = rendered(&root.path().join("render"));
    let n = clip.frames.len();
    assert_eq!(n, truth.len());
    let tum = root.path().join("rgbd_dataset_freiburg1_xyz");
    for sub in ["rgb", "depth"] {
        std::fs::create_dir_all(tum.join(sub)).unwrap();
    }
    let start = 1_305_031_102.175_304;
    let rgb_t: Vec<f64> = (0..n).map(|i| start + i as f64 / 30.0).collect();
    let depth_t: Vec<f64> = (0..n)
        .map(|i| rgb_t[i] + if i % 2 == 0 { 0.009 } else { -0.009 })
        .collect();
    let (mut rgb_list, mut depth_list) = (
        String::from("# color images\n# file: 'rgbd_dataset_freiburg1_xyz.bag'\n# timestamp filename\n"),
        String::from("# depth maps\n# file: 'rgbd_dataset_freiburg1_xyz.bag'\n# timestamp filename\n"),
    );
    for (i, f) in clip.frames.iter().enumerate() {
        let (r, d) = (format!("{:.6}.png", rgb_t[i]), format!("{:.6}.png", depth_t[i]));
        std::fs::copy(&f.rgb, tum.join("rgb").join(&r)).unwrap();
        std::fs::copy(&f.depth, tum.join("depth").join(&d)).unwrap();
        rgb_list.push_str(&format!("{:.6} rgb/{r}\n", rgb_t[i]));
        depth_list.push_str(&format!("{:.6} depth/{d}\n", depth_t[i]));
    }
    std::fs::write(tum.join("rgb.txt"), rgb_list).unwrap();
    std::fs::write(tum.join("depth.txt"), depth_list).unwrap();
    // 100 Hz, starting 12.3 ms before the first depth frame, so no stamp is a frame's.
    let gt_t: Vec<f64> = (0..)
        .map(|k| depth_t[0] - 0.0123 + 0.01 * k as f64)
        .take_while(|&t| t <= depth_t[n - 1] + 0.02)
        .collect();
    let gt_poses: Vec<Pose> = gt_t.iter().map(|&t| pose_at(&depth_t, &truth, t)).collect();
    let mut gt = String::from(
        "# ground truth trajectory\n# file: 'rgbd_dataset_freiburg1_xyz.bag'\n# timestamp tx ty tz qx qy qz qw\n",
    );
    for (t, p) in gt_t.iter().zip(&gt_poses) {
        let (x, q) = pose_to_tum(p);
        gt.push_str(&format!(
            "{t:.4} {:.7} {:.7} {:.7} {:.7} {:.7} {:.7} {:.7}\n",
            x[0] / 1000.0,
            x[1] / 1000.0,
            x[2] / 1000.0,
            q[0],
            q[1],
            q[2],
            q[3]
        ));
    }
    std::fs::write(tum.join("groundtruth.txt"), gt).unwrap();
    let intrinsics = root.path().join("camera.toml");
    std::fs::copy(root.path().join("render/intrinsics.toml"), &intrinsics).unwrap();

    // The layout reads as TUM's: every depth frame with its RGB frame, the ground truth in mm.
    let opened = RgbdClip::open(&tum, Some(&intrinsics)).unwrap();
    assert_eq!(opened.frames.len(), n);
    for (i, f) in opened.frames.iter().enumerate() {
        assert!((f.rgb_time - rgb_t[i]).abs() < 1e-6 && (f.depth_time - depth_t[i]).abs() < 1e-6);
    }
    let read = opened.groundtruth.as_ref().unwrap();
    assert_eq!(read.len(), gt_t.len());
    let off = (read.poses[7].translation.vector - gt_poses[7].translation.vector).norm();
    assert!(off < 1e-3, "{off} mm after the metres are read");

    // Without --intrinsics, the error says where the camera goes.
    let out = ecmsim(&[
        "reconstruct",
        "--rgbd",
        s(&tum),
        "--out",
        s(&root.path().join("x")),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--intrinsics"), "{err}");

    let scene = root.path().join("scene");
    let out = ecmsim(&[
        "reconstruct",
        "--rgbd",
        s(&tum),
        "--intrinsics",
        s(&intrinsics),
        "--out",
        s(&scene),
        "--json",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["skipped"], 0, "{err}");
    assert_eq!(json["groundtruth_paired"], n as u64, "{err}");
    assert!(
        err.contains(&format!(
            "{n} of {n} kept frames paired with a groundtruth.txt pose within 20 ms"
        )),
        "{err}"
    );
    let printed = json["trajectory_error"]["ate_rmse_mm"].as_f64().expect("an ATE");
    assert!(err.contains(&format!("ATE RMSE {printed:.3} mm")), "{err}");

    // The same ATE from the reconstruction's trajectory and the ground-truth stamp nearest each
    // frame; and, since that stamp is at most 5 ms from the frame's, nearly the ATE against the
    // clip's true poses themselves.
    let ours = Trajectory::read_tum(&scene.join("trajectory.txt")).unwrap();
    assert_eq!(ours.len(), n);
    let nearest: Vec<Pose> = ours
        .timestamps
        .iter()
        .map(|&t| {
            let k = (0..gt_t.len())
                .min_by(|&a, &b| (gt_t[a] - t).abs().total_cmp(&(gt_t[b] - t).abs()))
                .unwrap();
            assert!((gt_t[k] - t).abs() <= 0.0051);
            gt_poses[k]
        })
        .collect();
    let expected = trajectory_error(&ours.poses, &nearest).ate_rmse_mm;
    assert!((printed - expected).abs() < 1e-4, "{printed} vs {expected} mm");
    let exact = trajectory_error(&ours.poses, &truth).ate_rmse_mm;
    eprintln!("ATE printed {printed:.4} mm, against the true poses {exact:.4} mm");
    assert!(printed < 1.0, "{printed} mm");
    assert!((printed - exact).abs() < 0.1, "{printed} vs {exact} mm");
}

/// What our writer writes is in metres, and reads back to the same poses in mm.
#[test]
fn our_groundtruth_is_in_metres_and_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let poses: Vec<Pose> = (0..4)
        .map(|i| {
            ecmsim::pose::pose_from_tum(
                [4.25 + 0.137 * i as f64, 5.2, 53.3 - 0.01 * i as f64],
                [-0.622494924, 0.779421931, 0.039062546, 0.058954565],
                1e-6,
            )
            .unwrap()
        })
        .collect();
    let traj = Trajectory {
        timestamps: (0..4).map(|i| 30.13 + i as f64 / 30.0).collect(),
        poses,
    };
    let k = ecmsim::rgbd::RgbdIntrinsics {
        depth_units_per_mm: 5.0,
        intrinsics: ecmsim::camera::Intrinsics {
            fx: 20.0,
            fy: 20.0,
            cx: 7.5,
            cy: 5.5,
            width: 16,
            height: 12,
        },
    };
    let rgb = vec![vec![128u8; 16 * 12 * 3]; 4];
    let depth = vec![vec![50.0f32; 16 * 12]; 4];
    write_clip(dir.path(), &k, &traj, &rgb, &depth).unwrap();
    let text = std::fs::read_to_string(dir.path().join("groundtruth.txt")).unwrap();
    let first: Vec<f64> = text
        .lines()
        .find(|l| !l.starts_with('#'))
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(
        (first[1] - 0.00425).abs() < 1e-12 && (first[3] - 0.0533).abs() < 1e-12,
        "{text}"
    );
    assert!(text.contains("metres"), "{text}");
    let clip = RgbdClip::open(dir.path(), None).unwrap();
    let back = clip.groundtruth.unwrap();
    assert_eq!(back.timestamps.len(), 4);
    for (a, b) in back.poses.iter().zip(&traj.poses) {
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-6);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-8);
    }
    for (a, b) in back.timestamps.iter().zip(&traj.timestamps) {
        assert!((a - b).abs() < 1e-6);
    }
}

/// A groundtruth.txt in millimetres (what ecmsim wrote before) is refused, not read 1000× off.
#[test]
fn a_groundtruth_in_millimetres_is_refused() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("clip");
    rendered(&dir);
    let mm = "# timestamp tx ty tz qx qy qz qw (world_from_camera, mm)\n\
              30.130518 4.265766092 5.199572618 53.334028361 -0.622494924 0.779421931 0.039062546 0.058954565\n\
              30.163851 4.373329430 5.264781388 53.427759190 -0.625926230 0.776940622 0.039473862 0.054967615\n";
    let gt = dir.join("groundtruth.txt");
    std::fs::write(&gt, mm).unwrap();
    match read_groundtruth(&gt) {
        Err(RgbdError::GroundtruthUnits { path, message }) => {
            assert_eq!(path, gt);
            assert!(
                message.contains("millimetres") && message.contains("53.9 m from the origin"),
                "{message}"
            );
        }
        other => panic!("{other:?}"),
    }
    let out_dir = root.path().join("scene");
    let out = ecmsim(&["reconstruct", "--rgbd", s(&dir), "--out", s(&out_dir)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("groundtruth.txt") && err.contains("likely in millimetres"),
        "{err}"
    );
    assert!(!out_dir.exists());
}

/// A truncated PNG, a frame of another size and an 8-bit depth frame are skipped, each with
/// its file and reason; past `--max-skipped`, the clear error and nothing written.
#[test]
fn unusable_frames_are_skipped_with_their_reasons() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("clip");
    let (clip, _) = rendered(&dir);
    let n = clip.frames.len();
    assert!(n >= 10, "{n} frames");
    let (truncated, resized, eight_bit) = (2, 5, 8);
    let bytes = std::fs::read(&clip.frames[truncated].rgb).unwrap();
    std::fs::write(&clip.frames[truncated].rgb, &bytes[..bytes.len() / 2]).unwrap();
    write_depth16(&clip.frames[resized].depth, 80, 64, &vec![250; 80 * 64]);
    write_grey8(&clip.frames[eight_bit].depth, 160, 128, &vec![50; 160 * 128]);
    let expected: [(usize, &PathBuf, &str); 3] = [
        (truncated, &clip.frames[truncated].rgb, ""),
        (resized, &clip.frames[resized].depth, "80x64"),
        (eight_bit, &clip.frames[eight_bit].depth, "16-bit grey"),
    ];

    let scene = root.path().join("scene");
    let out = ecmsim(&[
        "reconstruct",
        "--rgbd",
        s(&dir),
        "--out",
        s(&scene),
        "--max-skipped",
        "0.4",
        "--json",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("(3 skipped)"), "{err}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["skipped"], 3);
    for (i, file, why) in expected {
        let named = format!(
            "frame {i} ({}) skipped: unusable image {}: ",
            clip.frames[i].depth.display(),
            file.display()
        );
        let line = err
            .lines()
            .find(|l| l.contains(&named))
            .unwrap_or_else(|| panic!("{named}: {err}"));
        assert!(line.contains(why), "{line}");
        let skip = &json["frames"][i]["skipped"];
        assert_eq!(skip["reason"], "image", "{skip}");
        assert_eq!(skip["file"], file.to_str().unwrap(), "{skip}");
        assert!(!skip["message"].as_str().unwrap().is_empty(), "{skip}");
    }
    let written = ecmsim::scene::Scene::load(&scene).unwrap();
    assert_eq!(written.trajectory.len(), n - 3);

    // 3 of n > 0.1: the error names them, and no scene folder is left.
    let refused = root.path().join("refused");
    let out = ecmsim(&[
        "reconstruct",
        "--rgbd",
        s(&dir),
        "--out",
        s(&refused),
        "--max-skipped",
        "0.1",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains(&format!("3 of {n} frames skipped")), "{err}");
    assert!(err.contains("16-bit grey") && err.contains("80x64"), "{err}");
    assert!(!refused.exists(), "a partial scene was written");
}

/// Garbage bytes where a PNG should be are one more unusable image, in the library too.
#[test]
fn garbage_bytes_are_a_skipped_frame() {
    let dir = tempfile::tempdir().unwrap();
    let (clip, _) = rendered(dir.path());
    std::fs::write(&clip.frames[3].depth, b"not a png at all, just bytes").unwrap();
    let r = reconstruct(&clip, &ReconstructConfig::default(), |_| {}).unwrap();
    match &r.frames[3].skipped {
        Some(Skip::Image { file, message }) => {
            assert_eq!(file, &clip.frames[3].depth);
            assert!(!message.is_empty());
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(r.kept.len(), clip.frames.len() - 1);
}
