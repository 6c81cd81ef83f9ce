//! The `ecmsim` command line: generate and inspect scenes, render pictures, serve, benchmark.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use ecmsim::generate::{GenerateConfig, generate_set};
use ecmsim::picture::{colorize_depth, contact_sheet, write_rgb_png};
use ecmsim::pose::{Pose, pose_from_tum};
use ecmsim::render::{Renderer, RendererKind, RgbdBatch, View, create};
use ecmsim::scene::{Scene, SceneSet};

mod cli;

/// ECMSim: laparoscope simulator over point-cloud surgical scenes.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// A policy `ecmsim expert` can evaluate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum EvalPolicy {
    /// The expert path (knows the goal).
    Expert,
    /// The image-only visual servo.
    Servo,
}

/// Vulkan's loader prints `error: XDG_RUNTIME_DIR is invalid or not set` on every adapter probe
/// (`--renderer auto` probes) unless that variable names a private directory: give it one.
/// The one `unsafe` of the crate: `set_var` before any thread exists is sound.
#[allow(unsafe_code)]
fn private_runtime_dir() {
    use std::os::unix::fs::PermissionsExt;
    let usable = std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_dir());
    if usable {
        return;
    }
    // One per user (the uid from /proc), as scripts/setup.sh makes it.
    let uid = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find_map(|l| {
                l.strip_prefix("Uid:")?
                    .split_whitespace()
                    .next()
                    .map(String::from)
            })
        })
        .unwrap_or_else(|| "0".into());
    let dir = std::env::temp_dir().join(format!("ecmsim-xdg-{uid}"));
    if std::fs::create_dir_all(&dir).is_ok()
        && std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).is_ok()
    {
        // SAFETY: called first thing in `main`, before any other thread exists.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
    }
}

