//! Scene files: PLY written by other tools, TUM trajectories, scene.toml, manifests, and every
//! kind of bad input named in the core issue (each a typed error naming the file and field).

use std::path::{Path, PathBuf};

use ecmsim::camera::Intrinsics;
use ecmsim::pose::look_at;
use ecmsim::scene::{Manifest, PlyPoints, Provenance, Scene, SceneError, SceneMeta, SceneSet, read_ply};
use ecmsim::trajectory::{Trajectory, TrajectoryError};
use nalgebra::Vector3;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/ply")
        .join(name)
}

const XYZ: [[f32; 3]; 5] = [
    [0.0, 0.0, 50.0],
    [1.5, -2.25, 48.0],
    [-10.0, 3.0, 60.5],
    [7.0, 7.0, 45.0],
    [0.125, 0.5, 55.0],
];
const RGB: [[u8; 3]; 5] = [
    [255, 0, 0],
    [0, 255, 0],
    [0, 0, 255],
    [12, 34, 56],
    [200, 100, 50],
];

#[test]
fn reads_plyfile_and_open3d_variants_identically() {
    for name in [
        "ascii_float.ply",
        "binary_le_float.ply",
        "binary_be_double.ply",
        "open3d_double_normals.ply",
        "extra_alpha_faces.ply",
        "meshlab_diffuse_colors.ply",
    ] {
        let p = read_ply(&fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(p.positions, XYZ.to_vec(), "{name}");
        assert_eq!(p.colors, RGB.to_vec(), "{name}");
    }
}

fn err_text(name: &str) -> (SceneError, String) {
    let e = read_ply(&fixture(name)).expect_err(name);
    let s = e.to_string();
    assert!(s.contains(name), "error must name the file: {s}");
    (e, s)
}

#[test]
fn bad_ply_files_get_typed_errors_naming_file_and_field() {
    let (e, _) = err_text("bad_no_color.ply");
    assert!(
        matches!(e, SceneError::MissingProperty { property: "red", .. }),
        "{e:?}"
    );
    let (e, s) = err_text("bad_nan.ply");
    assert!(
        matches!(
            e,
            SceneError::NonFinite {
                index: 3,
                property: "y",
                ..
            }
        ),
        "{s}"
    );
    let (e, s) = err_text("bad_float_red.ply");
    assert!(
        matches!(e, SceneError::PropertyType { .. }) && s.contains("red"),
        "{s}"
    );
    let (e, _) = err_text("bad_truncated.ply");
    assert!(matches!(e, SceneError::Ply { .. }), "{e:?}");
    let (e, s) = err_text("bad_header.ply");
    assert!(matches!(e, SceneError::Ply { .. }), "{s}");
    let e = read_ply(&fixture("does_not_exist.ply")).unwrap_err();
    assert!(matches!(e, SceneError::Io { .. }) && e.to_string().contains("does_not_exist.ply"));
}

#[test]
fn garbage_bytes_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(fixture("binary_le_float.ply")).unwrap();
    // Flip bytes across header and payload; every outcome must be Ok or a typed error.
    for i in 0..good.len() {
        let mut bad = good.clone();
        bad[i] ^= 0x5a;
        let p = dir.path().join("x.ply");
        std::fs::write(&p, &bad).unwrap();
        let _ = read_ply(&p);
    }
    // A header that promises far more vertices than the file holds must not allocate them.
    let huge = String::from_utf8_lossy(&good).replacen("element vertex 5", "element vertex 4000000000", 1);
    std::fs::write(dir.path().join("huge.ply"), huge.as_bytes()).unwrap();
    assert!(read_ply(&dir.path().join("huge.ply")).is_err());
    std::fs::write(dir.path().join("empty.ply"), b"").unwrap();
    assert!(read_ply(&dir.path().join("empty.ply")).is_err());
}

fn meta() -> SceneMeta {
    SceneMeta {
        intrinsics: Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 79.5,
            cy: 63.5,
            width: 160,
            height: 128,
        },
        near: 1.0,
        far: 200.0,
        frame_rate: 30.0,
        provenance: Provenance {
            source: "test".into(),
            generator: None,
            seed: None,
            notes: None,
        },
    }
}

fn trajectory() -> Trajectory {
    let up = Vector3::y();
    Trajectory {
        timestamps: vec![0.0, 0.05, 0.1],
        poses: vec![
            look_at(&Vector3::new(0.0, 0.0, 50.0), &Vector3::zeros(), &up),
            look_at(&Vector3::new(1.0, 0.0, 49.0), &Vector3::zeros(), &up),
            look_at(&Vector3::new(2.0, 0.5, 48.0), &Vector3::zeros(), &up),
        ],
    }
}

fn write_scene(dir: &Path) {
    let points = PlyPoints {
        positions: XYZ.to_vec(),
        colors: RGB.to_vec(),
    };
    Scene::write(dir, &meta(), &points, &trajectory()).unwrap();
}

