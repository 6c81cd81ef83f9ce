//! `ecmsim reconstruct`: a scene folder (points.ply, trajectory.txt, scene.toml) from an RGB-D
//! clip in the TUM RGB-D layout (docs/rgbd.md), by ICP odometry and fusion (`ecmsim::reconstruct`),
//! or from a rectified stereo clip, matched into one first by `ecmsim-stereo` (agents-py).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result};
use ecmsim::reconstruct::checks::FrameChecks;
use ecmsim::reconstruct::eval::trajectory_error;
use ecmsim::reconstruct::views::{STEREO_MIN_AGREEMENT, ViewCheck};
use ecmsim::reconstruct::{ReconstructConfig, reconstruct as run};
use ecmsim::rgbd::{MAX_ASSOCIATION_GAP_S, RgbdClip, associate};
use ecmsim::scene::{PlyPoints, Provenance, Scene, SceneMeta};

/// Arguments of `ecmsim reconstruct`.
#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("clip").required(true).args(["rgbd", "stereo"])))]
pub struct ReconstructArgs {
    /// Clip folder in the TUM RGB-D layout (rgb/, depth/, rgb.txt, depth.txt or
    /// associations.txt, intrinsics.toml; docs/rgbd.md).
    #[arg(long)]
    pub rgbd: Option<PathBuf>,
    /// A rectified stereo clip in SCARED's layout (data/left_finalpass, data/right_finalpass,
    /// endoscope_calibration.yaml; docs/rgbd.md), matched into depth by --matcher first.
    #[arg(long)]
    pub stereo: Option<PathBuf>,
    /// With --stereo: an endoscope_calibration.yaml to use instead of the clip's own.
    #[arg(long, requires = "stereo")]
    pub calibration: Option<PathBuf>,
    /// With --stereo: the stereo matcher (default: `ecmsim-stereo` on PATH, else the project's
    /// .venv/bin/ecmsim-stereo, which `scripts/setup_python.sh` installs).
    #[arg(long, requires = "stereo")]
    pub matcher: Option<PathBuf>,
    /// With --stereo: the nearest depth matched (mm); the farthest is --far.
    #[arg(long, default_value_t = 20.0, requires = "stereo")]
    pub match_near: f64,
    /// Scene folder to write.
    #[arg(long)]
    pub out: PathBuf,
    /// An intrinsics.toml to use instead of the clip's own.
    #[arg(long)]
    pub intrinsics: Option<PathBuf>,
    /// Points in the scene at most (the fused voxels are coarsened until they fit).
    #[arg(long, default_value_t = 190_000)]
    pub points: usize,
    /// Nearest depth that counts as a measurement (mm); also the scene's near plane.
    #[arg(long, default_value_t = 1.0)]
    pub near: f64,
    /// Farthest depth that counts as a measurement (mm); also the scene's far plane.
    #[arg(long, default_value_t = 250.0)]
    pub far: f64,
    /// Rebuild the model ICP aligns to every N frames (1: before every frame).
    #[arg(long, default_value_t = ReconstructConfig::default().model_every)]
    pub model_every: usize,
    /// Fail, writing no scene, when more than this fraction of the frames is skipped (frames
    /// without depth, with implausible depth, or whose ICP failed).
    #[arg(long, default_value_t = FrameChecks::default().max_skipped_fraction)]
    pub max_skipped: f64,
    /// Skip a frame whose ICP residual exceeds this many times the median of the frames kept so
    /// far (after the first three); raise it for clips whose quality varies a lot.
    #[arg(long, default_value_t = FrameChecks::default().max_residual_ratio)]
    pub max_residual_ratio: f64,
    /// Drop fused points that fewer than this fraction of the kept frames' depth maps agree with
    /// (theirs among them; within 0.3 mm or 2 % of the depth): a stereo matcher's wrong
    /// disparities, which one frame makes and the others contradict. 0 keeps every point.
    /// Default: 0.65 with --stereo (chosen on `val`: docs/rgbd.md), 0 with --rgbd.
    #[arg(long, value_name = "FRACTION")]
    pub view_agreement: Option<f64>,
    /// Print the summary and per-frame reports as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Reconstructs the clip and writes the scene; prints a summary (and, when the clip has a
/// groundtruth.txt, the trajectory error against it, on the frames with a ground-truth pose within
/// 20 ms of their timestamp, as TUM's associate.py pairs them).
pub fn reconstruct(args: &ReconstructArgs) -> Result<()> {
    anyhow::ensure!(args.points > 0, "--points must be positive");
    anyhow::ensure!(args.model_every > 0, "--model-every must be positive");
    anyhow::ensure!(
        args.near > 0.0 && args.far > args.near,
        "--near {} and --far {} must satisfy 0 < near < far",
        args.near,
        args.far
    );
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.max_skipped),
        "--max-skipped must be a fraction in [0, 1]"
    );
    anyhow::ensure!(
        args.max_residual_ratio >= 1.0,
        "--max-residual-ratio must be at least 1"
    );
    let view_agreement = args.view_agreement.unwrap_or(if args.stereo.is_some() {
        STEREO_MIN_AGREEMENT
    } else {
        0.0
    });
    anyhow::ensure!(
        (0.0..=1.0).contains(&view_agreement),
        "--view-agreement must be a fraction in [0, 1]"
    );
    let t = std::time::Instant::now();
    // A stereo clip becomes an RGB-D clip in a temporary folder, removed when this returns.
    let (matched, stereo_summary) = match &args.stereo {
        Some(stereo) => {
            let (dir, summary) = match_stereo(args, stereo)?;
            (Some(dir), Some(summary))
        }
        None => (None, None),
    };
    let (source, rgbd) = match (&matched, &args.rgbd, &args.stereo) {
        (Some(dir), _, Some(stereo)) => (
            format!("stereo clip {}", stereo.display()),
            dir.path().join("rgbd"),
        ),
        (_, Some(rgbd), _) => (rgbd.display().to_string(), rgbd.clone()),
        _ => unreachable!("clap requires --rgbd or --stereo"),
    };
    let clip = RgbdClip::open(&rgbd, args.intrinsics.as_deref())?;
    let cfg = ReconstructConfig {
        near_mm: args.near,
        far_mm: args.far,
        point_budget: args.points,
        model_every: args.model_every,
        views: ViewCheck {
            min_agreement: view_agreement,
            ..ViewCheck::default()
        },
        checks: FrameChecks {
            max_skipped_fraction: args.max_skipped,
            max_residual_ratio: args.max_residual_ratio,
            ..FrameChecks::default()
        },
        ..ReconstructConfig::default()
    };
    let bar = indicatif::ProgressBar::new(clip.frames.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} frames, {elapsed} {msg}")?
            .progress_chars("=> "),
    );
    bar.set_prefix("reconstructing");
    let r = run(&clip, &cfg, |f| {
        if let Some(why) = &f.skipped {
            // `suspend`, not `println`: a hidden bar (no terminal) drops what `println` gives it.
            bar.suspend(|| {
                eprintln!(
                    "frame {} ({}) skipped: {why}",
                    f.frame,
                    clip.frames[f.frame].depth.display()
                );
            });
        }
        bar.set_message(format!(
            "ICP residual {:.3} mm, inliers {:.0} %",
            f.residual_mm,
            100.0 * f.inlier_ratio
        ));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let seconds = t.elapsed().as_secs_f64();
    let span = r.trajectory.duration();
    let meta = SceneMeta {
        intrinsics: clip.camera.intrinsics,
        near: args.near,
        far: args.far,
        frame_rate: if span > 0.0 {
            (r.trajectory.len() - 1) as f64 / span
        } else {
            30.0
        },
        provenance: Provenance {
            source: format!("reconstructed from {source}"),
            generator: Some(format!("ecmsim {} reconstruct", env!("CARGO_PKG_VERSION"))),
            seed: None,
            notes: Some(format!(
                "{} frames ({} skipped); point-to-plane ICP, frame to model; voxel {:.3} mm; {} outliers removed; \
                 {} points removed that fewer than {:.0} % of the depth maps agreed with",
                r.frames.len(),
                r.frames.len() - r.kept.len(),
                r.voxel_mm,
                r.outliers_removed,
                r.unconfirmed_removed,
                100.0 * view_agreement
            )),
        },
    };
    let points = PlyPoints {
        positions: r.positions.clone(),
        colors: r.colors.clone(),
    };
    Scene::write(&args.out, &meta, &points, &r.trajectory)
        .with_context(|| format!("writing {}", args.out.display()))?;
    // The kept frames but the first (the world's, not aligned).
    let tracked: Vec<_> = r.kept[1..].iter().map(|&i| &r.frames[i]).collect();
    let mut residuals: Vec<f64> = tracked.iter().map(|f| f.residual_mm).collect();
    residuals.sort_by(f64::total_cmp);
    let median = residuals.get(residuals.len() / 2).copied().unwrap_or(0.0);
    let worst = residuals.last().copied().unwrap_or(0.0);
    let min_inliers = tracked.iter().map(|f| f.inlier_ratio).fold(1.0, f64::min);
    // Ground truth by time, not by index: TUM's poses come at 100 Hz, its frames at 30 Hz.
    let paired = clip.groundtruth.as_ref().map(|gt| {
        let pairs = associate(&r.trajectory.timestamps, &gt.timestamps, MAX_ASSOCIATION_GAP_S);
        let estimate: Vec<_> = pairs.iter().map(|&(e, _)| r.trajectory.poses[e]).collect();
        let truth: Vec<_> = pairs.iter().map(|&(_, g)| gt.poses[g]).collect();
        (estimate, truth)
    });
    let error = paired
        .as_ref()
        .filter(|(estimate, _)| estimate.len() >= 2)
        .map(|(estimate, truth)| trajectory_error(estimate, truth));
    let paired_count = paired.as_ref().map(|(estimate, _)| estimate.len());
    let skipped = r.frames.len() - r.kept.len();
    let what = if args.stereo.is_some() {
        "matched and reconstructed"
    } else {
        "reconstructed"
    };
    let unconfirmed = if view_agreement > 0.0 {
        format!(
            ", {} that fewer than {:.0} % of the depth maps agreed with",
            r.unconfirmed_removed,
            100.0 * view_agreement
        )
    } else {
        String::new()
    };
    eprintln!(
        "{what} {} frames ({skipped} skipped) in {seconds:.1} s ({:.1} frames/s): ICP residual median \
         {median:.3} mm, worst {worst:.3} mm, lowest inlier ratio {:.0} %; {} points kept (voxel {:.3} mm, {} \
         outliers removed{unconfirmed}) in {}",
        r.frames.len(),
        r.frames.len() as f64 / seconds,
        100.0 * min_inliers,
        r.positions.len(),
        r.voxel_mm,
        r.outliers_removed,
        args.out.display()
    );
    if let Some(count) = paired_count {
        let pairing = format!(
            "{count} of {} kept frames paired with a groundtruth.txt pose within {:.0} ms",
            r.kept.len(),
            MAX_ASSOCIATION_GAP_S * 1e3
        );
        match &error {
            Some(e) => eprintln!(
                "against groundtruth.txt ({pairing}): ATE RMSE {:.3} mm (max {:.3}), RPE {:.3} mm / {:.3}° per \
                 frame",
                e.ate_rmse_mm, e.ate_max_mm, e.rpe_rmse_mm, e.rpe_rmse_deg
            ),
            None => eprintln!("no trajectory error: {pairing}, and it takes two"),
        }
        if let Some((estimate, truth)) = &paired {
            let length = |p: &[ecmsim::pose::Pose]| -> f64 {
                p.windows(2)
                    .map(|w| (w[1].translation.vector - w[0].translation.vector).norm())
                    .sum()
            };
            let (ours, theirs) = (length(estimate), length(truth));
            if ours > 0.01 && theirs > 100.0 * ours {
                eprintln!(
                    "warning: groundtruth.txt's path ({theirs:.1} mm read as metres) is {:.0}× the reconstructed \
                     one ({ours:.1} mm): is the file in millimetres? TUM's groundtruth.txt is in metres",
                    theirs / ours
                );
            }
        }
    }
    if args.json {
        let summary = serde_json::json!({
            "frames": r.frames,
            "skipped": skipped,
            "points": r.positions.len(),
            "voxel_mm": r.voxel_mm,
            "outliers_removed": r.outliers_removed,
            "unconfirmed_removed": r.unconfirmed_removed,
            "view_agreement": view_agreement,
            "seconds": seconds,
            "trajectory_error": error,
            "groundtruth_paired": paired_count,
            "stereo": stereo_summary,
        });
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}

/// The stereo matcher to run: `--matcher`, else `ecmsim-stereo` on PATH, else the project's
/// `.venv` (beside the working folder, or two levels above this binary: `target/release/`).
fn find_matcher(args: &ReconstructArgs) -> Result<PathBuf> {
    if let Some(m) = &args.matcher {
        return Ok(m.clone());
    }
    const NAME: &str = "ecmsim-stereo";
    let on_path = std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .map(|d| d.join(NAME));
    let exe_root = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent()?.parent()?.parent().map(Path::to_path_buf));
    let venvs = [Some(PathBuf::from(".")), exe_root]
        .into_iter()
        .flatten()
        .map(|root| root.join(".venv/bin").join(NAME));
    on_path.chain(venvs).find(|p| p.is_file()).with_context(|| {
        format!(
            "--stereo needs the stereo matcher `{NAME}`, which comes with agents-py (`bash scripts/setup_python.sh` \
             installs it in .venv/bin); it is not on PATH nor in .venv/bin: give it with --matcher PATH"
        )
    })
}

/// Runs the matcher on `stereo` into `<temporary folder>/rgbd`; returns the folder (deleted when
/// dropped) and the matcher's stereo.json. Its errors (the clip's, in its words) end the command.
fn match_stereo(args: &ReconstructArgs, stereo: &Path) -> Result<(tempfile::TempDir, serde_json::Value)> {
    let matcher = find_matcher(args)?;
    anyhow::ensure!(
        args.match_near > 0.0 && args.match_near < args.far,
        "--match-near {} must be in (0, --far {})",
        args.match_near,
        args.far
    );
    let dir = tempfile::Builder::new()
        .prefix("ecmsim-stereo-")
        .tempdir()
        .context("creating a temporary folder for the matched clip")?;
    let out = dir.path().join("rgbd");
    let mut cmd = Command::new(&matcher);
    cmd.arg("depth")
        .arg(stereo)
        .arg("--out")
        .arg(&out)
        .args(["--near-mm", &args.match_near.to_string()])
        .args(["--far-mm", &args.far.to_string()])
        .args(["--max-skipped", &args.max_skipped.to_string()]);
    if let Some(c) = &args.calibration {
        cmd.arg("--calibration").arg(c);
    }
    // The matcher's own messages (skipped pairs, its errors) go straight to stderr.
    let status = cmd
        .status()
        .with_context(|| format!("running the stereo matcher {}", matcher.display()))?;
    anyhow::ensure!(
        status.success(),
        "the stereo matcher failed ({status}) on {}; no scene was written",
        stereo.display()
    );
    let summary_path = out.join("stereo.json");
    let summary = std::fs::read_to_string(&summary_path)
        .map_err(anyhow::Error::from)
        .and_then(|t| Ok(serde_json::from_str(&t)?))
        .with_context(|| format!("reading the matcher's {}", summary_path.display()))?;
    Ok((dir, summary))
}
