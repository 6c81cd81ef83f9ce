//! The TUM RGB-D layout: a written clip reads back (frames, depth to its quantum, ground truth,
//! masks); bad clips get typed errors naming the file.

use ecmsim::camera::Intrinsics;
use ecmsim::pose::pose_from_tum;
use ecmsim::rgbd::{RgbdClip, RgbdError, RgbdIntrinsics, write_clip};
use ecmsim::trajectory::Trajectory;

fn camera() -> RgbdIntrinsics {
    RgbdIntrinsics {
        depth_units_per_mm: 5.0,
        intrinsics: Intrinsics {
            fx: 20.0,
            fy: 20.0,
            cx: 7.5,
            cy: 5.5,
            width: 16,
            height: 12,
        },
    }
}

fn write_sample(dir: &std::path::Path) -> (Trajectory, Vec<Vec<u8>>, Vec<Vec<f32>>) {
    let poses = (0..3)
        .map(|i| pose_from_tum([i as f64, 0.5, -2.0], [0.0, 0.0, 0.0, 1.0], 1e-6).unwrap())
        .collect();
    let traj = Trajectory {
        timestamps: vec![0.0, 1.0 / 30.0, 2.0 / 30.0],
        poses,
    };
    let px = 16 * 12;
    let rgb: Vec<Vec<u8>> = (0..3)
        .map(|f| (0..px * 3).map(|i| ((i * 7 + f * 31) % 256) as u8).collect())
        .collect();
    // Depths off the 0.2 mm grid, one empty pixel, one beyond 16 bits.
    let depth: Vec<Vec<f32>> = (0..3)
        .map(|f| {
            let mut d: Vec<f32> = (0..px).map(|i| 40.0 + (i + f) as f32 * 0.137).collect();
            d[5] = 0.0;
            d[6] = 20_000.0;
            d
        })
        .collect();
    write_clip(dir, &camera(), &traj, &rgb, &depth).unwrap();
    (traj, rgb, depth)
}

#[test]
fn a_written_clip_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let (traj, rgb, depth) = write_sample(dir.path());
    let clip = RgbdClip::open(dir.path(), None).unwrap();
    assert_eq!(clip.camera, camera());
    assert_eq!(clip.frames.len(), 3);
    let gt = clip.groundtruth.as_ref().expect("groundtruth.txt");
    assert_eq!(gt.len(), 3);
    assert!((gt.poses[2].translation.vector.x - 2.0).abs() < 1e-9);
    for (i, f) in clip.frames.iter().enumerate() {
        assert!((f.rgb_time - traj.timestamps[i]).abs() < 1e-6 && f.rgb_time == f.depth_time);
        let images = clip.read_frame(i).unwrap();
        let (r, d, m) = (images.rgb, images.depth_mm, images.mask);
        assert_eq!(r, rgb[i]);
        assert!(m.is_none());
        for (j, (&got, &want)) in d.iter().zip(&depth[i]).enumerate() {
            match j {
                5 | 6 => assert_eq!(got, 0.0, "no measurement"),
                _ => assert!((got - want).abs() <= 0.1 + 1e-4, "pixel {j}: {got} vs {want}"),
            }
        }
    }
    // A mask beside a frame is found by the RGB file's name.
    std::fs::create_dir_all(dir.path().join("mask")).unwrap();
    let name = clip.frames[1].rgb.file_name().unwrap().to_owned();
    let mut mask = vec![0u8; 16 * 12 * 3];
    mask[3 * 17] = 255;
    ecmsim::picture::write_rgb_png(&dir.path().join("mask").join(name), 16, 12, &mask).unwrap();
    let clip = RgbdClip::open(dir.path(), None).unwrap();
    let m = clip.read_frame(1).unwrap().mask.expect("mask");
    assert_eq!(m.iter().filter(|&&x| x).count(), 1);
    assert!(m[17]);
}

#[test]
fn frames_pair_by_nearest_time_or_by_an_associations_file() {
    let dir = tempfile::tempdir().unwrap();
    write_sample(dir.path());
    // Depth 12 ms late pairs with its RGB frame; a depth frame 30 ms from any RGB frame is dropped.
    let late = "0.012000 depth/0.000000.png\n0.033333 depth/0.033333.png\n0.100000 depth/0.066667.png\n";
    std::fs::write(dir.path().join("depth.txt"), late).unwrap();
    let clip = RgbdClip::open(dir.path(), None).unwrap();
    let times: Vec<(f64, f64)> = clip.frames.iter().map(|f| (f.rgb_time, f.depth_time)).collect();
    assert_eq!(times, vec![(0.0, 0.012), (0.033333, 0.033333)]);
    std::fs::write(
        dir.path().join("associations.txt"),
        "# rgb depth\n0.0 rgb/0.000000.png 0.5 depth/0.066667.png\n",
    )
    .unwrap();
    let clip = RgbdClip::open(dir.path(), None).unwrap();
    assert_eq!(clip.frames.len(), 1);
    assert!(clip.frames[0].depth.ends_with("depth/0.066667.png"));
}

#[test]
fn bad_clips_get_typed_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    write_sample(dir.path());
    let open = || RgbdClip::open(dir.path(), None);
    // A malformed list line.
    std::fs::write(
        dir.path().join("rgb.txt"),
        "0.0 rgb/0.000000.png\nnot-a-time rgb/x.png\n",
    )
    .unwrap();
    match open() {
        Err(RgbdError::List { line: 2, path, .. }) => assert!(path.ends_with("rgb.txt")),
        other => panic!("{other:?}"),
    }
    std::fs::write(dir.path().join("rgb.txt"), "0.0 rgb/0.000000.png\n").unwrap();
    // Depth saved as 8-bit.
    let clip = open().unwrap();
    ecmsim::picture::write_rgb_png(&clip.frames[0].depth, 16, 12, &[0; 16 * 12 * 3]).unwrap();
    let err = clip.read_frame(0).unwrap_err().to_string();
    assert!(
        err.contains("16-bit grey") && err.contains("0.000000.png"),
        "{err}"
    );
    // A truncated PNG.
    std::fs::write(&clip.frames[0].rgb, b"\x89PNG\r\n\x1a\n").unwrap();
    assert!(matches!(clip.read_frame(0), Err(RgbdError::Image { .. })));
    // Intrinsics: invalid, missing, or overridden by --intrinsics.
    let k = dir.path().join("intrinsics.toml");
    let text = std::fs::read_to_string(&k).unwrap();
    std::fs::write(
        &k,
        text.replace("depth_units_per_mm = 5.0", "depth_units_per_mm = -1.0"),
    )
    .unwrap();
    assert!(open().unwrap_err().to_string().contains("depth_units_per_mm"));
    std::fs::remove_file(&k).unwrap();
    let missing = open().unwrap_err();
    assert!(
        matches!(missing, RgbdError::Intrinsics { .. }) && missing.to_string().contains("--intrinsics"),
        "{missing}"
    );
    let elsewhere = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(elsewhere.path(), text).unwrap();
    assert!(RgbdClip::open(dir.path(), Some(elsewhere.path())).is_ok());
    // No frames.
    std::fs::write(dir.path().join("depth.txt"), "# nothing\n").unwrap();
    assert!(matches!(
        RgbdClip::open(dir.path(), Some(elsewhere.path())),
        Err(RgbdError::Empty { .. })
    ));
}