#[test]
fn scene_round_trips_through_its_files() {
    let dir = tempfile::tempdir().unwrap();
    let scene_dir = dir.path().join("s0");
    write_scene(&scene_dir);
    let s = Scene::load(&scene_dir).unwrap();
    assert_eq!(s.name, "s0");
    assert_eq!(s.meta, meta());
    assert_eq!(s.cloud.len(), 5);
    assert_eq!(s.trajectory.len(), 3);
    for (a, b) in s.trajectory.poses.iter().zip(&trajectory().poses) {
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-6);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-6);
    }
}

fn replace_in(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{from} not in {}", path.display());
    std::fs::write(path, text.replace(from, to)).unwrap();
}

#[test]
fn bad_scene_metadata_and_trajectories_name_the_field_or_line() {
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("s");
    write_scene(&s);
    replace_in(&s.join("scene.toml"), "fx = 100.0", "fx = -3.0");
    let e = Scene::load(&s).unwrap_err();
    assert!(matches!(e, SceneError::Intrinsics { .. }), "{e:?}");
    assert!(
        e.to_string().contains("scene.toml") && e.to_string().contains("fx"),
        "{e}"
    );

    write_scene(&s);
    replace_in(&s.join("scene.toml"), "cx = 79.5", "cx = 900.0");
    assert!(Scene::load(&s).unwrap_err().to_string().contains("cx"));

    write_scene(&s);
    replace_in(&s.join("scene.toml"), "far = 200.0", "far = 0.5");
    let e = Scene::load(&s).unwrap_err();
    assert!(matches!(e, SceneError::Field { field: "far", .. }), "{e:?}");

    write_scene(&s);
    replace_in(&s.join("scene.toml"), "width = 160", "width = \"wide\"");
    let e = Scene::load(&s).unwrap_err();
    assert!(
        matches!(e, SceneError::Toml { .. }) && e.to_string().contains("width"),
        "{e}"
    );

    // A non-unit quaternion on the second pose: the error names line 3 (after the comment).
    write_scene(&s);
    let t = s.join("trajectory.txt");
    let text = std::fs::read_to_string(&t).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let mut f: Vec<String> = lines[2].split_whitespace().map(str::to_owned).collect();
    f[7] = "1.7".into();
    lines[2] = f.join(" ");
    std::fs::write(&t, lines.join("\n")).unwrap();
    let e = Scene::load(&s).unwrap_err();
    assert!(
        matches!(e, SceneError::Trajectory(TrajectoryError::Line { line: 3, .. })),
        "{e:?}"
    );
    assert!(e.to_string().contains("trajectory.txt:3"), "{e}");

    write_scene(&s);
    std::fs::write(&t, "0.0 0 0 50 0 0 0 1\n").unwrap();
    assert!(matches!(
        Scene::load(&s).unwrap_err(),
        SceneError::Trajectory(TrajectoryError::TooFewPoses { count: 1, .. })
    ));

    write_scene(&s);
    std::fs::remove_file(s.join("points.ply")).unwrap();
    let e = Scene::load(&s).unwrap_err();
    assert!(
        matches!(e, SceneError::Io { .. }) && e.to_string().contains("points.ply"),
        "{e}"
    );
}

#[test]
fn manifests_are_checked() {
    let dir = tempfile::tempdir().unwrap();
    write_scene(&dir.path().join("a"));
    let m = dir.path().join("manifest.toml");
    let write = |text: &str| std::fs::write(&m, text).unwrap();

    write("format = 2\nscenes = []\n");
    assert!(matches!(
        SceneSet::load(dir.path()).unwrap_err(),
        SceneError::EmptyManifest { .. }
    ));
    // A set from before benchmark v2 names its version and the command that regenerates it.
    write("format = 1\nscenes = [\"a\"]\n");
    let e = SceneSet::load(dir.path()).unwrap_err();
    assert!(
        matches!(
            e,
            SceneError::Format {
                found: 1,
                expected: 2,
                ..
            }
        ),
        "{e}"
    );
    let text = e.to_string();
    assert!(
        text.contains("format 1") && text.contains("ecmsim scenes generate"),
        "{text}"
    );
    write("format = 2\nscenes = [\"../etc\"]\n");
    assert!(
        SceneSet::load(dir.path())
            .unwrap_err()
            .to_string()
            .contains("plain folder name")
    );
    write("format = 2\nscenes = [\"a\"]\n[splits]\ntest = [\"b\"]\n");
    assert!(
        SceneSet::load(dir.path())
            .unwrap_err()
            .to_string()
            .contains("unknown scene `b`")
    );
    write("format = 2\nscenes = [\"a\", \"a\"]\n");
    assert!(
        SceneSet::load(dir.path())
            .unwrap_err()
            .to_string()
            .contains("twice")
    );
    write("format = 2\nscenes = [\"a\", \"missing\"]\n");
    assert!(
        SceneSet::load(dir.path())
            .unwrap_err()
            .to_string()
            .contains("missing")
    );

    let good = Manifest {
        format: 2,
        scenes: vec!["a".into()],
        splits: [("train".to_owned(), vec!["a".to_owned()])].into_iter().collect(),
    };
    good.write(&m).unwrap();
    let set = SceneSet::load(dir.path()).unwrap();
    assert_eq!(set.split("train"), Some(vec![0]));
    assert_eq!(set.split("nope"), None);
}
