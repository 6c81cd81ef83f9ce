//! `ecmsim bench episode`: the env step (actions, render, scoring) against the render alone,
//! alternating the two (and which goes first) so that both see the same machine state; prints
//! medians and the overhead ratio as JSON.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;
use ecmsim::episode::{EnvBatch, EnvReset, EpisodeConfig, Task};
use ecmsim::render::{Renderer, RgbdBatch};
use ecmsim::scene::{Scene, SceneSet};

/// Arguments of `ecmsim bench episode`.
#[derive(clap::Args)]
pub struct BenchEpisodeArgs {
    /// Scene set folder.
    #[arg(long)]
    pub scenes: PathBuf,
    /// Envs in the batch (spread over the first 8 train scenes).
    #[arg(long, default_value_t = 64)]
    pub envs: usize,
    /// Pairs of measurements.
    #[arg(long, default_value_t = 60)]
    pub repeats: usize,
}

/// Runs the measurement and prints one JSON line.
pub fn bench_episode(args: &BenchEpisodeArgs) -> Result<()> {
    let (dir, n_envs, repeats) = (args.scenes.as_path(), args.envs, args.repeats);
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
        let done: Vec<EnvReset> = envs
            .envs()
            .iter()
            .enumerate()
            .filter(|(_, e)| e.done)
            .map(|(k, _)| EnvReset::new(k, i as u64))
            .collect();
        if !done.is_empty() {
            envs.reset(&done)?;
        }
        // The renderers hold the same scenes in the same slots, so the envs' views fit both.
        let views = envs.views(&(0..envs.len()).collect::<Vec<_>>());
        let actions = vec![[0.05, -0.05, 0.0, 0.02, 0.0, -0.02]; n_envs];
        let mut render = || -> Result<f64> {
            let t = std::time::Instant::now();
            plain.render(&views, &mut out)?;
            Ok(t.elapsed().as_secs_f64())
        };
        // Whichever runs second finds the scenes warmer in the cache (about 1 % here), so the
        // two take turns going first.
        let mut step = || -> Result<f64> {
            let t = std::time::Instant::now();
            envs.step(&actions)?;
            Ok(t.elapsed().as_secs_f64())
        };
        let (r, s) = if i % 2 == 0 {
            let r = render()?;
            (r, step()?)
        } else {
            let s = step()?;
            (render()?, s)
        };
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
