//! `ecmsim bench render`: render throughput (frames/s) per batch size, on one scene and on
//! mixed scenes, at each level of detail asked for (with the approximate renders' quality
//! against the exact one).

use std::path::PathBuf;

use anyhow::{Context, Result};
use ecmsim::render::parity::{self, Parity, Quality};
use ecmsim::render::{Detail, Renderer, RendererKind, RgbdBatch, View, create_with_detail};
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
    /// Levels of detail to time, comma separated (`exact,lod`: both in one run, the LOD
    /// renders' quality measured against the exact ones on the mixed-scene views and reported
    /// against the bounds of `render::parity`).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "exact")]
    pub detail: Vec<Detail>,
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
    /// Also render the mixed-scene views (up to 64) on the CPU backend at the same detail and
    /// compare: coverage, colour and depth within the bounds of `render::parity` (the CPU/wgpu
    /// parity check on a machine where no test binary travels). Fails, after the report, when a
    /// bound breaks.
    #[arg(long)]
    pub check_parity: bool,
}

/// One level of detail's timings.
#[derive(serde::Serialize)]
struct DetailRun {
    detail: Detail,
    renderer: String,
    one_scene: Vec<ecmsim::bench::BatchResult>,
    mixed_scenes: Vec<ecmsim::bench::BatchResult>,
    /// Points drawn per mixed-scene frame, on average, and the same as a fraction of the points
    /// inside the frustum (what the exact render draws).
    points_drawn: f64,
    drawn_fraction: f64,
    /// Against the exact render of the same mixed-scene views (when `exact` was timed too).
    #[serde(skip_serializing_if = "Option::is_none")]
    quality: Option<Quality>,
    /// `--check-parity`: this renderer against the CPU backend at the same detail.
    #[serde(skip_serializing_if = "Option::is_none")]
    parity: Option<Parity>,
}

/// What `--json` prints; the top-level timings are the first detail's.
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
    #[serde(skip_serializing_if = "Option::is_none")]
    parity: Option<Parity>,
    /// The exact render against itself with every camera moved [`ALIASING_SHIFT_MM`] sideways:
    /// how much the image changes for a motion far below one action step (context for the LOD
    /// quality figures).
    #[serde(skip_serializing_if = "Option::is_none")]
    exact_shifted: Option<Quality>,
    details: Vec<DetailRun>,
}

/// The sideways camera motion of the `exact_shifted` comparison (mm; an action step is 1.5).
const ALIASING_SHIFT_MM: f64 = 0.05;

/// Mean points a frame draws at `detail`, and at `exact` (the chunks inside the frustum).
fn drawn_points(scenes: &[&Scene], views: &[View], detail: Detail) -> (f64, f64) {
    let (mut drawn, mut visible) = (0usize, 0usize);
    let mut strides = Vec::new();
    for v in views {
        let cloud = &scenes[v.scene].cloud;
        let p = ecmsim::render::ViewParams::new(v);
        ecmsim::render::lod::strides(&p, cloud, detail, &mut strides);
        for (c, &s) in strides.iter().enumerate() {
            let n = cloud.chunk_range(c).len();
            if s != ecmsim::render::lod::CULLED {
                drawn += n.div_ceil(s as usize);
                visible += n;
            }
        }
    }
    let k = views.len().max(1) as f64;
    (drawn as f64 / k, visible as f64 / k)
}

/// Up to 64 of the views, rendered.
fn render_views(renderer: &mut dyn Renderer, views: &[View]) -> Result<RgbdBatch> {
    let mut out = RgbdBatch::default();
    renderer.render(&views[..views.len().min(64)], &mut out)?;
    Ok(out)
}