#[derive(Subcommand)]
enum Command {
    /// Serve the scenes to many clients over Zenoh (protocol/PROTOCOL.md).
    Serve(cli::serve::ServeArgs),
    /// A Zenoh router that servers and clients on other machines connect to (docker-compose.yml).
    Router(cli::router::RouterArgs),
    /// Scene sets: generate the synthetic benchmark, print statistics.
    Scenes {
        #[command(subcommand)]
        command: ScenesCommand,
    },
    /// Render a scene to PNG files (RGB and colour-mapped depth).
    Render(RenderArgs),
    /// Run the expert policy from random starts and print SR, action efficiency and steps per
    /// scene and overall (mean ± std across scenes), as the paper's "Expert policy" row.
    Expert {
        /// Scene set folder.
        #[arg(long)]
        scenes: PathBuf,
        /// Split to evaluate (`train`, `test` or `all`).
        #[arg(long, default_value = "test")]
        split: String,
        /// Episodes per scene.
        #[arg(long, default_value_t = 50)]
        episodes: usize,
        /// Evaluation seed: episode k of scene S starts at `eval_start_seed(seed, S, k)`, the
        /// same start the server gives a `reset` with `episodes` (and so `illc eval`, whose
        /// default seed this is too).
        #[arg(long, default_value_t = 12345)]
        seed: u64,
        /// `expert` (the scene's expert) or `servo` (the image-only visual servo: rendered
        /// RGB-D and intrinsics only, `view_goal`).
        #[arg(long, value_enum, default_value_t = EvalPolicy::Expert)]
        policy: EvalPolicy,
        /// Print JSON instead of markdown.
        #[arg(long)]
        json: bool,
    },
    /// Write the (SPTA-augmented) expert demonstrations of a split as safetensors shards plus
    /// index.json (format: docs/demos.md).
    Demos(DemosArgs),
    /// Picture of a scene's trajectories over its point cloud, seen from above and behind the
    /// camera path: raw (red), smoothed (yellow), resampled waypoints (green) and SPTA-augmented
    /// paths (blue), like the paper's trajectory figure.
    PlotTrajectories {
        /// Scene folder.
        #[arg(long)]
        scene: PathBuf,
        /// Augmented paths to draw.
        #[arg(long, default_value_t = 8)]
        rate: usize,
        /// Seed of the augmentation.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
}

#[derive(Subcommand)]
enum ScenesCommand {
    /// Generate synthetic laparoscopy scenes (deterministic per seed).
    Generate {
        /// Number of scenes.
        #[arg(long, default_value_t = 95)]
        count: usize,
        /// How many (after the training scenes) form the `test` split.
        #[arg(long, default_value_t = 15)]
        test: usize,
        /// How many (the last ones) form the `test-large` split (none by default).
        #[arg(long, default_value_t = 0)]
        test_large: usize,
        /// Master seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output folder (created; existing scenes of the same names are overwritten).
        #[arg(long)]
        out: PathBuf,
    },
    /// Print the paper's Table I (num, duration, points, distance) per split.
    Stats {
        /// Scene set folder (with manifest.toml).
        dir: PathBuf,
        /// Print JSON instead of a markdown table.
        #[arg(long)]
        json: bool,
    },
}

/// Arguments of `ecmsim demos`.
#[derive(clap::Args)]
struct DemosArgs {
    /// Scene set folder.
    #[arg(long)]
    scenes: PathBuf,
    /// Split (`train`, `test` or `all`).
    #[arg(long, default_value = "train")]
    split: String,
    /// Augmentation rate R: augmented demonstrations per scene (0 = the expert's only).
    #[arg(long, default_value_t = 32)]
    rate: usize,
    /// Seed of the augmentation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Image width.
    #[arg(long, default_value_t = 160)]
    width: u32,
    /// Image height.
    #[arg(long, default_value_t = 128)]
    height: u32,
    /// Renderer backend.
    #[arg(long, value_enum, default_value_t = RendererKind::Auto)]
    renderer: RendererKind,
    /// Storage type of depth (f16 halves the files).
    #[arg(long, value_enum, default_value_t = ecmsim::demos::DepthStorage::F32)]
    depth: ecmsim::demos::DepthStorage,
}

#[derive(clap::Args)]
struct RenderArgs {
    /// Scene folder.
    #[arg(long)]
    scene: PathBuf,
    /// Camera pose "tx ty tz qx qy qz qw" (world_from_camera, mm).
    #[arg(long, group = "what")]
    pose: Option<String>,
    /// Frame K of the expert trajectory (negative counts from the end: -1 is the final view).
    #[arg(long, group = "what", allow_hyphen_values = true)]
    frame: Option<i64>,
    /// Every frame of the expert trajectory, plus a contact sheet.
    #[arg(long, group = "what")]
    trajectory: bool,
    /// Output path: `X.png` writes X.png and X_depth.png; with --trajectory, a folder.
    #[arg(long)]
    out: PathBuf,
    /// Image width.
    #[arg(long, default_value_t = 160)]
    width: u32,
    /// Image height.
    #[arg(long, default_value_t = 128)]
    height: u32,
    /// Renderer backend.
    #[arg(long, value_enum, default_value_t = RendererKind::Auto)]
    renderer: RendererKind,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Env-steps/s and step latency over Zenoh (loopback), outside-render share, C clients vs one.
    Step(cli::bench_step::BenchStepArgs),
    /// Env step (actions, render, scoring) against the render alone, alternating the two so that
    /// both see the same machine state; prints medians and the overhead ratio.
    Episode {
        /// Scene set folder.
        #[arg(long)]
        scenes: PathBuf,
        /// Envs in the batch (spread over the first 8 train scenes).
        #[arg(long, default_value_t = 64)]
        envs: usize,
        /// Pairs of measurements.
        #[arg(long, default_value_t = 60)]
        repeats: usize,
    },
    /// Render throughput (frames/s) per batch size, on one scene and on mixed scenes.
    Render {
        /// Scene set folder.
        #[arg(long)]
        scenes: PathBuf,
        /// Batch sizes, comma separated.
        #[arg(long, value_delimiter = ',', default_value = "1,16,64")]
        batch: Vec<usize>,
        /// Renderer backend.
        #[arg(long, value_enum, default_value_t = RendererKind::Cpu)]
        renderer: RendererKind,
        /// Scenes in the mixed-scene batches.
        #[arg(long, default_value_t = 8)]
        mixed: usize,
        /// Minimum seconds per measurement.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// Image width.
        #[arg(long, default_value_t = 160)]
        width: u32,
        /// Image height.
        #[arg(long, default_value_t = 128)]
        height: u32,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Also write the one-scene views (projection rows, clipping planes) and the scene folder
        /// as JSON, so other implementations can be timed on exactly the same work.
        #[arg(long)]
        export_views: Option<PathBuf>,
    },
}

fn main() -> Result<()> {
    private_runtime_dir();
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,wgpu=warn,naga=warn".into()),
        )
        .with_writer(std::io::stderr)
        // Colour codes only for people: a log file gets plain text.
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    match Cli::parse().command {
        Command::Scenes { command } => match command {
            ScenesCommand::Generate {
                count,
                test,
                test_large,
                seed,
                out,
            } => generate(count, test, test_large, seed, &out),
            ScenesCommand::Stats { dir, json } => stats(&dir, json),
        },
        Command::Serve(args) => cli::serve::serve(&args),
        Command::Router(args) => cli::router::router(&args),
        Command::Render(args) => render(&args),
        Command::PlotTrajectories {
            scene,
            rate,
            seed,
            out,
        } => plot_trajectories(&scene, rate, seed, &out),
        Command::Expert {
            scenes,
            split,
            episodes,
            seed,
            policy,
            json,
        } => expert(&scenes, &split, episodes, seed, policy, json),
        Command::Demos(args) => demos(&args),
        Command::Bench { command } => match command {
            BenchCommand::Step(args) => cli::bench_step::bench_step(&args),
            BenchCommand::Episode {
                scenes,
                envs,
                repeats,
            } => bench_episode(&scenes, envs, repeats),
            BenchCommand::Render {
                scenes,
                batch,
                renderer,
                mixed,
                seconds,
                width,
                height,
                json,
                export_views,
            } => {
                let opts = BenchOptions {
                    mixed,
                    seconds,
                    size: (width, height),
                    json,
                    export_views,
                };
                bench_render(&scenes, &batch, renderer, &opts)
            }
        },
    }
}

