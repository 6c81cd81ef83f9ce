//! `ecmsim expert`: evaluate the expert (or the image-only servo) on a split from the canonical
//! evaluation starts ([`ecmsim::evaluate`]) and print the paper's metrics row, or JSON with every
//! scene and episode.

use std::path::PathBuf;

use anyhow::Result;
use ecmsim::evaluate::{EvalConfig, EvalPolicy, evaluate};
use ecmsim::scene::SceneSet;

/// Arguments of `ecmsim expert`.
#[derive(clap::Args)]
pub struct ExpertArgs {
    /// Scene set folder.
    #[arg(long)]
    pub scenes: PathBuf,
    /// Split to evaluate (`train`, `test` or `all`).
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Episodes per scene.
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Evaluation seed: episode k of scene S starts at `eval_start_seed(seed, S, k)`, the
    /// same start the server gives a `reset` with `episodes` (and so `illc eval`, whose
    /// default seed this is too).
    #[arg(long, default_value_t = 12345)]
    pub seed: u64,
    /// `expert` (the scene's expert) or `servo` (the image-only visual servo: rendered
    /// RGB-D and intrinsics only, `view_goal`).
    #[arg(long, value_enum, default_value_t = EvalPolicy::Expert)]
    pub policy: EvalPolicy,
    /// Print JSON instead of markdown.
    #[arg(long)]
    pub json: bool,
}

/// Runs the evaluation (160×128, `--renderer auto`) and prints it as a markdown row or JSON.
pub fn expert(args: &ExpertArgs) -> Result<()> {
    let ExpertArgs {
        scenes: ref dir,
        ref split,
        episodes,
        seed,
        policy,
        json,
    } = *args;
    let set = SceneSet::load(dir)?;
    let cfg = EvalConfig {
        policy,
        episodes,
        seed,
        ..EvalConfig::default()
    };
    let eval = evaluate(&set, split, &cfg)?;
    let summary = eval.summary;
    if json {
        let rows: Vec<_> = eval
            .per_scene
            .iter()
            .map(|s| {
                let outcomes: Vec<_> = s
                    .episodes
                    .iter()
                    .map(|r| serde_json::json!({ "success": r.success, "steps": r.steps }))
                    .collect();
                serde_json::json!({ "scene": s.scene, "metrics": s.metrics, "episodes": outcomes })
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
