//! The paper's evaluation metrics (DESIGN.md §2): success rate, action efficiency and steps, per
//! scene and aggregated as mean ± std across scenes. One implementation; the committed test
//! vectors (`tests/data/metrics_vectors.json`) pin it for every other language.

use serde::{Deserialize, Serialize};

use crate::stats::MeanStd;

/// What the metrics need from one finished episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Reached the expert endpoint (Δp < 2 mm and Δr < 5°) before truncation.
    pub success: bool,
    /// Actions taken, T ≥ 1.
    pub steps: usize,
    /// Camera position at the start, P¹ (mm).
    pub start: [f64; 3],
    /// Camera position at the end, P^T (mm).
    pub end: [f64; 3],
}

/// Metrics over a set of episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Episodes counted.
    pub episodes: usize,
    /// Success rate in percent (the paper's tables use %).
    pub success_rate: f64,
    /// Action efficiency `Σ sr·‖P¹ − P^T‖/T / Σ sr` (mm per step); `None` without a success.
    pub action_efficiency: Option<f64>,
    /// Mean episode length in steps over all episodes (failures count their full length).
    pub steps: f64,
}

/// Computes the metrics of a list of episodes (of one scene, or pooled).
pub fn metrics(episodes: &[EpisodeRecord]) -> Metrics {
    let n = episodes.len();
    let successes: Vec<&EpisodeRecord> = episodes.iter().filter(|e| e.success).collect();
    let efficiency = |e: &EpisodeRecord| {
        let d: f64 = (0..3)
            .map(|k| (e.start[k] - e.end[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        d / e.steps.max(1) as f64
    };
    Metrics {
        episodes: n,
        success_rate: if n == 0 {
            0.0
        } else {
            100.0 * successes.len() as f64 / n as f64
        },
        action_efficiency: (!successes.is_empty())
            .then(|| successes.iter().map(|e| efficiency(e)).sum::<f64>() / successes.len() as f64),
        steps: if n == 0 {
            0.0
        } else {
            episodes.iter().map(|e| e.steps as f64).sum::<f64>() / n as f64
        },
    }
}

/// Per-scene metrics aggregated across scenes, as the paper reports them (mean ± std across
/// scenes; a scene without a success has no action efficiency and is left out of that column).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    /// Success rate (%) across scenes.
    pub success_rate: MeanStd,
    /// Action efficiency (mm/step) across the scenes that have one.
    pub action_efficiency: MeanStd,
    /// Steps across scenes.
    pub steps: MeanStd,
    /// Number of scenes.
    pub scenes: usize,
}

/// Aggregates per-scene metrics.
pub fn summarize(per_scene: &[Metrics]) -> Summary {
    let col = |f: &dyn Fn(&Metrics) -> Option<f64>| {
        MeanStd::of(&per_scene.iter().filter_map(f).collect::<Vec<_>>())
    };
    Summary {
        success_rate: col(&|m| Some(m.success_rate)),
        action_efficiency: col(&|m| m.action_efficiency),
        steps: col(&|m| Some(m.steps)),
        scenes: per_scene.len(),
    }
}
