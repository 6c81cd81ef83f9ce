//! Evaluating a policy as the paper does: every scene of a split, `episodes` episodes each from
//! the canonical evaluation starts ([`eval_start_seed`], the starts the server's `reset` with
//! `episodes` gives too), all envs in one [`EnvBatch`]; per-episode records, per-scene metrics
//! and the summary across scenes (`ecmsim expert` prints them).

use std::sync::Arc;

use rayon::prelude::*;

use crate::episode::{EnvBatch, EnvReset, EpisodeConfig, EpisodeError, Task, eval_start_seed};
use crate::metrics::{EpisodeRecord, Metrics, Summary, metrics, summarize};
use crate::render::{RenderError, RendererKind, create};
use crate::scene::{Scene, SceneSet};

/// A policy [`evaluate`] can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EvalPolicy {
    /// The expert path (knows the goal).
    Expert,
    /// The image-only visual servo.
    Servo,
}

/// How to evaluate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalConfig {
    /// The policy. Default [`EvalPolicy::Expert`].
    pub policy: EvalPolicy,
    /// Episodes per scene. Default 50.
    pub episodes: usize,
    /// Evaluation seed: episode k of scene S starts at `eval_start_seed(seed, S, k)`. Default
    /// 12345 (`illc eval`'s default too).
    pub seed: u64,
    /// Renderer backend. Default [`RendererKind::Auto`].
    pub renderer: RendererKind,
    /// Rendered image width. Default 160.
    pub width: u32,
    /// Rendered image height. Default 128.
    pub height: u32,
    /// Episode rules.
    pub episode: EpisodeConfig,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            policy: EvalPolicy::Expert,
            episodes: 50,
            seed: 12345,
            renderer: RendererKind::Auto,
            width: 160,
            height: 128,
            episode: EpisodeConfig::default(),
        }
    }
}

/// One scene's episodes and their metrics.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneEvaluation {
    /// Scene name.
    pub scene: String,
    /// The finished episodes, episode k from `eval_start_seed(seed, scene, k)`.
    pub episodes: Vec<EpisodeRecord>,
    /// Metrics of those episodes.
    pub metrics: Metrics,
}

/// The result of [`evaluate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Per scene, in the split's order.
    pub per_scene: Vec<SceneEvaluation>,
    /// The per-scene metrics aggregated across scenes (mean ± std).
    pub summary: Summary,
}

/// What can go wrong in [`evaluate`].
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The manifest has no split of that name.
    #[error("the manifest has no split `{0}`")]
    UnknownSplit(String),
    /// The split has no scene, or no episode per scene was asked for.
    #[error("nothing to evaluate: split `{split}` has {scenes} scenes, {episodes} episodes each")]
    Nothing {
        /// Split name.
        split: String,
        /// Scenes in it.
        scenes: usize,
        /// Episodes per scene asked for.
        episodes: usize,
    },
    /// Creating the renderer or adding a scene to it failed.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// An episode call failed.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
}

/// Runs `cfg.policy` on every scene of split `split` (`all`: every scene) of `set`,
/// `cfg.episodes` episodes per scene from the canonical evaluation starts, until every episode
/// has ended (success, out of scene or the step limit), and scores them.
///
/// All episodes run at once in one [`EnvBatch`] over a renderer of `cfg.renderer` at
/// `cfg.width`×`cfg.height`; an env steps until its episode ends and is not reset. The expert
/// policy is [`EnvBatch::expert_actions`]; the servo sees only the rendered RGB-D and the
/// intrinsics ([`crate::view_goal::estimate_goal`], [`crate::view_goal::servo_action`]).
/// Deterministic for a scene set, split and config (the servo as far as the renderer is).
pub fn evaluate(set: &SceneSet, split: &str, cfg: &EvalConfig) -> Result<Evaluation, EvalError> {
    let episodes = cfg.episodes;
    let ids = set
        .split(split)
        .ok_or_else(|| EvalError::UnknownSplit(split.to_string()))?;
    if ids.is_empty() || episodes == 0 {
        return Err(EvalError::Nothing {
            split: split.to_string(),
            scenes: ids.len(),
            episodes,
        });
    }
    let mut renderer = create(cfg.renderer, cfg.width, cfg.height)?;
    let scenes: Vec<&Scene> = ids.iter().map(|&i| &set.scenes[i]).collect();
    let slots = crate::bench::add_scenes(renderer.as_mut(), &scenes)?;
    let tasks = scenes
        .iter()
        .map(|s| Task::new(s, &cfg.episode).map(Arc::new))
        .collect::<Result<Vec<_>, _>>()?;
    let env_tasks: Vec<usize> = (0..scenes.len())
        .flat_map(|t| std::iter::repeat_n(t, episodes))
        .collect();
    let mut envs = EnvBatch::new(renderer, tasks, slots, &env_tasks, cfg.episode)?;
    let resets: Vec<EnvReset> = (0..env_tasks.len())
        .map(|e| {
            let name = &scenes[e / episodes].name;
            EnvReset::new(e, eval_start_seed(cfg.seed, name, (e % episodes) as u64))
        })
        .collect();
    envs.reset(&resets)?;
    let starts: Vec<[f64; 3]> = envs
        .envs()
        .iter()
        .map(|e| e.pose.translation.vector.into())
        .collect();
    let mut records: Vec<Option<EpisodeRecord>> = vec![None; env_tasks.len()];
    while records.iter().any(Option::is_none) {
        let active: Vec<usize> = (0..env_tasks.len()).filter(|&e| records[e].is_none()).collect();
        let actions = policy_actions(&envs, &active, cfg.policy);
        for (k, info) in envs.step_envs(&active, &actions)?.into_iter().enumerate() {
            if info.terminated || info.truncated {
                let e = active[k];
                records[e] = Some(EpisodeRecord {
                    // Success takes precedence over out-of-scene in the batch: one rule.
                    success: info.success,
                    steps: info.steps,
                    start: starts[e],
                    end: [info.pose[0], info.pose[1], info.pose[2]],
                });
            }
        }
    }
    let records: Vec<EpisodeRecord> = records.into_iter().flatten().collect();
    let per_scene: Vec<SceneEvaluation> = scenes
        .iter()
        .zip(records.chunks(episodes))
        .map(|(s, eps)| SceneEvaluation {
            scene: s.name.clone(),
            episodes: eps.to_vec(),
            metrics: metrics(eps),
        })
        .collect();
    let summary = summarize(&per_scene.iter().map(|s| s.metrics).collect::<Vec<_>>());
    Ok(Evaluation { per_scene, summary })
}

/// The policy's actions for the envs `active` of `envs`, in that order.
fn policy_actions(envs: &EnvBatch, active: &[usize], policy: EvalPolicy) -> Vec<[f64; 6]> {
    match policy {
        EvalPolicy::Expert => {
            let all = envs.expert_actions();
            active.iter().map(|&e| all[e]).collect()
        }
        EvalPolicy::Servo => {
            let (obs, limits) = (envs.observation(), envs.config().limits);
            let k: Vec<_> = active
                .iter()
                .map(|&e| {
                    envs.tasks()[envs.envs()[e].task]
                        .intrinsics
                        .scaled_to(obs.width, obs.height)
                })
                .collect();
            active
                .par_iter()
                .zip(k)
                .map(|(&e, k)| {
                    let view = crate::view_goal::estimate_goal(obs.rgb_frame(e), obs.depth_frame(e), &k);
                    crate::view_goal::servo_action(view.as_ref(), &limits)
                })
                .collect()
        }
    }
}