fn generate(count: usize, test: usize, test_large: usize, seed: u64, out: &Path) -> Result<()> {
    if test + test_large > count {
        bail!("--test {test} and --test-large {test_large} together exceed --count {count}");
    }
    let cfg = GenerateConfig {
        count,
        test,
        test_large,
        seed,
        ..GenerateConfig::default()
    };
    let bar = indicatif::ProgressBar::new(count as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:40}] {pos}/{len} scenes, {elapsed} (eta {eta})",
        )?
        .progress_chars("=> "),
    );
    bar.set_prefix("generating");
    let t = std::time::Instant::now();
    let summary = generate_set(&cfg, out, || bar.inc(1))?;
    bar.finish_and_clear();
    eprintln!(
        "wrote {count} scenes ({} train, {test} test, {test_large} test-large) to {} in {:.1} s; \
         {} draw(s) redrawn because the view rule could not be computed; largest rule correction \
         at a goal {:.3} mm / {:.3}°",
        count - test - test_large,
        out.display(),
        t.elapsed().as_secs_f64(),
        summary.redraws,
        summary.worst_goal_residual.0,
        summary.worst_goal_residual.1,
    );
    Ok(())
}

fn stats(dir: &Path, json: bool) -> Result<()> {
    let set = SceneSet::load(dir)?;
    let rows = ecmsim::stats::table(&set);
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print!("{}", ecmsim::stats::markdown(&rows));
    }
    Ok(())
}

fn parse_pose(s: &str) -> Result<Pose> {
    let v: Vec<f64> = s
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>()
                .with_context(|| format!("--pose: `{t}` is not a number"))
        })
        .collect::<Result<_>>()?;
    if v.len() != 7 {
        bail!("--pose needs 7 numbers \"tx ty tz qx qy qz qw\", got {}", v.len());
    }
    pose_from_tum([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]], 1e-3)
        .context("--pose: the quaternion must have unit norm and all values must be finite")
}

