//! The expert's final view: the fixed point of the view rule ([`crate::view_goal`]), found by
//! rendering a candidate goal, asking the rule where the goal is from there, and moving there.

use std::sync::Arc;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::camera::Intrinsics;
use crate::points::PointCloud;
use crate::pose::Pose;
use crate::render::{CpuRenderer, Renderer, RgbdBatch, View};
use crate::view_goal::{
    GoalError, GoalEstimate, RULE_HEIGHT, RULE_WIDTH, WORKING_DISTANCE_MM, correction, estimate_goal,
};

/// The fixed point counts as reached when a render from the goal asks for less than this
/// correction (mm, and the same number in degrees).
pub const CONVERGED: f64 = 0.05;
/// Most fixed-point iterations before a scene is rejected.
pub const MAX_ITERATIONS: usize = 12;

/// Why a scene's goal could not be fixed by the rule (the generator redraws such scenes).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GoalRuleError {
    /// The rule does not apply to some view.
    #[error("{view}: {source}")]
    Rule {
        /// Which view (`goal`, `start`, …).
        view: &'static str,
        /// Why.
        source: GoalError,
    },
    /// The view shows a different number of instruments than the scene has.
    #[error("{view}: {seen} instrument(s) in view, the scene has {expected}")]
    Instruments {
        /// Which view.
        view: &'static str,
        /// Regions found.
        seen: usize,
        /// Instruments in the scene.
        expected: usize,
    },
    /// No start pose keeps the goal content in view and the camera clear of the tissue.
    #[error("no usable start pose")]
    NoStart,
    /// The iteration did not settle.
    #[error("the goal did not converge ({mm:.3} mm, {deg:.3}° after {MAX_ITERATIONS} iterations)")]
    NoFixedPoint {
        /// Last correction (mm).
        mm: f64,
        /// Last correction (degrees).
        deg: f64,
    },
}

/// Renders single views of one scene at the rule's size.
pub struct RuleCamera {
    renderer: CpuRenderer,
    intrinsics: Intrinsics,
    near: f32,
    far: f32,
    frame: RgbdBatch,
}

impl RuleCamera {
    /// A camera over `cloud`, with the scene's source intrinsics.
    pub fn new(cloud: PointCloud, source: &Intrinsics, near: f32, far: f32) -> Self {
        let mut renderer = CpuRenderer::new(RULE_WIDTH, RULE_HEIGHT);
        renderer
            .add_scene(Arc::new(cloud))
            .expect("a CPU renderer takes any cloud");
        Self {
            renderer,
            intrinsics: source.scaled_to(RULE_WIDTH, RULE_HEIGHT),
            near,
            far,
            frame: RgbdBatch::default(),
        }
    }

    /// The rule applied to the view from `pose`, checked to see `instruments` instruments.
    pub fn estimate(
        &mut self,
        pose: &Pose,
        instruments: usize,
        view: &'static str,
    ) -> Result<GoalEstimate, GoalRuleError> {
        let v = View {
            scene: 0,
            world_from_camera: *pose,
            intrinsics: self.intrinsics,
            near: self.near,
            far: self.far,
        };
        self.renderer
            .render(&[v], &mut self.frame)
            .expect("views of a generated scene are valid");
        let e = estimate_goal(
            self.frame.rgb_frame(0),
            self.frame.depth_frame(0),
            &self.intrinsics,
        )
        .map_err(|source| GoalRuleError::Rule { view, source })?;
        if e.tips.len() != instruments {
            return Err(GoalRuleError::Instruments {
                view,
                seen: e.tips.len(),
                expected: instruments,
            });
        }
        Ok(e)
    }

    /// Iterates `goal ← goal · camera_from_goal` from `guess` towards the rule's fixed point;
    /// returns the iterate that needed the smallest correction, and that correction (mm, rad).
    /// The rule's pixel noise keeps the iteration from settling much below 0.1 mm / 0.1°.
    pub fn fixed_point(
        &mut self,
        guess: &Pose,
        instruments: usize,
    ) -> Result<(Pose, (f64, f64)), GoalRuleError> {
        let mut goal = *guess;
        let mut best = (goal, (f64::INFINITY, f64::INFINITY));
        for _ in 0..MAX_ITERATIONS {
            let e = self.estimate(&goal, instruments, "goal")?;
            let c = correction(&e);
            if c.0 + c.1.to_degrees() < best.1.0 + best.1.1.to_degrees() {
                best = (goal, c);
            }
            if c.0 < CONVERGED && c.1.to_degrees() < CONVERGED {
                break;
            }
            goal *= e.camera_from_goal;
        }
        Ok(best)
    }
}

/// The rule applied to the scene's ground truth, as the fixed point's starting guess: the aim
/// at the working distance along the tissue normal `normal` (unit, up), image down along the
/// shafts' horizontal sum.
pub fn initial_guess(aim: &Vector3<f64>, normal: &Vector3<f64>, shafts: &[Vector3<f64>]) -> Pose {
    let z = -normal;
    let sum: Vector3<f64> = shafts.iter().sum();
    let y = (sum - z * sum.dot(&z)).normalize();
    let x = y.cross(&z);
    Isometry3::from_parts(
        Translation3::from(aim - z * WORKING_DISTANCE_MM),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
            x, y, z,
        ]))),
    )
}
