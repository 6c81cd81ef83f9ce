//! `ecmsim bench reconstruct`: every scene of a split rendered as a TUM RGB-D clip (clean or
//! with stereo noise), reconstructed, and compared with the generator: ATE and RPE against its
//! trajectory, chamfer distances to its cloud, and frames per second of the reconstruction.

use std::path::PathBuf;

use anyhow::{Result, bail};
use ecmsim::reconstruct::eval::{TrajectoryError, chamfer, seen_points, trajectory_error, transformed};
use ecmsim::reconstruct::{ReconstructConfig, reconstruct};
use ecmsim::render::{CpuRenderer, Renderer, RgbdBatch};
use ecmsim::rgbd::{DepthNoise, RgbdClip, scene_views, write_scene_clip};
use ecmsim::scene::SceneSet;

/// Arguments of `ecmsim bench reconstruct`.
#[derive(clap::Args)]
pub struct BenchReconstructArgs {
    /// Scene set folder.
    #[arg(long)]
    pub scenes: PathBuf,
    /// Split whose scenes are rendered and reconstructed.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Clip width.
    #[arg(long, default_value_t = 320)]
    pub width: u32,
    /// Clip height.
    #[arg(long, default_value_t = 256)]
    pub height: u32,
    /// Add stereo-depth noise (docs/rgbd.md) to the clips.
    #[arg(long)]
    pub depth_noise: bool,
    /// Rebuild the model ICP aligns to every N frames (1: before every frame).
    #[arg(long, default_value_t = ReconstructConfig::default().model_every)]
    pub model_every: usize,
    /// Reconstructions of each clip; its frames/s is that of the median time (one run of a
    /// short clip is at the mercy of whatever else the cores did meanwhile).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Print JSON instead of markdown.
    #[arg(long)]
    pub json: bool,
}

#[derive(serde::Serialize)]
struct Row {
    scene: String,
    frames: usize,
    #[serde(flatten)]
    error: TrajectoryError,
    /// Mean distance from our points to the generator's cloud (mm).
    chamfer_ours_to_truth_mm: f64,
    /// Mean distance from the generator's points some frame saw to ours (mm).
    chamfer_seen_truth_to_ours_mm: f64,
    points: usize,
    frames_per_s: f64,
    /// Frames the checks left out (none, on a rendered clip).
    skipped: usize,
}

/// Runs the benchmark and prints one row per scene and the medians.
pub fn bench_reconstruct(args: &BenchReconstructArgs) -> Result<()> {
    let set = SceneSet::load(&args.scenes)?;
    let Some(ids) = set.split(&args.split) else {
        bail!("no split '{}' in {}", args.split, args.scenes.display());
    };
    anyhow::ensure!(args.model_every > 0, "--model-every must be positive");
    anyhow::ensure!(args.repeat > 0, "--repeat must be positive");
    let cfg = ReconstructConfig {
        model_every: args.model_every,
        ..ReconstructConfig::default()
    };
    let noise = args.depth_noise.then(DepthNoise::default);
    let mut rows = Vec::new();
    for &i in &ids {
        let scene = &set.scenes[i];
        let dir = tempfile::tempdir()?;
        write_scene_clip(
            scene,
            &mut CpuRenderer::new(args.width, args.height),
            noise.as_ref(),
            dir.path(),
        )?;
        let clip = RgbdClip::open(dir.path(), None)?;
        let mut times = Vec::with_capacity(args.repeat);
        let mut r = None;
        for _ in 0..args.repeat {
            let t = std::time::Instant::now();
            r = Some(reconstruct(&clip, &cfg, |_| {})?);
            times.push(t.elapsed().as_secs_f64());
        }
        let r = r.expect("repeat > 0");
        times.sort_by(f64::total_cmp);
        let seconds = times[times.len() / 2];
        // The clean depth of every frame, for what the generator's cloud showed.
        let k = scene.meta.intrinsics.scaled_to(args.width, args.height);
        let mut renderer = CpuRenderer::new(args.width, args.height);
        let slot = renderer.add_scene(std::sync::Arc::new(scene.cloud.clone()))?;
        let views = scene_views(scene, slot, &scene.trajectory.poses, args.width, args.height);
        let mut batch = RgbdBatch::default();
        renderer.render(&views, &mut batch)?;
        let depth: Vec<Vec<f32>> = (0..batch.frames).map(|f| batch.depth_frame(f).to_vec()).collect();
        let truth: Vec<[f32; 3]> = (0..scene.cloud.len()).map(|j| scene.cloud.position(j)).collect();
        let seen = seen_points(&truth, &scene.trajectory.poses, &depth, &k, 0.5);
        // Ours is in the first kept camera's frame; the generator's world is the scene's.
        let truth_path: Vec<_> = r.kept.iter().map(|&f| scene.trajectory.poses[f]).collect();
        let ours = transformed(&r.positions, &truth_path[0]);
        let (ours_to_truth, _) = chamfer(&ours, &truth);
        let (seen_to_ours, _) = chamfer(&seen, &ours);
        rows.push(Row {
            scene: scene.name.clone(),
            frames: r.frames.len(),
            error: trajectory_error(&r.trajectory.poses, &truth_path),
            chamfer_ours_to_truth_mm: ours_to_truth,
            chamfer_seen_truth_to_ours_mm: seen_to_ours,
            points: r.positions.len(),
            frames_per_s: r.frames.len() as f64 / seconds,
            skipped: r.frames.len() - r.kept.len(),
        });
    }
    let median = |f: &dyn Fn(&Row) -> f64| {
        let mut v: Vec<f64> = rows.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let max = |f: &dyn Fn(&Row) -> f64| rows.iter().map(f).fold(f64::NAN, f64::max);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    println!(
        "{}×{}, {} depth, split {} ({} scenes)\n",
        args.width,
        args.height,
        if noise.is_some() { "noisy" } else { "clean" },
        args.split,
        rows.len()
    );
    println!(
        "| scene | frames | ATE RMSE (mm) | ATE max (mm) | RPE (mm / °) | chamfer ours→truth (mm) | chamfer seen truth→ours (mm) | points | frames/s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {} | {:.3} | {:.3} | {:.3} / {:.3} | {:.3} | {:.3} | {} | {:.1} |",
            r.scene,
            r.frames,
            r.error.ate_rmse_mm,
            r.error.ate_max_mm,
            r.error.rpe_rmse_mm,
            r.error.rpe_rmse_deg,
            r.chamfer_ours_to_truth_mm,
            r.chamfer_seen_truth_to_ours_mm,
            r.points,
            r.frames_per_s
        );
    }
    println!(
        "| **median** (max) | | **{:.3}** ({:.3}) | | {:.3} / {:.3} | {:.3} | {:.3} | | **{:.1}** |",
        median(&|r| r.error.ate_rmse_mm),
        max(&|r| r.error.ate_rmse_mm),
        median(&|r| r.error.rpe_rmse_mm),
        median(&|r| r.error.rpe_rmse_deg),
        median(&|r| r.chamfer_ours_to_truth_mm),
        median(&|r| r.chamfer_seen_truth_to_ours_mm),
        median(&|r| r.frames_per_s)
    );
    let skipped: usize = rows.iter().map(|r| r.skipped).sum();
    if skipped > 0 {
        println!("\n{skipped} frame(s) skipped by the frame checks (ATE over the kept ones)");
    }
    Ok(())
}