fn render(args: &RenderArgs) -> Result<()> {
    let scene = Scene::load(&args.scene)?;
    let poses: Vec<Pose> = if let Some(p) = &args.pose {
        vec![parse_pose(p)?]
    } else if let Some(k) = args.frame {
        let n = scene.trajectory.len() as i64;
        let i = if k < 0 { n + k } else { k };
        if !(0..n).contains(&i) {
            bail!("--frame {k} is outside the trajectory's {n} frames");
        }
        vec![scene.trajectory.poses[i as usize]]
    } else if args.trajectory {
        scene.trajectory.poses.clone()
    } else {
        bail!("give one of --pose, --frame or --trajectory");
    };
    let mut renderer = create(args.renderer, args.width, args.height)?;
    let slot = renderer.add_scene(Arc::new(scene.cloud.clone()))?;
    let intrinsics = scene.meta.intrinsics.scaled_to(args.width, args.height);
    let views: Vec<View> = poses
        .iter()
        .map(|p| View {
            scene: slot,
            world_from_camera: *p,
            intrinsics,
            near: scene.meta.near as f32,
            far: scene.meta.far as f32,
        })
        .collect();
    let mut batch = RgbdBatch::default();
    renderer.render(&views, &mut batch)?;
    let (w, h) = (args.width, args.height);
    if args.trajectory {
        std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
        for f in 0..batch.frames {
            write_pair(&args.out.join(format!("frame_{f:03}.png")), w, h, &batch, f)?;
        }
        let (sw, sh, sheet) = contact_sheet(&batch, 8);
        let path = args.out.join("contact_sheet.png");
        write_rgb_png(&path, sw, sh, &sheet)?;
        eprintln!("wrote {} frames and {}", batch.frames, path.display());
    } else {
        if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
        }
        write_pair(&args.out, w, h, &batch, 0)?;
        eprintln!("wrote {} and its _depth.png", args.out.display());
    }
    Ok(())
}

/// Writes `X.png` (RGB) and `X_depth.png` (colour-mapped depth).
fn write_pair(path: &Path, w: u32, h: u32, batch: &RgbdBatch, frame: usize) -> Result<()> {
    write_rgb_png(path, w, h, batch.rgb_frame(frame))
        .with_context(|| format!("writing {}", path.display()))?;
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    let depth_path = path.with_file_name(format!("{stem}_depth.png"));
    write_rgb_png(&depth_path, w, h, &colorize_depth(batch.depth_frame(frame)))
        .with_context(|| format!("writing {}", depth_path.display()))?;
    Ok(())
}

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
}

struct BenchOptions {
    mixed: usize,
    seconds: f64,
    size: (u32, u32),
    json: bool,
    export_views: Option<PathBuf>,
}

