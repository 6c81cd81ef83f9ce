//! A batch of envs over many scenes, rendered together: one renderer call per `reset` or `step`.

use std::sync::{Arc, OnceLock};

use serde::Serialize;

use super::reward::{normalized_error, task_reward};
use super::{EpisodeConfig, EpisodeError, OutOfScene, Task, expert_action};
use crate::augment::spta;
use crate::pose::{Pose, apply_action, pose_to_tum, position_error, rotation_error};
use crate::render::{Inspect, Renderer, RgbdBatch, View};

/// The state of one env.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvSlot {
    /// Task index (into the batch's tasks).
    pub task: usize,
    /// Current camera pose.
    pub pose: Pose,
    /// Pose at reset.
    pub start: Pose,
    /// Steps taken since reset.
    pub steps: usize,
    /// Reset at least once.
    pub started: bool,
    /// The episode has ended (terminated or truncated).
    pub done: bool,
}

/// One env's reset, as [`EnvBatch::reset`] and [`EnvBatch::advance`] take it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvReset {
    /// The env (index into the batch).
    pub env: usize,
    /// The seed of the start's draw: the same seed in the same task gives the same start.
    pub seed: u64,
    /// The task the env moves to; None keeps its current one.
    pub task: Option<usize>,
}

impl EnvReset {
    /// Env `env` restarted in its current task.
    pub fn new(env: usize, seed: u64) -> EnvReset {
        EnvReset {
            env,
            seed,
            task: None,
        }
    }
}

/// Per-env result of a reset or step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepInfo {
    /// Task reward of the step (0 on reset).
    pub reward: f64,
    /// Success or out of scene.
    pub terminated: bool,
    /// Step limit reached without termination.
    pub truncated: bool,
    /// Δp to the goal (mm).
    pub position_error_mm: f64,
    /// Δr to the goal (rad).
    pub rotation_error_rad: f64,
    /// Within both success thresholds.
    pub success: bool,
    /// Steps since reset.
    pub steps: usize,
    /// The camera pose as TUM `tx ty tz qx qy qz qw`.
    pub pose: [f64; 7],
    /// Some action component was outside [-1, 1] and was clipped.
    pub clipped: bool,
    /// Why the camera counts as out of the scene, if it does.
    pub out_of_scene: Option<OutOfScene>,
}

/// N envs, each in one of the batch's scenes, sharing one renderer.
pub struct EnvBatch {
    cfg: EpisodeConfig,
    renderer: Box<dyn Renderer>,
    tasks: Vec<Arc<Task>>,
    slots: Vec<usize>,
    envs: Vec<EnvSlot>,
    obs: RgbdBatch,
    scratch: RgbdBatch,
}

