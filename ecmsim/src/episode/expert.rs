//! The expert policy: from any pose, follow the scene's expert path to its end the way SPTA
//! would from that start, as fast as the action limits allow.

use super::{EpisodeConfig, Task};
use crate::augment::blend_path;
use crate::pose::{Pose, action_between, interpolate};

/// The path SPTA would give from `start`: the expert waypoints from the one nearest to `start`
/// onwards, offset by `start`'s difference from that waypoint (position, and orientation as a
/// rotation vector), the offset decaying as `e^{γj}` to exactly zero at the expert's end
/// (ε = 0: the policy aims at the goal itself).
pub fn expert_path_from(task: &Task, start: &Pose, gamma: f64) -> Vec<Pose> {
    let zero = nalgebra::Vector3::zeros();
    blend_path(&task.expert.waypoints, start, &zero, &zero, gamma).waypoints
}

/// The expert policy's normalized action at `pose`: move to the farthest point along
/// [`expert_path_from`] that one action can reach (the last reachable waypoint, then bisection
/// along the next segment), so the expert moves at full speed along the path.
pub fn expert_action(task: &Task, pose: &Pose, cfg: &EpisodeConfig) -> [f64; 6] {
    let path = expert_path_from(task, pose, cfg.start.gamma);
    let reach = |target: &Pose| {
        let a = action_between(pose, target, &cfg.limits);
        a.iter().all(|v| v.abs() <= 1.0).then_some(a)
    };
    let last_reachable = (1..path.len())
        .rev()
        .find(|&m| reach(&path[m]).is_some())
        .unwrap_or(0);
    if last_reachable == path.len() - 1 {
        return reach(&path[last_reachable]).expect("checked reachable");
    }
    // Bisection on the segment beyond the last reachable waypoint (path[0] is `pose` itself,
    // so the segment's start is always reachable).
    let (a, b) = (&path[last_reachable], &path[last_reachable + 1]);
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        if reach(&interpolate(a, b, mid)).is_some() {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    reach(&interpolate(a, b, lo)).unwrap_or([0.0; 6])
}