fn bench_render(dir: &Path, batches: &[usize], kind: RendererKind, opts: &BenchOptions) -> Result<()> {
    let BenchOptions {
        mixed,
        seconds,
        size: (width, height),
        json,
        ..
    } = *opts;
    let set = SceneSet::load(dir)?;
    let mut renderer = create(kind, width, height)?;
    let scenes: Vec<&Scene> = set.scenes.iter().take(mixed.max(1)).collect();
    let slots = ecmsim::bench::add_scenes(renderer.as_mut(), &scenes)?;
    let max_batch = batches.iter().copied().max().unwrap_or(1);
    let one = ecmsim::bench::sample_views(&scenes[..1], &slots[..1], max_batch, width, height, 1);
    let many = ecmsim::bench::sample_views(&scenes, &slots, max_batch, width, height, 2);
    if let Some(path) = &opts.export_views {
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
    let report = BenchReport {
        renderer: renderer.name(),
        width,
        height,
        threads: rayon::current_num_threads(),
        points_per_scene: scenes.iter().map(|s| s.cloud.len() as f64).sum::<f64>() / scenes.len() as f64,
        one_scene: ecmsim::bench::time_batches(renderer.as_mut(), &one, batches, seconds)?,
        mixed_scenes: ecmsim::bench::time_batches(renderer.as_mut(), &many, batches, seconds)?,
        mixed_count: scenes.len(),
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
    Ok(())
}

fn bench_episode(dir: &Path, n_envs: usize, repeats: usize) -> Result<()> {
    use ecmsim::episode::{EnvBatch, EpisodeConfig, Task};
    let set = SceneSet::load(dir)?;
    let cfg = EpisodeConfig::default();
    let (w, h) = (160, 128);
    let scenes: Vec<&Scene> = set.scenes.iter().take(8).collect();
    let mut renderer = ecmsim::render::CpuRenderer::new(w, h);
    let slots = ecmsim::bench::add_scenes(&mut renderer, &scenes)?;
    let tasks = scenes
        .iter()
        .map(|s| Task::new(s, &cfg).map(Arc::new))
        .collect::<Result<Vec<_>, _>>()?;
    let env_tasks: Vec<usize> = (0..n_envs).map(|i| i % scenes.len()).collect();
    let mut plain = ecmsim::render::CpuRenderer::new(w, h);
    ecmsim::bench::add_scenes(&mut plain, &scenes)?;
    let mut envs = EnvBatch::new(Box::new(renderer), tasks, slots, &env_tasks, cfg)?;
    let mut out = RgbdBatch::default();
    let (mut t_render, mut t_step) = (Vec::new(), Vec::new());
    for i in 0..repeats + 1 {
        let done: Vec<(usize, u64, Option<usize>)> = envs
            .envs()
            .iter()
            .enumerate()
            .filter(|(_, e)| e.done)
            .map(|(k, _)| (k, i as u64, None))
            .collect();
        if !done.is_empty() {
            envs.reset(&done)?;
        }
        // The renderers hold the same scenes in the same slots, so the envs' views fit both.
        let views = envs.views(&(0..envs.len()).collect::<Vec<_>>());
        let t = std::time::Instant::now();
        plain.render(&views, &mut out)?;
        let r = t.elapsed().as_secs_f64();
        let actions = vec![[0.05, -0.05, 0.0, 0.02, 0.0, -0.02]; n_envs];
        let t = std::time::Instant::now();
        envs.step(&actions)?;
        let s = t.elapsed().as_secs_f64();
        if i > 0 {
            t_render.push(r);
            t_step.push(s);
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (r, s) = (median(&mut t_render), median(&mut t_step));
    println!(
        "{}",
        serde_json::json!({
            "envs": n_envs, "repeats": repeats, "render_ms": r * 1e3, "step_ms": s * 1e3,
            "step_over_render": s / r, "threads": rayon::current_num_threads(),
        })
    );
    Ok(())
}

fn expert(dir: &Path, split: &str, episodes: usize, seed: u64, policy: EvalPolicy, json: bool) -> Result<()> {
    use ecmsim::episode::{EnvBatch, EpisodeConfig, Task, eval_start_seed};
    use ecmsim::metrics::{EpisodeRecord, metrics, summarize};
    use rayon::prelude::*;
    let set = SceneSet::load(dir)?;
    let ids = set
        .split(split)
        .with_context(|| format!("the manifest has no split `{split}`"))?;
    if ids.is_empty() || episodes == 0 {
        bail!(
            "nothing to evaluate: split `{split}` has {} scenes, {episodes} episodes each",
            ids.len()
        );
    }
    let cfg = EpisodeConfig::default();
    let mut renderer = create(RendererKind::Auto, 160, 128)?;
    let scenes: Vec<&Scene> = ids.iter().map(|&i| &set.scenes[i]).collect();
    let slots = ecmsim::bench::add_scenes(renderer.as_mut(), &scenes)?;
    let tasks = scenes
        .iter()
        .map(|s| Task::new(s, &cfg).map(Arc::new))
        .collect::<Result<Vec<_>, _>>()?;
    let env_tasks: Vec<usize> = (0..scenes.len())
        .flat_map(|t| std::iter::repeat_n(t, episodes))
        .collect();
    let mut envs = EnvBatch::new(renderer, tasks, slots, &env_tasks, cfg)?;
    let resets: Vec<(usize, u64, Option<usize>)> = (0..env_tasks.len())
        .map(|e| {
            let name = &scenes[e / episodes].name;
            (e, eval_start_seed(seed, name, (e % episodes) as u64), None)
        })
        .collect();
    envs.reset(&resets)?;
    let starts: Vec<[f64; 3]> = envs
        .envs()
        .iter()
        .map(|e| e.pose.translation.vector.into())
        .collect();
    let mut records: Vec<Option<EpisodeRecord>> = vec![None; env_tasks.len()];
    while records.iter().any(Option::is_none) {
        let active: Vec<usize> = (0..env_tasks.len()).filter(|&e| records[e].is_none()).collect();
        let actions: Vec<[f64; 6]> = match policy {
            EvalPolicy::Expert => {
                let all = envs.expert_actions();
                active.iter().map(|&e| all[e]).collect()
            }
            EvalPolicy::Servo => {
                let (obs, limits) = (envs.observation(), envs.config().limits);
                let k: Vec<_> = active
                    .iter()
                    .map(|&e| {
                        envs.tasks()[envs.envs()[e].task]
                            .intrinsics
                            .scaled_to(obs.width, obs.height)
                    })
                    .collect();
                active
                    .par_iter()
                    .zip(k)
                    .map(|(&e, k)| {
                        let view = ecmsim::view_goal::estimate_goal(obs.rgb_frame(e), obs.depth_frame(e), &k);
                        ecmsim::view_goal::servo_action(view.as_ref(), &limits)
                    })
                    .collect()
            }
        };
        for (k, info) in envs.step_envs(&active, &actions)?.into_iter().enumerate() {
            if info.terminated || info.truncated {
                let e = active[k];
                records[e] = Some(EpisodeRecord {
                    // Success takes precedence over out-of-scene in the batch: one rule.
                    success: info.success,
                    steps: info.steps,
                    start: starts[e],
                    end: [info.pose[0], info.pose[1], info.pose[2]],
                });
            }
        }
    }
    let records: Vec<EpisodeRecord> = records.into_iter().flatten().collect();
    let per_scene: Vec<_> = records.chunks(episodes).map(metrics).collect();
    let summary = summarize(&per_scene);
    if json {
        let rows: Vec<_> = scenes
            .iter()
            .zip(&per_scene)
            .zip(records.chunks(episodes))
            .map(|((s, m), eps)| {
                let outcomes: Vec<_> = eps
                    .iter()
                    .map(|r| serde_json::json!({ "success": r.success, "steps": r.steps }))
                    .collect();
                serde_json::json!({ "scene": s.name, "metrics": m, "episodes": outcomes })
            })
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "policy": format!("{policy:?}").to_lowercase(), "split": split, "episodes_per_scene": episodes, "seed": seed,
                "per_scene": rows, "summary": summary,
            }))?
        );
    } else {
        println!(
            "| policy | split | scenes | SR / % | a_eff / mm per step | steps |\n|---|---|---|---|---|---|"
        );
        println!(
            "| {} | {split} | {} | {} | {} | {} |",
            format!("{policy:?}").to_lowercase(),
            summary.scenes,
            summary.success_rate,
            summary.action_efficiency,
            summary.steps
        );
    }
    Ok(())
}

