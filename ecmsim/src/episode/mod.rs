//! Laparoscope episodes over many scenes: reset to a start near the expert's, step with
//! normalized 6-D camera motions, render all envs of a batch in one renderer call, and score
//! against the expert's final view (success within 2 mm / 5°, 16 steps at most).
//!
//! Semantics (the server and the Python envs follow them):
//! - `terminated`: success, or the camera left the scene ([`OutOfScene`]); `truncated`: the
//!   step limit was reached without either. Both end the episode; the next call for that env
//!   must be `reset` (no autoreset here: the caller decides).
//! - Actions outside [-1, 1] are clipped and flagged in [`StepInfo::clipped`]; NaN/inf actions are
//!   rejected with [`EpisodeError::NonFiniteAction`] before anything moves.
//! - Determinism: an env's start depends only on its scene and reset seed.

mod batch;
mod expert;
mod reward;
mod seeding;
mod task;

pub use batch::{EnvBatch, EnvReset, EnvSlot, StepInfo};
pub use expert::{expert_action, expert_path_from};
pub use reward::{RewardConfig, task_reward};
pub use seeding::{eval_start_seed, mix};
pub use task::Task;

use serde::{Deserialize, Serialize};

use crate::augment::{PreprocessConfig, SptaConfig};
use crate::pose::ActionLimits;

/// Episode rules; defaults are the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EpisodeConfig {
    /// Steps before truncation. Default 16.
    pub max_steps: usize,
    /// Success position threshold Δp (mm). Default 2.
    pub success_position_mm: f64,
    /// Success rotation threshold Δr (rad). Default 5°.
    pub success_rotation_rad: f64,
    /// Action scaling.
    pub limits: ActionLimits,
    /// The camera is lost when farther than this from the expert's final position (mm).
    /// Default 60 (starts are at most ≈ 22 mm away).
    pub max_goal_distance_mm: f64,
    /// The camera has hit the tissue when the median depth of the central image region is
    /// below this (mm). Default 6. Steps are ≤ 2.6 mm, so this fires before the camera can
    /// pass through a surface.
    pub min_clearance_mm: f64,
    /// The camera is lost when fewer than this fraction of pixels see any point. Default 0.2.
    pub min_coverage: f64,
    /// Expert-path preprocessing (smoothing, resampling).
    pub preprocess: PreprocessConfig,
    /// Start sampling (the workspace cube and orientation variation of SPTA).
    pub start: SptaConfig,
    /// The task reward.
    pub reward: RewardConfig,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self {
            max_steps: 16,
            success_position_mm: 2.0,
            success_rotation_rad: 5f64.to_radians(),
            limits: ActionLimits::default(),
            max_goal_distance_mm: 60.0,
            min_clearance_mm: 6.0,
            min_coverage: 0.2,
            preprocess: PreprocessConfig::default(),
            start: SptaConfig::default(),
            reward: RewardConfig::default(),
        }
    }
}

/// Why an episode ended outside the scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutOfScene {
    /// Too far from the expert's final view.
    Lost,
    /// Touching (about to pass through) the tissue.
    Collision,
    /// Looking at emptiness: almost no pixel sees the scene.
    Empty,
}

/// What can go wrong with an episode call.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// An action component is NaN or infinite.
    #[error("env {env}: action component {component} is {value} (actions must be finite)")]
    NonFiniteAction {
        /// Env index in the batch.
        env: usize,
        /// 0..6.
        component: usize,
        /// The value.
        value: f64,
    },
    /// The number of actions differs from the number of envs.
    #[error("expected {expected} actions (one per env), got {got}")]
    WrongActionCount {
        /// Envs in the batch.
        expected: usize,
        /// Actions given.
        got: usize,
    },
    /// `step` on an env whose episode has ended (or never started).
    #[error("env {env} needs a reset before it can step ({why})")]
    NeedsReset {
        /// Env index.
        env: usize,
        /// `never reset` or `episode ended`.
        why: &'static str,
    },
    /// An env index out of range.
    #[error("env {env} does not exist (batch of {count})")]
    UnknownEnv {
        /// Index given.
        env: usize,
        /// Batch size.
        count: usize,
    },
    /// An env named twice in one reset/step.
    #[error("env {env} appears more than once in one call")]
    DuplicateEnv {
        /// Env index.
        env: usize,
    },
    /// A scene index out of range.
    #[error("scene {scene} does not exist ({count} scenes)")]
    UnknownScene {
        /// Index given.
        scene: usize,
        /// Scenes available.
        count: usize,
    },
    /// The expert trajectory could not be preprocessed.
    #[error("scene `{scene}`: {source}")]
    Augment {
        /// Scene name.
        scene: String,
        /// Why.
        source: crate::augment::AugmentError,
    },
    /// Rendering failed.
    #[error(transparent)]
    Render(#[from] crate::render::RenderError),
}