/// Times the renderer at each batch size and prints the table (or JSON).
pub fn bench_render(args: &BenchRenderArgs) -> Result<()> {
    let BenchRenderArgs {
        scenes: ref dir,
        batch: ref batches,
        renderer: kind,
        detail: ref details,
        mixed,
        seconds,
        width,
        height,
        json,
        ref export_views,
        check_parity,
    } = *args;
    let set = SceneSet::load(dir)?;
    let scenes: Vec<&Scene> = set.scenes.iter().take(mixed.max(1)).collect();
    let max_batch = batches.iter().copied().max().unwrap_or(1);
    // Slots are the scenes' positions for every renderer (added in the same order).
    let slots: Vec<usize> = (0..scenes.len()).collect();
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
    let mut exact_render = None;
    let mut exact_shifted = None;
    let mut runs = Vec::new();
    // Exact first, so the LOD runs can be measured against it.
    let mut order = details.clone();
    order.sort_by_key(|d| *d != Detail::Exact);
    order.dedup();
    for &detail in &order {
        let mut renderer = create_with_detail(kind, width, height, detail)?;
        ecmsim::bench::add_scenes(renderer.as_mut(), &scenes)?;
        let rendered = render_views(renderer.as_mut(), &many)?;
        let quality = match (&exact_render, detail) {
            (Some(exact), Detail::Lod) => Some(parity::quality(exact, &rendered)),
            _ => None,
        };
        let parity = if check_parity {
            let mut cpu = create_with_detail(RendererKind::Cpu, width, height, detail)?;
            ecmsim::bench::add_scenes(cpu.as_mut(), &scenes)?;
            Some(parity::compare(&render_views(cpu.as_mut(), &many)?, &rendered))
        } else {
            None
        };
        if detail == Detail::Exact {
            let shift = nalgebra::Translation3::new(ALIASING_SHIFT_MM, 0.0, 0.0);
            let moved: Vec<View> = many
                .iter()
                .map(|v| View {
                    world_from_camera: v.world_from_camera * shift,
                    ..*v
                })
                .collect();
            exact_shifted = Some(parity::quality(
                &rendered,
                &render_views(renderer.as_mut(), &moved)?,
            ));
            exact_render = Some(rendered);
        }
        let (drawn, visible) = drawn_points(&scenes, &many, detail);
        runs.push(DetailRun {
            detail,
            renderer: renderer.name(),
            one_scene: ecmsim::bench::time_batches(renderer.as_mut(), &one, batches, seconds)?,
            mixed_scenes: ecmsim::bench::time_batches(renderer.as_mut(), &many, batches, seconds)?,
            points_drawn: drawn,
            drawn_fraction: drawn / visible.max(1.0),
            quality,
            parity,
        });
    }
    let first = &runs[0];
    let report = BenchReport {
        renderer: first.renderer.clone(),
        width,
        height,
        threads: rayon::current_num_threads(),
        points_per_scene: scenes.iter().map(|s| s.cloud.len() as f64).sum::<f64>() / scenes.len() as f64,
        one_scene: first.one_scene.clone(),
        mixed_scenes: first.mixed_scenes.clone(),
        mixed_count: scenes.len(),
        parity: first.parity.clone(),
        exact_shifted,
        details: runs,
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{}x{}, {:.0} points/scene, {} threads",
            width, height, report.points_per_scene, report.threads
        );
        for run in &report.details {
            println!(
                "renderer: {} (detail {}; {:.0} points drawn a frame, {:.1} % of those in the frustum)",
                run.renderer,
                run.detail,
                run.points_drawn,
                100.0 * run.drawn_fraction
            );
            for (name, rows) in [("one scene", &run.one_scene), ("mixed scenes", &run.mixed_scenes)] {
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
            if let Some(q) = &run.quality {
                println!(
                    "  against exact ({} frames): median depth error {:.3} mm (p99 {:.3}), valid-pixel \
                     agreement {:.4}, RGB PSNR {:.2} dB",
                    q.frames, q.median_abs_depth_mm, q.p99_abs_depth_mm, q.valid_agreement, q.psnr_db
                );
            }
            if let Some(p) = &run.parity {
                println!(
                    "  parity against the CPU backend: {} frames, {} shared pixels, {} colour mismatches, \
                     worst coverage difference {} px, worst relative depth {:.1e}",
                    p.frames, p.shared, p.rgb_mismatch, p.worst_coverage_diff, p.worst_rel_depth
                );
            }
        }
    }
    if let (Some(q), false) = (&report.exact_shifted, json) {
        println!(
            "exact against itself, cameras moved {ALIASING_SHIFT_MM} mm sideways: median depth error {:.3} mm, \
             valid-pixel agreement {:.4}, RGB PSNR {:.2} dB",
            q.median_abs_depth_mm, q.valid_agreement, q.psnr_db
        );
    }
    let mut broken = Vec::new();
    for run in &report.details {
        if let Some(p) = &run.parity
            && !p.ok()
        {
            let why = if p.failures.is_empty() {
                "no pixel in common".to_owned()
            } else {
                p.failures.join("; ")
            };
            broken.push(format!(
                "{} is not in parity with the CPU backend: {why}",
                run.renderer
            ));
        }
        // Reported, not fatal: the LOD bounds are a target to measure against.
        if let Some(q) = &run.quality
            && !q.ok()
            && !json
        {
            println!("  outside the LOD bounds: {}", q.failures.join("; "));
        }
    }
    if !broken.is_empty() {
        anyhow::bail!("{}", broken.join("\n"));
    }
    Ok(())
}
