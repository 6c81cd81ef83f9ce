//! The documented task reward, for the pure-RL baseline and sanity checks (the imitation
//! learner replaces it with its own).
//!
//! `r = progress + success_bonus·[success] − out_of_scene_penalty·[out of scene]`, where progress
//! is the decrease of the normalized error `Δp/ε_p + Δr/ε_r` (ε: the success thresholds) over
//! the step, scaled by `progress_scale`. A step that closes the gap by one threshold's worth
//! earns `progress_scale`.

use serde::{Deserialize, Serialize};

/// Reward weights.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RewardConfig {
    /// Multiplies the decrease of the normalized error. Default 1.
    pub progress_scale: f64,
    /// Added on success. Default 10.
    pub success_bonus: f64,
    /// Subtracted when the camera leaves the scene. Default 10.
    pub out_of_scene_penalty: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            progress_scale: 1.0,
            success_bonus: 10.0,
            out_of_scene_penalty: 10.0,
        }
    }
}

/// The normalized error of a pose: Δp/ε_p + Δr/ε_r.
pub fn normalized_error(dp: f64, dr: f64, eps_p: f64, eps_r: f64) -> f64 {
    dp / eps_p + dr / eps_r
}

/// The reward of one step from the normalized errors before and after it.
pub fn task_reward(cfg: &RewardConfig, before: f64, after: f64, success: bool, out_of_scene: bool) -> f64 {
    let mut r = cfg.progress_scale * (before - after);
    if success {
        r += cfg.success_bonus;
    }
    if out_of_scene {
        r -= cfg.out_of_scene_penalty;
    }
    r
}