fn demos(args: &DemosArgs) -> Result<()> {
    let DemosArgs {
        scenes: dir,
        split,
        rate,
        seed,
        out,
        width,
        height,
        renderer: kind,
        depth,
    } = args;
    let (dir, split, rate, seed, out) = (dir.as_path(), split.as_str(), *rate, *seed, out.as_path());
    let (width, height, kind, depth) = (*width, *height, *kind, *depth);
    use ecmsim::demos::{DemoConfig, write_demos};
    let mut set = SceneSet::load(dir)?;
    let ids = set
        .split(split)
        .with_context(|| format!("the manifest has no split `{split}`"))?;
    let mut renderer = create(kind, width, height)?;
    // The renderer takes the clouds; the scenes keep their trajectories and metadata.
    let slots = ids
        .iter()
        .map(|&i| renderer.add_scene(Arc::new(std::mem::take(&mut set.scenes[i].cloud))))
        .collect::<Result<Vec<_>, _>>()?;
    let scenes: Vec<&Scene> = ids.iter().map(|&i| &set.scenes[i]).collect();
    let mut cfg = DemoConfig {
        seed,
        depth,
        ..DemoConfig::default()
    };
    cfg.spta.rate = rate;
    let bar = indicatif::ProgressBar::new(scenes.len() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:40}] {pos}/{len} scenes, {elapsed} (eta {eta})",
        )?
        .progress_chars("=> "),
    );
    bar.set_prefix("demos");
    let index = write_demos(&scenes, &ids, &slots, renderer.as_mut(), &cfg, out, || bar.inc(1))?;
    bar.finish_and_clear();
    eprintln!(
        "wrote {} transitions from {} demonstrations ({} scenes, R = {rate}) in {} shards to {}",
        index.transitions,
        index.demonstrations,
        index.scenes.len(),
        index.shards.len(),
        out.display()
    );
    Ok(())
}

