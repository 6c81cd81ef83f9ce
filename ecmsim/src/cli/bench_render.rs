//! `ecmsim bench render`: render throughput (frames/s) per batch size, on one scene and on
//! mixed scenes.

use std::path::PathBuf;

use anyhow::{Context, Result};
use ecmsim::render::parity::{self, Parity};
use ecmsim::render::{RendererKind, RgbdBatch, create};
use ecmsim::scene::{Scene, SceneSet};

/// Arguments of `ecmsim bench render`.
#[derive(clap::Args)]
pub struct BenchRenderArgs {
    /// Scene set folder.
    #[arg(long)]
    pub scenes: PathBuf,
    /// Batch sizes, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,16,64")]
    pub batch: Vec<usize>,
    /// Renderer backend.
    #[arg(long, value_enum, default_value_t = RendererKind::Cpu)]
    pub renderer: RendererKind,
    /// Scenes in the mixed-scene batches.
    #[arg(long, default_value_t = 8)]
    pub mixed: usize,
    /// Minimum seconds per measurement.
    #[arg(long, default_value_t = 2.0)]
    pub seconds: f64,
    /// Image width.
    #[arg(long, default_value_t = 160)]
    pub width: u32,
    /// Image height.
    #[arg(long, default_value_t = 128)]
    pub height: u32,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Also write the one-scene views (projection rows, clipping planes) and the scene folder
    /// as JSON, so other implementations can be timed on exactly the same work.
    #[arg(long)]
    pub export_views: Option<PathBuf>,
    /// Also render the mixed-scene views (up to 64) on the CPU backend and compare: coverage,
    /// colour and depth within the bounds of `render::parity` (the CPU/wgpu parity check on a
    /// machine where no test binary travels). Fails, after the report, when a bound breaks.
    #[arg(long)]
    pub check_parity: bool,
}

/// What `--json` prints.
#[derive(serde::Serialize)]
struct BenchReport {
    renderer: String,
    width: u32,
    height: u32,
    threads: usize,
    points_per_scene: f64,
    one_scene: Vec<ecmsim::bench::BatchResult>,
    mixed_scenes: Vec<ecmsim::bench::BatchResult>,
    mixed_count: usize,
    /// `--check-parity`: this renderer against the CPU backend on the mixed-scene views.
    #[serde(skip_serializing_if = "Option::is_none")]
    parity: Option<Parity>,
}

/// Times the renderer at each batch size and prints the table (or JSON).
pub fn bench_render(args: &BenchRenderArgs) -> Result<()> {
    let BenchRenderArgs {
        scenes: ref dir,
        batch: ref batches,
        renderer: kind,
        mixed,
        seconds,
        width,
        height,
        json,
        ref export_views,
        check_parity,
    } = *args;
    let set = SceneSet::load(dir)?;
    let mut renderer = create(kind, width, height)?;
    let scenes: Vec<&Scene> = set.scenes.iter().take(mixed.max(1)).collect();
    let slots = ecmsim::bench::add_scenes(renderer.as_mut(), &scenes)?;
    let max_batch = batches.iter().copied().max().unwrap_or(1);
    let one = ecmsim::bench::sample_views(&scenes[..1], &slots[..1], max_batch, width, height, 1);
    let many = ecmsim::bench::sample_views(&scenes, &slots, max_batch, width, height, 2);
    if let Some(path) = export_views {
        let views: Vec<serde_json::Value> = one
            .iter()
            .map(|v| {
                let p = ecmsim::render::ViewParams::new(v);
                serde_json::json!({ "rows": p.rows, "near": p.near, "far": p.far })
            })
            .collect();
        let doc = serde_json::json!({
            "scene": scenes[0].dir, "width": width, "height": height, "views": views,
            "convention": "pixel = floor((r0.p)/(r2.p)), floor((r1.p)/(r2.p)); depth = r2.p",
        });
        std::fs::write(path, serde_json::to_string(&doc)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let parity = if check_parity {
        let mut cpu = create(RendererKind::Cpu, width, height)?;
        ecmsim::bench::add_scenes(cpu.as_mut(), &scenes)?;
        let views = &many[..many.len().min(64)];
        let (mut reference, mut other) = (RgbdBatch::default(), RgbdBatch::default());
        cpu.render(views, &mut reference)?;
        renderer.render(views, &mut other)?;
        Some(parity::compare(&reference, &other))
    } else {
        None
    };
    let report = BenchReport {
        renderer: renderer.name(),
        width,
        height,
        threads: rayon::current_num_threads(),
        points_per_scene: scenes.iter().map(|s| s.cloud.len() as f64).sum::<f64>() / scenes.len() as f64,
        one_scene: ecmsim::bench::time_batches(renderer.as_mut(), &one, batches, seconds)?,
        mixed_scenes: ecmsim::bench::time_batches(renderer.as_mut(), &many, batches, seconds)?,
        mixed_count: scenes.len(),
        parity,
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "renderer: {} ({}x{}, {:.0} points/scene)",
            report.renderer, width, height, report.points_per_scene
        );
        for (name, rows) in [
            ("one scene", &report.one_scene),
            ("mixed scenes", &report.mixed_scenes),
        ] {
            for r in rows {
                println!(
                    "{name:>12}  batch {:>5}: {:>9.1} frames/s  ({:.2} ms/call, {} repeats)",
                    r.batch,
                    r.median_fps,
                    r.median_s * 1e3,
                    r.repeats
                );
            }
        }
    }
    if let Some(p) = &report.parity {
        if !json {
            println!(
                "parity against the CPU backend: {} frames, {} shared pixels, {} colour mismatches, \
                 worst coverage difference {} px, worst relative depth {:.1e}",
                p.frames, p.shared, p.rgb_mismatch, p.worst_coverage_diff, p.worst_rel_depth
            );
        }
        if !p.ok() {
            let why = if p.failures.is_empty() {
                "no pixel in common".to_owned()
            } else {
                p.failures.join("; ")
            };
            anyhow::bail!("{} is not in parity with the CPU backend: {why}", report.renderer);
        }
    }
    Ok(())
}
