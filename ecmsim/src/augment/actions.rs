//! Expert actions between waypoints and the demonstration they form.

use crate::pose::{ActionLimits, Pose, apply_action, split_motion};

/// How far a split step's action may exceed ±1 through rounding (the slack of [`split_motion`]).
pub const ACTION_TOLERANCE: f64 = 1e-9;

/// Normalized expert actions along waypoints: `a_j = inv(W_j)·W_{j+1}` as (translation, Euler
/// angles) over the limits (DESIGN.md §2), each step over a limit split with [`split_motion`].
/// Replaying the actions with [`apply_action`] from `W_0` visits every
/// waypoint.
pub fn expert_actions(waypoints: &[Pose], limits: &ActionLimits) -> Vec<[f64; 6]> {
    waypoints
        .windows(2)
        .flat_map(|pair| split_motion(&pair[0], &pair[1], limits))
        .collect()
}

/// An expert (or augmented) demonstration: the waypoints and the actions that join them.
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstration {
    /// `W_0..W_n` (`world_from_camera`); `W_0` is where an episode starts, `W_n` the expert's
    /// final view.
    pub waypoints: Vec<Pose>,
    /// Normalized actions, in [-1, 1] up to [`ACTION_TOLERANCE`]; at least one per waypoint step
    /// (more where a step was split).
    pub actions: Vec<[f64; 6]>,
    /// The limits the actions are normalized by.
    pub limits: ActionLimits,
}

impl Demonstration {
    /// The demonstration along `waypoints`, with actions from [`expert_actions`].
    pub fn from_waypoints(waypoints: Vec<Pose>, limits: ActionLimits) -> Self {
        let actions = expert_actions(&waypoints, &limits);
        Self {
            waypoints,
            actions,
            limits,
        }
    }

    /// Number of actions (expert steps, the "steps" column of Table I).
    pub fn steps(&self) -> usize {
        self.actions.len()
    }

    /// The first waypoint.
    pub fn start(&self) -> &Pose {
        self.waypoints
            .first()
            .expect("a demonstration has at least one waypoint")
    }

    /// The last waypoint: the view to reach.
    pub fn endpoint(&self) -> &Pose {
        self.waypoints
            .last()
            .expect("a demonstration has at least one waypoint")
    }

    /// The poses an agent replaying the actions from [`start`](Self::start) is in: the state
    /// before each action, then the final pose (`steps() + 1` poses).
    pub fn states(&self) -> Vec<Pose> {
        let mut pose = *self.start();
        let mut states = Vec::with_capacity(self.actions.len() + 1);
        states.push(pose);
        for a in &self.actions {
            pose = apply_action(&pose, a, &self.limits);
            states.push(pose);
        }
        states
    }
}