fn plot_trajectories(dir: &Path, rate: usize, seed: u64, out: &Path) -> Result<()> {
    use ecmsim::augment::{PreprocessConfig, SptaConfig, augment, expert_demonstration, smooth};
    use nalgebra::Vector3;
    let scene = Scene::load(dir)?;
    let pre = PreprocessConfig::default();
    let smoothed = smooth(&scene.trajectory, pre.window)?;
    let expert = expert_demonstration(&scene.trajectory, &pre)?;
    let augmented = augment(
        &expert,
        &SptaConfig {
            rate,
            ..SptaConfig::default()
        },
        seed,
    )?;
    // A viewpoint beside the path and a little above it, looking slightly down so that the
    // field lies behind the paths; the distance scales with the path's extent.
    let positions: Vec<Vector3<f64>> = scene
        .trajectory
        .poses
        .iter()
        .map(|p| p.translation.vector)
        .collect();
    let centre = positions.iter().sum::<Vector3<f64>>() / positions.len() as f64;
    let start = positions[0];
    let end = expert.endpoint().translation.vector;
    let along = (end - start).try_normalize(1e-6).unwrap_or(Vector3::x());
    let side = along
        .cross(&Vector3::z())
        .try_normalize(1e-6)
        .unwrap_or(Vector3::y());
    let reach = (end - start).norm().max(4.0) * 2.2 + 6.0;
    let eye = centre + side * reach + Vector3::z() * (reach * 0.6);
    let target = centre - Vector3::z() * (reach * 0.3);
    let pose = ecmsim::pose::look_at(&eye, &target, &Vector3::z());
    let (w, h) = (960, 768);
    let intrinsics = scene.meta.intrinsics.scaled_to(w, h);
    let mut renderer = create(RendererKind::Cpu, w, h)?;
    renderer.add_scene(Arc::new(scene.cloud.clone()))?;
    let mut batch = RgbdBatch::default();
    let view = View {
        scene: 0,
        world_from_camera: pose,
        intrinsics,
        near: 1.0,
        far: 500.0,
    };
    renderer.render(&[view], &mut batch)?;
    // Dim the scene so the paths stand out.
    let mut rgb: Vec<u8> = batch.rgb.iter().map(|&c| (c as f32 * 0.6) as u8).collect();
    let project = |poses: &[Pose]| -> Vec<(f64, f64)> {
        poses
            .iter()
            .map(|p| pose.inverse_transform_point(&p.translation.vector.into()))
            .filter(|c| c.z > 1.0)
            .map(|c| intrinsics.project(&c.coords))
            .collect()
    };
    for a in &augmented {
        ecmsim::picture::draw_polyline(
            &mut rgb,
            w,
            h,
            &project(&a.demonstration.waypoints),
            [70, 140, 255],
        );
    }
    ecmsim::picture::draw_polyline(&mut rgb, w, h, &project(&scene.trajectory.poses), [255, 40, 40]);
    ecmsim::picture::draw_polyline(&mut rgb, w, h, &project(&smoothed.poses), [255, 230, 0]);
    ecmsim::picture::draw_polyline(&mut rgb, w, h, &project(&expert.waypoints), [40, 230, 60]);
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    write_rgb_png(out, w, h, &rgb).with_context(|| format!("writing {}", out.display()))?;
    eprintln!(
        "wrote {} (raw red, smoothed yellow, waypoints green, {} SPTA paths blue)",
        out.display(),
        augmented.len()
    );
    Ok(())
}
