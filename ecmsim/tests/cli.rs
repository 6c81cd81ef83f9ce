//! The `ecmsim` binary end to end on a tiny scene set: generate, stats, render pictures, the
//! expert evaluation and a short benchmark, plus clear errors for bad arguments.

use std::path::Path;
use std::process::{Command, Output};

fn ecmsim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ecmsim"))
        .args(args)
        .env("RUST_LOG", "warn")
        .env("ECMSIM_SKIP_GPU_TESTS", "1")
        .output()
        .expect("the ecmsim binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = ecmsim(args);
    assert!(
        out.status.success(),
        "ecmsim {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// A PNG the binary wrote, decoded as stored (16-bit samples big-endian).
struct Png {
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: Vec<u8>,
}

fn read_png(path: &Path) -> Png {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder
        .read_info()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut data = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader
        .next_frame(&mut data)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    data.truncate(info.buffer_size());
    Png {
        width: info.width,
        height: info.height,
        color: info.color_type,
        depth: info.bit_depth,
        data,
    }
}

/// The pixels of an 8-bit RGB PNG of `width`×`height` that is not one flat colour (a blank or
/// background-only image fails).
fn rendered_rgb(path: &Path, width: u32, height: u32) -> Vec<[u8; 3]> {
    let png = read_png(path);
    let name = path.display();
    assert_eq!((png.width, png.height), (width, height), "{name}");
    assert_eq!(
        (png.color, png.depth),
        (png::ColorType::Rgb, png::BitDepth::Eight),
        "{name}"
    );
    let pixels: Vec<[u8; 3]> = png.data.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    assert!(pixels.iter().any(|p| *p != pixels[0]), "{name}: one flat colour");
    pixels
}

#[test]
fn generate_stats_render_expert_bench() {
    let dir = tempfile::tempdir().unwrap();
    let set = dir.path().join("set");
    let set_s = set.to_str().unwrap();
    ok(&[
        "scenes", "generate", "--count", "3", "--test", "1", "--seed", "4", "--out", set_s,
    ]);

    let stats = ok(&["scenes", "stats", set_s]);
    assert!(
        stats.contains("| train | 2 |") && stats.contains("| test | 1 |") && stats.contains("| total | 3 |"),
        "{stats}"
    );
    let json: serde_json::Value = serde_json::from_str(&ok(&["scenes", "stats", set_s, "--json"])).unwrap();
    assert_eq!(json.as_array().unwrap().len(), 3);
    assert!(json[2]["steps"]["mean"].as_f64().unwrap() > 0.0);

    let scene = set.join("scene-000");
    let scene_s = scene.to_str().unwrap();
    let png = dir.path().join("pics/final.png");
    ok(&[
        "render",
        "--scene",
        scene_s,
        "--frame",
        "-1",
        "--out",
        png.to_str().unwrap(),
        "--renderer",
        "cpu",
    ]);
    rendered_rgb(&png, 160, 128);
    // The expert's final view looks at the tissue: most pixels have a depth (black: none).
    let depth = rendered_rgb(&dir.path().join("pics/final_depth.png"), 160, 128);
    let seen = depth.iter().filter(|p| **p != [0, 0, 0]).count();
    assert!(
        seen > depth.len() / 2,
        "{seen} of {} pixels have a depth",
        depth.len()
    );
    let frames = dir.path().join("frames");
    ok(&[
        "render",
        "--scene",
        scene_s,
        "--trajectory",
        "--out",
        frames.to_str().unwrap(),
        "--renderer",
        "cpu",
    ]);
    let n = ecmsim::scene::Scene::load(&scene).unwrap().trajectory.len();
    for f in [0, n - 1] {
        rendered_rgb(&frames.join(format!("frame_{f:03}.png")), 160, 128);
        rendered_rgb(&frames.join(format!("frame_{f:03}_depth.png")), 160, 128);
    }
    assert!(!frames.join(format!("frame_{n:03}.png")).exists());
    // Eight frames a row, each RGB above depth.
    let sheet = read_png(&frames.join("contact_sheet.png"));
    let (columns, rows) = (n.min(8) as u32, n.div_ceil(8) as u32);
    assert!(
        sheet.width >= columns * 160 && sheet.height >= rows * 2 * 128,
        "{n} frames on a {}x{} sheet",
        sheet.width,
        sheet.height
    );
    rendered_rgb(&frames.join("contact_sheet.png"), sheet.width, sheet.height);
    let pose = dir.path().join("pose.png");
    ok(&[
        "render",
        "--scene",
        scene_s,
        "--pose",
        "0 0 60 1 0 0 0",
        "--out",
        pose.to_str().unwrap(),
        "--width",
        "96",
        "--height",
        "72",
        "--renderer",
        "cpu",
    ]);
    rendered_rgb(&pose, 96, 72);
    rendered_rgb(&dir.path().join("pose_depth.png"), 96, 72);

    let plot = dir.path().join("plot.png");
    ok(&[
        "plot-trajectories",
        "--scene",
        scene_s,
        "--rate",
        "3",
        "--out",
        plot.to_str().unwrap(),
    ]);
    // The cloud dimmed to 60 % under the paths in full colour: the expert's waypoints (drawn
    // last) and the augmented paths.
    let plot = rendered_rgb(&plot, 960, 768);
    assert!(
        plot.iter().any(|p| p.iter().all(|&c| c > 0 && c <= 153)),
        "no dimmed cloud"
    );
    for colour in [[40, 230, 60], [70, 140, 255]] {
        assert!(plot.contains(&colour), "no path drawn in {colour:?}");
    }
    let demos = dir.path().join("demos");
    ok(&[
        "demos",
        "--scenes",
        set_s,
        "--split",
        "train",
        "--rate",
        "1",
        "--out",
        demos.to_str().unwrap(),
        "--renderer",
        "cpu",
    ]);
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(demos.join("index.json")).unwrap()).unwrap();
    assert_eq!(
        index["demonstrations"].as_u64(),
        Some(4),
        "2 train scenes × (expert + 1)"
    );

    let expert: serde_json::Value = serde_json::from_str(&ok(&[
        "expert",
        "--scenes",
        set_s,
        "--split",
        "all",
        "--episodes",
        "10",
        "--json",
    ]))
    .unwrap();
    assert_eq!(
        expert["summary"]["success_rate"]["mean"].as_f64(),
        Some(100.0),
        "{expert}"
    );
    assert_eq!(expert["per_scene"].as_array().unwrap().len(), 3);

    let bench: serde_json::Value = serde_json::from_str(&ok(&[
        "bench",
        "render",
        "--scenes",
        set_s,
        "--batch",
        "1,4",
        "--renderer",
        "cpu",
        "--seconds",
        "0.05",
        "--json",
    ]))
    .unwrap();
    assert!(bench["one_scene"][1]["median_fps"].as_f64().unwrap() > 0.0);

    // Bad arguments: a clear message, non-zero exit, no panic.
    for (args, needle) in [
        (
            vec![
                "render",
                "--scene",
                scene_s,
                "--pose",
                "0 0 60 0 0 0 2",
                "--out",
                "x.png",
            ],
            "unit norm",
        ),
        (
            vec!["render", "--scene", scene_s, "--frame", "999", "--out", "x.png"],
            "outside the trajectory",
        ),
        (
            vec![
                "render",
                "--scene",
                "/nonexistent",
                "--frame",
                "0",
                "--out",
                "x.png",
            ],
            "/nonexistent",
        ),
        (
            vec!["expert", "--scenes", set_s, "--split", "nope"],
            "no split `nope`",
        ),
    ] {
        let out = ecmsim(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn render_a_tum_rgbd_clip_and_reconstruct_it() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    ok(&[
        "scenes",
        "generate",
        "--count",
        "1",
        "--test",
        "0",
        "--seed",
        "5",
        "--out",
        &p("set"),
    ]);
    let scene = format!("{}/scene-000", p("set"));
    for (clip, extra) in [("clean", None), ("noisy", Some("--depth-noise"))] {
        let mut args = vec![
            "render",
            "--scene",
            &scene,
            "--trajectory",
            "--format",
            "tum-rgbd",
            "--width",
            "320",
            "--height",
            "256",
            "--renderer",
            "cpu",
            "--out",
        ];
        let out_dir = p(clip);
        args.push(&out_dir);
        args.extend(extra);
        ok(&args);
        for f in ["rgb.txt", "depth.txt", "groundtruth.txt", "intrinsics.toml"] {
            assert!(dir.path().join(clip).join(f).exists(), "{clip}/{f}");
        }
        let rebuilt = p(&format!("{clip}-scene"));
        let json: serde_json::Value = serde_json::from_str(&ok(&[
            "reconstruct",
            "--rgbd",
            &out_dir,
            "--out",
            &rebuilt,
            "--json",
        ]))
        .unwrap();
        let ate = json["trajectory_error"]["ate_rmse_mm"].as_f64().unwrap();
        let bound = if extra.is_some() { 2.0 } else { 0.5 };
        assert!(ate <= bound, "{clip}: ATE {ate} mm");
        // The result is a scene like any other.
        let s = ecmsim::scene::Scene::load(Path::new(&rebuilt)).unwrap();
        assert!(s.cloud.len() > 1000 && s.trajectory.len() == json["frames"].as_array().unwrap().len());
        assert!(s.meta.provenance.source.starts_with("reconstructed from"));
        // Run again, the same bytes: nothing depends on a per-process hash seed or on scheduling.
        let again = p(&format!("{clip}-again"));
        ok(&["reconstruct", "--rgbd", &out_dir, "--out", &again]);
        for f in ["points.ply", "trajectory.txt"] {
            assert_eq!(
                std::fs::read(Path::new(&rebuilt).join(f)).unwrap(),
                std::fs::read(Path::new(&again).join(f)).unwrap(),
                "{clip}: {f} differs between two runs"
            );
        }
    }
    // The round trip: a set of the reconstructed scene, in which the expert succeeds from the
    // canonical evaluation starts as in the original.
    let set2 = dir.path().join("rebuilt-set");
    std::fs::create_dir_all(&set2).unwrap();
    std::fs::rename(dir.path().join("clean-scene"), set2.join("rebuilt")).unwrap();
    std::fs::write(
        set2.join("manifest.toml"),
        "format = 2\nscenes = [\"rebuilt\"]\n\n[splits]\ntest = [\"rebuilt\"]\n",
    )
    .unwrap();
    let sr = |set: &str, split: &str| -> f64 {
        let j: serde_json::Value = serde_json::from_str(&ok(&[
            "expert",
            "--scenes",
            set,
            "--split",
            split,
            "--episodes",
            "20",
            "--json",
        ]))
        .unwrap();
        j["summary"]["success_rate"]["mean"].as_f64().unwrap()
    };
    assert_eq!(sr(set2.to_str().unwrap(), "test"), 100.0);
    assert_eq!(sr(&p("set"), "all"), 100.0);
    let clean = ecmsim::rgbd::RgbdClip::open(&dir.path().join("clean"), None).unwrap();
    // The depth PNGs: 16-bit grey at the clip's scale, within the scene's clipping range.
    rendered_rgb(&clean.frames[0].rgb, 320, 256);
    let depth = read_png(&clean.frames[0].depth);
    assert_eq!((depth.width, depth.height), (320, 256));
    assert_eq!(
        (depth.color, depth.depth),
        (png::ColorType::Grayscale, png::BitDepth::Sixteen)
    );
    let meta = ecmsim::scene::Scene::load(Path::new(&scene)).unwrap().meta;
    let units = clean.camera.depth_units_per_mm;
    let range = (meta.near * units).floor() as u16..=(meta.far * units).ceil() as u16;
    let values: Vec<u16> = depth
        .data
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .filter(|&v| v > 0)
        .collect();
    assert!(
        values.len() > 320 * 256 / 2,
        "{} pixels have a depth",
        values.len()
    );
    assert!(
        values.iter().all(|v| range.contains(v)),
        "depths outside {range:?}"
    );
    assert!(values.iter().any(|&v| v != values[0]), "one flat depth");
    // A frame without depth is skipped and named; too many of them, and no scene is written.
    let blank = |frame: usize| {
        let file = std::io::BufWriter::new(std::fs::File::create(&clean.frames[frame].depth).unwrap());
        let mut enc = png::Encoder::new(file, 320, 256);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        enc.write_header()
            .unwrap()
            .write_image_data(&vec![0; 320 * 256 * 2])
            .unwrap();
    };
    blank(2);
    let out = ecmsim(&["reconstruct", "--rgbd", &p("clean"), "--out", &p("gap"), "--json"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let named = format!("frame 2 ({}) skipped: no depth", clean.frames[2].depth.display());
    assert!(err.contains(&named) && err.contains("(1 skipped)"), "{err}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["skipped"], 1);
    assert_eq!(json["frames"][2]["skipped"]["reason"], "depth");
    assert!(json["trajectory_error"]["ate_rmse_mm"].as_f64().unwrap() <= 0.5);
    let gap = ecmsim::scene::Scene::load(&dir.path().join("gap")).unwrap();
    assert_eq!(gap.trajectory.len(), clean.frames.len() - 1);
    (3..3 + clean.frames.len() / 4).for_each(blank);
    let out = ecmsim(&["reconstruct", "--rgbd", &p("clean"), "--out", &p("refused")]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("frames skipped") && !err.contains("panicked"),
        "{err}"
    );
    assert!(!dir.path().join("refused").exists(), "a scene was written");
    // Bad input: one clear line, no panic.
    let out = ecmsim(&["reconstruct", "--rgbd", &p("missing"), "--out", &p("x")]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("intrinsics.toml")
            && err.lines().next().unwrap_or("").contains("--intrinsics")
            && !err.contains("panicked"),
        "{err}"
    );
    let out = ecmsim(&[
        "render",
        "--scene",
        &scene,
        "--frame",
        "0",
        "--format",
        "tum-rgbd",
        "--out",
        &p("y"),
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("needs --trajectory"));
}