impl EnvBatch {
    /// A batch of `env_tasks.len()` envs; env i lives in task `env_tasks[i]`. `tasks[k]` was
    /// added to `renderer` as slot `slots[k]`.
    pub fn new(
        renderer: Box<dyn Renderer>,
        tasks: Vec<Arc<Task>>,
        slots: Vec<usize>,
        env_tasks: &[usize],
        cfg: EpisodeConfig,
    ) -> Result<Self, EpisodeError> {
        assert_eq!(tasks.len(), slots.len(), "one renderer slot per task");
        let envs = env_tasks
            .iter()
            .map(|&task| {
                if task >= tasks.len() {
                    return Err(EpisodeError::UnknownScene {
                        scene: task,
                        count: tasks.len(),
                    });
                }
                Ok(EnvSlot {
                    task,
                    pose: *tasks[task].goal(),
                    start: *tasks[task].goal(),
                    steps: 0,
                    started: false,
                    done: true,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let (w, h) = renderer.size();
        let mut obs = RgbdBatch::default();
        obs.reset(w, h, envs.len());
        Ok(Self {
            cfg,
            renderer,
            tasks,
            slots,
            envs,
            obs,
            scratch: RgbdBatch::default(),
        })
    }

    /// Number of envs.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// True for a batch without envs.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// The rules in force.
    pub fn config(&self) -> &EpisodeConfig {
        &self.cfg
    }

    /// The envs' states.
    pub fn envs(&self) -> &[EnvSlot] {
        &self.envs
    }

    /// The tasks.
    pub fn tasks(&self) -> &[Arc<Task>] {
        &self.tasks
    }

    /// The latest observation of every env (frame i = env i).
    pub fn observation(&self) -> &RgbdBatch {
        &self.obs
    }

    /// Resets the given envs with their seeds (and optionally a new task each), renders them,
    /// and returns their infos. The start is sampled as in SPTA: uniformly in the workspace
    /// cube of the expert's first waypoints, orientation within `cfg.start.start_rotation_rad`.
    pub fn reset(&mut self, resets: &[EnvReset]) -> Result<Vec<StepInfo>, EpisodeError> {
        Ok(self.advance(resets, &[], &[])?.0)
    }

    /// Steps every env with its action (all must be running).
    pub fn step(&mut self, actions: &[[f64; 6]]) -> Result<Vec<StepInfo>, EpisodeError> {
        let all: Vec<usize> = (0..self.envs.len()).collect();
        self.step_envs(&all, actions)
    }

    /// Steps the given envs, one action each, and renders them in one call. Nothing moves if
    /// any action is rejected.
    pub fn step_envs(&mut self, envs: &[usize], actions: &[[f64; 6]]) -> Result<Vec<StepInfo>, EpisodeError> {
        Ok(self.advance(&[], envs, actions)?.1)
    }

    /// Resets some envs and steps others (disjoint sets) with one render of all of them; returns
    /// the reset infos and the step infos. Everything is checked before anything changes: on an
    /// error no env has moved.
    pub fn advance(
        &mut self,
        resets: &[EnvReset],
        envs: &[usize],
        actions: &[[f64; 6]],
    ) -> Result<(Vec<StepInfo>, Vec<StepInfo>), EpisodeError> {
        self.check_resets(resets)?;
        self.check_steps(envs, actions)?;
        let mut seen = vec![false; self.envs.len()];
        for env in resets.iter().map(|r| r.env).chain(envs.iter().copied()) {
            if std::mem::replace(&mut seen[env], true) {
                return Err(EpisodeError::DuplicateEnv { env });
            }
        }
        let mut starts = Vec::with_capacity(resets.len());
        for &EnvReset { env, seed, task } in resets {
            let t = &self.tasks[task.unwrap_or(self.envs[env].task)];
            let start = spta(&t.expert.waypoints, &self.cfg.limits, &self.cfg.start, seed)
                .map_err(|source| EpisodeError::Augment {
                    scene: t.name.clone(),
                    source,
                })?
                .start;
            starts.push(start);
        }
        for (&EnvReset { env, task, .. }, start) in resets.iter().zip(starts) {
            let slot = &mut self.envs[env];
            *slot = EnvSlot {
                task: task.unwrap_or(slot.task),
                pose: start,
                start,
                steps: 0,
                started: true,
                done: false,
            };
        }
        let mut before = Vec::with_capacity(envs.len());
        let mut clipped = Vec::with_capacity(envs.len());
        for (&env, a) in envs.iter().zip(actions) {
            before.push(self.error(env));
            let c = a.map(|v| v.clamp(-1.0, 1.0));
            clipped.push(c != *a);
            let slot = &mut self.envs[env];
            slot.pose = apply_action(&slot.pose, &c, &self.cfg.limits);
            slot.steps += 1;
        }
        let touched: Vec<usize> = resets.iter().map(|r| r.env).chain(envs.iter().copied()).collect();
        // The stepped envs' frames are checked as the renderer draws them (`render_inspect`).
        let distances: Vec<f64> = envs
            .iter()
            .map(|&env| {
                let e = &self.envs[env];
                position_error(&e.pose, self.tasks[e.task].goal())
            })
            .collect();
        let found: Vec<OnceLock<Option<OutOfScene>>> = envs.iter().map(|_| OnceLock::new()).collect();
        let (w, h) = self.renderer.size();
        let (cfg, first) = (self.cfg, resets.len());
        self.render_envs(&touched, &|k, depth| {
            if let Some(j) = k.checked_sub(first) {
                let out = out_of_scene(depth, w as usize, h as usize, distances[j], &cfg);
                found[j].set(out).expect("each frame is inspected once");
            }
        })?;
        let reset_infos = resets
            .iter()
            .map(|r| self.info(r.env, 0.0, false, None).0)
            .collect();
        let mut infos = Vec::with_capacity(envs.len());
        for (k, &env) in envs.iter().enumerate() {
            let out = *found[k].get().expect("every stepped frame was inspected");
            let (mut info, after) = self.info(env, 0.0, clipped[k], out);
            info.reward = task_reward(&self.cfg.reward, before[k], after, info.success, out.is_some());
            self.envs[env].done = info.terminated || info.truncated;
            infos.push(info);
        }
        Ok((reset_infos, infos))
    }

    /// The info of an env's current state without moving it (reward 0, not clipped, out-of-scene
    /// not re-evaluated).
    pub fn current_info(&self, env: usize) -> StepInfo {
        self.info(env, 0.0, false, None).0
    }

    fn check_resets(&self, resets: &[EnvReset]) -> Result<(), EpisodeError> {
        for &EnvReset { env, task, .. } in resets {
            self.check_env(env)?;
            if let Some(t) = task
                && t >= self.tasks.len()
            {
                return Err(EpisodeError::UnknownScene {
                    scene: t,
                    count: self.tasks.len(),
                });
            }
        }
        Ok(())
    }

    fn check_steps(&self, envs: &[usize], actions: &[[f64; 6]]) -> Result<(), EpisodeError> {
        if envs.len() != actions.len() {
            return Err(EpisodeError::WrongActionCount {
                expected: envs.len(),
                got: actions.len(),
            });
        }
        for (&env, a) in envs.iter().zip(actions) {
            self.check_env(env)?;
            let slot = &self.envs[env];
            if !slot.started || slot.done {
                let why = if slot.started {
                    "episode ended"
                } else {
                    "never reset"
                };
                return Err(EpisodeError::NeedsReset { env, why });
            }
            if let Some((component, &value)) = a.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(EpisodeError::NonFiniteAction {
                    env,
                    component,
                    value,
                });
            }
        }
        Ok(())
    }

    /// The expert policy's action for every env's current pose (see [`expert_action`]).
    pub fn expert_actions(&self) -> Vec<[f64; 6]> {
        self.envs
            .iter()
            .map(|e| expert_action(&self.tasks[e.task], &e.pose, &self.cfg))
            .collect()
    }

    fn check_env(&self, env: usize) -> Result<(), EpisodeError> {
        if env >= self.envs.len() {
            return Err(EpisodeError::UnknownEnv {
                env,
                count: self.envs.len(),
            });
        }
        Ok(())
    }

    fn error(&self, env: usize) -> f64 {
        let e = &self.envs[env];
        let goal = self.tasks[e.task].goal();
        normalized_error(
            position_error(&e.pose, goal),
            rotation_error(&e.pose, goal),
            self.cfg.success_position_mm,
            self.cfg.success_rotation_rad,
        )
    }

    fn info(&self, env: usize, reward: f64, clipped: bool, out: Option<OutOfScene>) -> (StepInfo, f64) {
        let e = &self.envs[env];
        let goal = self.tasks[e.task].goal();
        let (dp, dr) = (position_error(&e.pose, goal), rotation_error(&e.pose, goal));
        let success = dp < self.cfg.success_position_mm && dr < self.cfg.success_rotation_rad;
        // Success takes precedence: an episode succeeds exactly when the step that ends it is
        // within both thresholds (the one evaluation rule of every tool).
        let out = if success { None } else { out };
        let terminated = e.steps > 0 && (success || out.is_some());
        let (t, q) = pose_to_tum(&e.pose);
        let info = StepInfo {
            reward,
            terminated,
            truncated: !terminated && e.steps >= self.cfg.max_steps,
            position_error_mm: dp,
            rotation_error_rad: dr,
            success,
            steps: e.steps,
            pose: [t[0], t[1], t[2], q[0], q[1], q[2], q[3]],
            clipped,
            out_of_scene: out,
        };
        let err = normalized_error(
            dp,
            dr,
            self.cfg.success_position_mm,
            self.cfg.success_rotation_rad,
        );
        (info, err)
    }

    /// The views that render the given envs at their current poses.
    pub fn views(&self, envs: &[usize]) -> Vec<View> {
        let (w, h) = self.renderer.size();
        envs.iter()
            .map(|&env| {
                let e = &self.envs[env];
                let t = &self.tasks[e.task];
                View {
                    scene: self.slots[e.task],
                    world_from_camera: e.pose,
                    intrinsics: t.intrinsics.scaled_to(w, h),
                    near: t.near,
                    far: t.far,
                }
            })
            .collect()
    }

    /// Renders the given envs in one call and copies their frames into the observation.
    fn render_envs(&mut self, envs: &[usize], inspect: &Inspect<'_>) -> Result<(), EpisodeError> {
        let views = self.views(envs);
        if envs.len() == self.envs.len() && envs.iter().enumerate().all(|(i, &e)| i == e) {
            // The whole batch in order: render straight into the observation.
            return Ok(self.renderer.render_inspect(&views, &mut self.obs, inspect)?);
        }
        self.renderer.render_inspect(&views, &mut self.scratch, inspect)?;
        let (px, rgb_px) = (self.obs.pixels(), self.obs.pixels() * 3);
        for (k, &env) in envs.iter().enumerate() {
            self.obs.rgb[env * rgb_px..(env + 1) * rgb_px].copy_from_slice(self.scratch.rgb_frame(k));
            self.obs.depth[env * px..(env + 1) * px].copy_from_slice(self.scratch.depth_frame(k));
        }
        Ok(())
    }
}

/// Out-of-scene rules on a fresh `w`×`h` depth frame, `dp` mm from the goal (see [`EpisodeConfig`]).
fn out_of_scene(depth: &[f32], w: usize, h: usize, dp: f64, cfg: &EpisodeConfig) -> Option<OutOfScene> {
    if dp > cfg.max_goal_distance_mm {
        return Some(OutOfScene::Lost);
    }
    // Both checks look at a regular subsample of the frame (every 4th pixel for coverage, every
    // 2nd in the centre): they are coarse termination tests, and this keeps them at a small
    // fraction of the render's cost.
    let (mut covered, mut sampled) = (0usize, 0usize);
    for y in (0..h).step_by(4) {
        for &d in depth[y * w..(y + 1) * w].iter().step_by(4) {
            covered += usize::from(d > 0.0);
            sampled += 1;
        }
    }
    if (covered as f64) < cfg.min_coverage * sampled as f64 {
        return Some(OutOfScene::Empty);
    }
    // The centre's median depth (the upper median of the drawn samples) is below the clearance
    // exactly when more than half of them, rounded down, are: counting needs no sort.
    let (mut drawn, mut near) = (0usize, 0usize);
    for y in (h / 3..2 * h / 3).step_by(2) {
        for &d in depth[y * w + w / 3..y * w + 2 * w / 3].iter().step_by(2) {
            drawn += usize::from(d > 0.0);
            near += usize::from(d > 0.0 && f64::from(d) < cfg.min_clearance_mm);
        }
    }
    if drawn == 0 {
        return Some(OutOfScene::Empty);
    }
    (near > drawn / 2).then_some(OutOfScene::Collision)
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    use super::*;

    /// The rule as first written: the median of the centre's drawn samples, by sorting.
    fn collides_by_sorting(depth: &[f32], w: usize, h: usize, clearance: f64) -> Option<bool> {
        let mut centre: Vec<f32> = (h / 3..2 * h / 3)
            .step_by(2)
            .flat_map(|y| depth[y * w + w / 3..y * w + 2 * w / 3].iter().step_by(2).copied())
            .filter(|&d| d > 0.0)
            .collect();
        centre.sort_by(f32::total_cmp);
        (!centre.is_empty()).then(|| f64::from(centre[centre.len() / 2]) < clearance)
    }

    #[test]
    fn counting_the_centre_matches_its_sorted_median() {
        let cfg = EpisodeConfig {
            min_coverage: 0.0,
            ..EpisodeConfig::default()
        };
        let (w, h) = (40, 32);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let mut collisions = 0;
        for case in 0..2000 {
            // Depths around the clearance, some pixels empty, ties included (whole millimetres).
            let empty = rng.random_range(0.0..1.0);
            let depth: Vec<f32> = (0..w * h)
                .map(|_| {
                    if rng.random_bool(empty) {
                        0.0
                    } else {
                        (cfg.min_clearance_mm + rng.random_range(-3.0..3.0)).round() as f32
                    }
                })
                .collect();
            let got = out_of_scene(&depth, w, h, 0.0, &cfg);
            let want = match collides_by_sorting(&depth, w, h, cfg.min_clearance_mm) {
                None => Some(OutOfScene::Empty),
                Some(true) => Some(OutOfScene::Collision),
                Some(false) => None,
            };
            assert_eq!(got, want, "case {case}");
            collisions += usize::from(got == Some(OutOfScene::Collision));
        }
        assert!(
            (200..1800).contains(&collisions),
            "{collisions} collisions: both outcomes tested"
        );
    }
}
