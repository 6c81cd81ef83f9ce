//! Expert demonstrations from raw trajectories, and their shape-preserving augmentation (SPTA),
//! following section III-B of the ILLC paper.
//!
//! The pipeline for one scene:
//!
//! 1. [`smooth`]: first-order Savitzky–Golay filter over positions (per axis) and orientations
//!    (in a local tangent space, free of quaternion sign flips).
//! 2. [`resample`]: waypoints `W_0..W_n` at a fixed separation `d_fixed` along the smoothed path,
//!    measured in a combined translation/rotation metric ([`combined_distance`]) so that pure
//!    rotations are resampled too.
//! 3. [`expert_actions`]: one normalized action per waypoint step (`inv(W_j)·W_{j+1}`, DESIGN.md
//!    §2), split where a step exceeds the action limits. [`Demonstration`] bundles both.
//! 4. [`spta`] / [`augment`]: `R` augmented demonstrations per scene that start at a random pose
//!    near `W_0` and blend into the expert path with an exponentially decaying offset.
//!
//! [`expert_demonstration`] runs steps 1–3, [`demonstrations`] all four, and [`table_steps`]
//! gives the "steps" column of the paper's Table I. Every decision the paper leaves open
//! (DESIGN.md §5) is stated on the function that makes it.

mod actions;
mod resample;
mod smooth;
mod so3;
mod spta;

use serde::{Deserialize, Serialize};

use crate::pose::ActionLimits;
use crate::trajectory::Trajectory;

pub use actions::{ACTION_TOLERANCE, Demonstration, expert_actions};
pub use resample::{MERGE_FRACTION, combined_distance, resample, rotation_scale_mm_per_rad};
pub use smooth::{DEFAULT_WINDOW, effective_window, savgol_linear, smooth, smooth_poses};
pub use so3::{exp_rotation, interpolate_pose, log_rotation, rotation_angle};
pub use spta::{Augmented, Blend, SptaConfig, Workspace, augment, blend_path, path_seed, spta};

/// What can go wrong while preprocessing or augmenting a trajectory.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AugmentError {
    /// The Savitzky–Golay window is even or shorter than 3 (a first-order fit needs 3 samples to
    /// smooth anything).
    #[error("Savitzky–Golay window must be odd and at least 3, got {0}")]
    BadWindow(usize),
    /// The waypoint separation is not in (0, translation limit].
    #[error("d_fixed must be in (0, {limit_mm}] mm (the translation limit), got {d_fixed_mm}")]
    BadSpacing {
        /// The requested separation (mm).
        d_fixed_mm: f64,
        /// The translation limit it may not exceed (mm).
        limit_mm: f64,
    },
    /// Too few poses or waypoints for the operation.
    #[error("{what} needs at least {need} poses, got {got}")]
    TooFewPoses {
        /// The operation.
        what: &'static str,
        /// The minimum.
        need: usize,
        /// What was given.
        got: usize,
    },
    /// A trajectory whose timestamp and pose lists differ in length.
    #[error("trajectory has {poses} poses but {timestamps} timestamps")]
    LengthMismatch {
        /// Number of poses.
        poses: usize,
        /// Number of timestamps.
        timestamps: usize,
    },
    /// A configuration value out of its range.
    #[error("invalid parameter `{name}` = {value}: {expected}")]
    BadParameter {
        /// Field name.
        name: &'static str,
        /// The offending value.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
}

/// Raw expert trajectory preprocessing: smoothing, resampling and action limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PreprocessConfig {
    /// Savitzky–Golay window length (odd, ≥ 3; polyorder is 1). Default 5.
    pub window: usize,
    /// Waypoint separation in the combined metric (mm, with rotations counted as
    /// [`rotation_scale_mm_per_rad`] mm per radian). Must lie in (0, translation limit].
    /// Default 1.0 mm.
    pub d_fixed_mm: f64,
    /// Weight of rotation in the combined metric, as a multiple of
    /// [`rotation_scale_mm_per_rad`] (1.5 mm ≙ 3° at 1.0). 0 gives the paper's position-only
    /// spacing (pure rotations are then split at the action limit). Default 1.0.
    pub rotation_weight: f64,
    /// Action limits: they scale actions and fix the unit of the rotation weight.
    pub limits: ActionLimits,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        Self {
            window: DEFAULT_WINDOW,
            d_fixed_mm: 1.0,
            rotation_weight: 1.0,
            limits: ActionLimits::default(),
        }
    }
}

impl PreprocessConfig {
    /// ρ of the combined metric (mm per radian).
    pub fn rho_mm_per_rad(&self) -> f64 {
        self.rotation_weight * rotation_scale_mm_per_rad(&self.limits)
    }
}

/// Smooths, resamples and converts a raw expert trajectory into its demonstration.
pub fn expert_demonstration(raw: &Trajectory, cfg: &PreprocessConfig) -> Result<Demonstration, AugmentError> {
    let smoothed = smooth(raw, cfg.window)?;
    let waypoints = resample(&smoothed.poses, cfg.d_fixed_mm, cfg.rho_mm_per_rad(), &cfg.limits)?;
    Ok(Demonstration::from_waypoints(waypoints, cfg.limits))
}

/// Expert steps of a scene for Table I: the number of actions of [`expert_demonstration`].
pub fn table_steps(raw: &Trajectory, cfg: &PreprocessConfig) -> Result<usize, AugmentError> {
    Ok(expert_demonstration(raw, cfg)?.steps())
}

/// All demonstrations of one scene: the expert's first, then `spta.rate` augmented ones
/// (path `r` seeded with [`path_seed`]`(seed, r)`).
pub fn demonstrations(
    raw: &Trajectory,
    pre: &PreprocessConfig,
    spta_cfg: &SptaConfig,
    seed: u64,
) -> Result<Vec<Demonstration>, AugmentError> {
    let expert = expert_demonstration(raw, pre)?;
    let augmented = augment(&expert, spta_cfg, seed)?;
    let mut all = Vec::with_capacity(1 + augmented.len());
    all.push(expert);
    all.extend(augmented.into_iter().map(|a| a.demonstration));
    Ok(all)
}

/// Checks that action limits are positive and finite (they divide every action).
fn validate_limits(limits: &ActionLimits) -> Result<(), AugmentError> {
    for (name, value) in [
        ("limits.translation_mm", limits.translation_mm),
        ("limits.rotation_rad", limits.rotation_rad),
    ] {
        if !(value.is_finite() && value > 0.0) {
            return Err(AugmentError::BadParameter {
                name,
                value,
                expected: "a positive finite number",
            });
        }
    }
    Ok(())
}
