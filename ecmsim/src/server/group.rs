//! An env group: N envs of one client over a list of scenes, with the protocol's seeding and
//! autoreset semantics on top of [`EnvBatch`].

use std::borrow::Cow;
use std::time::Instant;

use protocol::{
    Autoreset, DEPTH_U16_SCALE_MM, DType, DepthEncoding, EnvInfo, ErrorCode, ErrorReply, Obs,
    ObservationKind, ResetInfo, StepReply, Tensor, Timing,
};

use rayon::prelude::*;

use super::arena::Arena;
use super::catalog::Catalog;
use crate::episode::{
    EnvBatch, EnvReset, EpisodeConfig, EpisodeError, OutOfScene, StepInfo, eval_start_seed, mix,
};
use crate::pose::motion_of;
use crate::render::RgbdBatch;

/// Salt that separates an episode's scene draw from its start draw.
const SCENE_SALT: u64 = 0x5CE7_E5A1_7000_0001;

/// Numbers in a state group's observation of one env (`Obs::state`).
pub const STATE_LEN: usize = 6;

/// What a group was created with (validated by the `create` handler against the limits).
#[derive(Debug, Clone)]
pub struct GroupSpec {
    /// Catalog indices of the group's scenes; [`Group::reset`]'s `scenes` and the reply's
    /// `info.scene` are positions in this list, not catalog indices.
    pub scenes: Vec<usize>,
    /// 1..=`max_envs_per_group`, counted against the server's `max_envs_total` while the group
    /// lives.
    pub num_envs: usize,
    /// The frame's width (and `height`) in pixels: each side 8..=4096, width × height at most
    /// `max_pixels`.
    pub width: u32,
    pub height: u32,
    pub depth: DepthEncoding,
    /// Images, or state. A state group still draws each frame at its size, for the out-of-scene
    /// rule: its episodes are those of an image group of that size, to the bit.
    pub observation: ObservationKind,
    pub episode: EpisodeConfig,
    /// The seed at creation; a reset with a seed replaces the group's current one, not this.
    pub seed: u64,
    pub autoreset: Autoreset,
    /// Env `i` is seeded as env `env_offset + i` (a vector env spread over groups).
    pub env_offset: u64,
}

/// One group's envs and reply buffers.
pub struct Group {
    spec: GroupSpec,
    batch: EnvBatch,
    /// Episode seeds are drawn from this: the spec's seed until a reset gives another.
    seed: u64,
    /// Episodes started per env since the last reseed (the episode seed's counter).
    episodes: Vec<u64>,
    /// Latest info per env (for the envs a reply does not touch).
    infos: Vec<StepInfo>,
    reward: Vec<f32>,
    reset: Vec<bool>,
    depth_u16: Vec<u16>,
    final_envs: Vec<u32>,
    /// The scene (group index) of each of `final_envs`' ended episodes: `info` describes those.
    final_scenes: Vec<u32>,
    final_obs: RgbdBatch,
    final_u16: Vec<u16>,
    /// The first state of the episodes `final_envs` started (same order), and their scenes.
    final_resets: Vec<StepInfo>,
    final_new_scenes: Vec<u32>,
    /// A state group's observations (`STATE_LEN` per env), and those of `final_envs`.
    state: Vec<f32>,
    final_state: Vec<f32>,
    render_ms: f64,
    /// Where the frames go instead of the reply, when the client gave an arena.
    arena: Option<Arena>,
}

impl Group {
    /// Creates the group's envs (none started yet: the first call must be `reset`).
    pub fn new(catalog: &Catalog, spec: GroupSpec) -> Result<Group, ErrorReply> {
        let renderer = catalog
            .renderer(spec.width, spec.height)
            .map_err(|e| ErrorReply::new(ErrorCode::Internal, format!("renderer: {e}")))?;
        let tasks = spec
            .scenes
            .iter()
            .map(|&i| catalog.scenes[i].task.clone())
            .collect();
        let env_tasks: Vec<usize> = (0..spec.num_envs).map(|e| e % spec.scenes.len()).collect();
        let batch = EnvBatch::new(renderer, tasks, spec.scenes.clone(), &env_tasks, spec.episode)
            .map_err(episode_error)?;
        let infos = (0..spec.num_envs).map(|e| batch.current_info(e)).collect();
        Ok(Group {
            seed: spec.seed,
            episodes: vec![0; spec.num_envs],
            infos,
            reward: vec![0.0; spec.num_envs],
            reset: vec![false; spec.num_envs],
            depth_u16: Vec::new(),
            final_envs: Vec::new(),
            final_scenes: Vec::new(),
            final_obs: RgbdBatch::default(),
            final_u16: Vec::new(),
            final_resets: Vec::new(),
            final_new_scenes: Vec::new(),
            state: Vec::new(),
            final_state: Vec::new(),
            render_ms: 0.0,
            arena: None,
            batch,
            spec,
        })
    }

    /// Sends this group's frames through `arena` from the next reply on (an image group's).
    pub fn set_arena(&mut self, arena: Arena) {
        self.arena = Some(arena);
    }

    /// The spec it was created with.
    pub fn spec(&self) -> &GroupSpec {
        &self.spec
    }

    pub fn len(&self) -> usize {
        self.spec.num_envs
    }

    /// The reset of env `env`'s next episode: its seed and (drawn or given) task.
    fn next_episode(&mut self, env: usize, task: Option<usize>) -> EnvReset {
        let seed = mix(
            mix(self.seed, self.spec.env_offset.wrapping_add(env as u64)),
            self.episodes[env],
        );
        self.episodes[env] += 1;
        let task = task.unwrap_or_else(|| (mix(seed, SCENE_SALT) % self.spec.scenes.len() as u64) as usize);
        EnvReset {
            env,
            seed,
            task: Some(task),
        }
    }

    /// `reset`: the masked envs (all without a mask) start new episodes. With `episodes` (which
    /// needs `scenes`), reset env k starts evaluation episode `episodes[k]` of its scene: the
    /// canonical start [`eval_start_seed`]`(seed, scene, episode)`, `seed` being this reset's
    /// seed or else the group's.
    pub fn reset(
        &mut self,
        mask: Option<&[bool]>,
        seed: Option<u64>,
        scenes: Option<&[usize]>,
        episodes: Option<&[u64]>,
    ) -> Result<(), ErrorReply> {
        let n = self.len();
        if let Some(m) = mask
            && m.len() != n
        {
            return Err(bad(format!(
                "mask has {} entries, the group has {n} envs",
                m.len()
            )));
        }
        self.settle_restarts();
        let envs: Vec<usize> = (0..n).filter(|&e| mask.is_none_or(|m| m[e])).collect();
        if let Some(s) = scenes
            && s.len() != envs.len()
        {
            return Err(bad(format!(
                "scenes has {} entries, but {} envs are reset",
                s.len(),
                envs.len()
            )));
        }
        if let Some(ep) = episodes {
            if scenes.is_none() {
                return Err(bad(
                    "episodes needs scenes: an evaluation episode is (scene, index)",
                ));
            }
            if ep.len() != envs.len() {
                return Err(bad(format!(
                    "episodes has {} entries, but {} envs are reset",
                    ep.len(),
                    envs.len()
                )));
            }
        }
        if let Some(seed) = seed {
            self.seed = seed;
            self.episodes.fill(0);
        }
        let resets: Vec<_> = match (episodes, scenes) {
            (Some(ep), Some(sc)) => envs
                .iter()
                .enumerate()
                .map(|(k, &e)| {
                    let name = &self.batch.tasks()[sc[k]].name;
                    EnvReset {
                        env: e,
                        seed: eval_start_seed(self.seed, name, ep[k]),
                        task: Some(sc[k]),
                    }
                })
                .collect(),
            _ => envs
                .iter()
                .enumerate()
                .map(|(k, &e)| self.next_episode(e, scenes.map(|s| s[k])))
                .collect(),
        };
        let t = Instant::now();
        let infos = self.batch.reset(&resets).map_err(episode_error)?;
        self.render_ms = t.elapsed().as_secs_f64() * 1e3;
        self.reset.fill(false);
        self.reward.fill(0.0);
        for (&e, info) in envs.iter().zip(infos) {
            self.infos[e] = info;
            self.reset[e] = true;
        }
        self.clear_final();
        Ok(())
    }

    /// `step`: one action per env, with the group's autoreset mode.
    pub fn step(&mut self, actions: &[[f64; 6]]) -> Result<(), ErrorReply> {
        let n = self.len();
        if actions.len() != n {
            return Err(bad(format!(
                "actions has {} rows, the group has {n} envs",
                actions.len()
            )));
        }
        let slots = self.batch.envs();
        if let Some(e) = slots.iter().position(|s| !s.started) {
            return Err(ErrorReply::new(
                ErrorCode::NeedsReset,
                format!("env {e} was never reset: call reset first"),
            ));
        }
        let done: Vec<bool> = slots.iter().map(|s| s.done).collect();
        if self.spec.autoreset != Autoreset::NextStep
            && let Some(e) = done.iter().position(|&d| d)
        {
            return Err(ErrorReply::new(
                ErrorCode::NeedsReset,
                format!("env {e}'s episode has ended: reset it (autoreset is disabled)"),
            ));
        }
        let (stepping, resetting): (Vec<usize>, Vec<usize>) = (0..n).partition(|&e| !done[e]);
        let step_actions: Vec<[f64; 6]> = stepping.iter().map(|&e| actions[e]).collect();
        let resets: Vec<_> = resetting.iter().map(|&e| self.next_episode(e, None)).collect();
        let t = Instant::now();
        let (reset_infos, step_infos) = match self.batch.advance(&resets, &stepping, &step_actions) {
            Ok(r) => r,
            Err(e) => {
                // Nothing moved: give the drawn episode seeds back.
                for &e in &resetting {
                    self.episodes[e] -= 1;
                }
                return Err(episode_error(e));
            }
        };
        self.render_ms = t.elapsed().as_secs_f64() * 1e3;
        self.reset.fill(false);
        for (&e, info) in resetting.iter().zip(reset_infos) {
            self.infos[e] = info;
            self.reward[e] = 0.0;
            self.reset[e] = true;
        }
        for (&e, info) in stepping.iter().zip(step_infos) {
            self.infos[e] = info;
            self.reward[e] = info.reward as f32;
        }
        self.clear_final();
        if self.spec.autoreset == Autoreset::SameStep {
            self.same_step_reset()?;
        }
        Ok(())
    }

    /// After a same-step reply, the restarted envs' current state is their new episode's first:
    /// from here on `info` describes that (a masked `reset` that leaves them alone reports it).
    fn settle_restarts(&mut self) {
        for (&e, start) in self.final_envs.iter().zip(self.final_resets.drain(..)) {
            self.infos[e as usize] = start;
        }
    }

    /// No env ended in this call: no final frames (an empty `[0, H, W]` batch, not the last
    /// call's frames).
    fn clear_final(&mut self) {
        self.final_envs.clear();
        self.final_scenes.clear();
        self.final_state.clear();
        self.final_resets.clear();
        self.final_new_scenes.clear();
        let (w, h) = (self.spec.width, self.spec.height);
        self.final_obs.reset(w, h, 0);
    }

    /// Same-step autoreset: keeps the final frames of the envs that just ended, then resets them.
    fn same_step_reset(&mut self) -> Result<(), ErrorReply> {
        let ended: Vec<usize> = (0..self.len())
            .filter(|&e| self.infos[e].terminated || self.infos[e].truncated)
            .collect();
        if ended.is_empty() {
            return Ok(());
        }
        if self.spec.observation == ObservationKind::State {
            self.final_state = ended.iter().flat_map(|&e| self.state_of(e)).collect();
        } else {
            let obs = self.batch.observation();
            self.final_obs.reset(obs.width, obs.height, ended.len());
            let (px, rgb_px) = (obs.pixels(), obs.pixels() * 3);
            for (k, &e) in ended.iter().enumerate() {
                self.final_obs.rgb[k * rgb_px..(k + 1) * rgb_px].copy_from_slice(obs.rgb_frame(e));
                self.final_obs.depth[k * px..(k + 1) * px].copy_from_slice(obs.depth_frame(e));
            }
        }
        let scenes: Vec<u32> = ended.iter().map(|&e| self.batch.envs()[e].task as u32).collect();
        let resets: Vec<_> = ended.iter().map(|&e| self.next_episode(e, None)).collect();
        let t = Instant::now();
        self.final_resets = self.batch.reset(&resets).map_err(episode_error)?;
        self.render_ms += t.elapsed().as_secs_f64() * 1e3;
        self.final_new_scenes = ended.iter().map(|&e| self.batch.envs()[e].task as u32).collect();
        self.final_envs = ended.iter().map(|&e| e as u32).collect();
        self.final_scenes = scenes;
        Ok(())
    }

    /// The first env that was never reset, if any.
    pub fn never_reset(&self) -> Option<usize> {
        self.batch.envs().iter().position(|s| !s.started)
    }

    /// The expert's action for every env (float32 `[n, 6]`).
    pub fn expert(&self) -> Vec<f32> {
        self.batch
            .expert_actions()
            .iter()
            .flat_map(|a| a.map(|v| v as f32))
            .collect()
    }

    /// Env `env`'s state observation: the motion from its camera to its goal (mm, rad).
    fn state_of(&self, env: usize) -> [f32; STATE_LEN] {
        let e = &self.batch.envs()[env];
        let goal = self.batch.tasks()[e.task].goal();
        motion_of(&(e.pose.inverse() * goal)).map(|v| v as f32)
    }

    /// The reply to the last reset or step, borrowing the group's buffers.
    pub fn reply(&mut self, total_ms: f64) -> StepReply<'_> {
        let enc = self.spec.depth;
        let n = self.len();
        let state_mode = self.spec.observation == ObservationKind::State;
        if state_mode {
            self.state = (0..n).flat_map(|e| self.state_of(e)).collect();
        }
        let state_obs = |values: &[f32]| Obs {
            rgb: None,
            depth: None,
            state: Some(Tensor::from_f32(&[values.len() / STATE_LEN, STATE_LEN], values)),
        };
        let mut arena_slot = None;
        let obs = if state_mode {
            state_obs(&self.state)
        } else if let Some(arena) = &mut self.arena {
            arena_slot = Some(arena.write(self.batch.observation(), enc));
            Obs {
                rgb: None,
                depth: None,
                state: None,
            }
        } else {
            encode_obs(self.batch.observation(), enc, &mut self.depth_u16)
        };
        let infos = &self.infos;
        let per = |f: &dyn Fn(&StepInfo) -> f32| infos.iter().map(f).collect::<Vec<f32>>();
        let bools =
            |f: &dyn Fn(&StepInfo) -> bool| Tensor::from_bool(&infos.iter().map(f).collect::<Vec<_>>());
        let reset = &self.reset;
        // In the reply, an env reset by this call has neither ended nor earned anything.
        let terminated: Vec<bool> = (0..n).map(|e| infos[e].terminated && !reset[e]).collect();
        let truncated: Vec<bool> = (0..n).map(|e| infos[e].truncated && !reset[e]).collect();
        let info = EnvInfo {
            success: bools(&|i| i.success),
            position_error_mm: Tensor::from_f32(&[n], &per(&|i| i.position_error_mm as f32)),
            rotation_error_deg: Tensor::from_f32(&[n], &per(&|i| i.rotation_error_rad.to_degrees() as f32)),
            steps: Tensor::from_i32(&[n], &infos.iter().map(|i| i.steps as i32).collect::<Vec<_>>()),
            clipped: bools(&|i| i.clipped),
            out_of_scene: Tensor::from_bytes(
                DType::Uint8,
                &[n],
                infos
                    .iter()
                    .map(|i| out_code(i.out_of_scene))
                    .collect::<Vec<u8>>(),
            ),
            // Like the rest of `info`, the scene of a same-step-reset env is its ended episode's.
            scene: Tensor::from_u32(
                &[n],
                &(0..n)
                    .map(|e| match self.final_envs.iter().position(|&f| f as usize == e) {
                        Some(k) => self.final_scenes[k],
                        None => self.batch.envs()[e].task as u32,
                    })
                    .collect::<Vec<_>>(),
            ),
            pose: Tensor::from_f64(&[n, 7], &infos.iter().flat_map(|i| i.pose).collect::<Vec<_>>()),
            // Same-step autoreset: the ended envs' obs already start a new episode.
            reset: Tensor::from_bool(
                &(0..n)
                    .map(|e| reset[e] || self.final_envs.contains(&(e as u32)))
                    .collect::<Vec<_>>(),
            ),
        };
        let (final_envs, final_obs, reset_info) = if self.spec.autoreset == Autoreset::SameStep {
            let k = self.final_envs.len();
            let starts = &self.final_resets;
            (
                Some(Tensor::from_u32(&[k], &self.final_envs)),
                Some(if state_mode {
                    state_obs(&self.final_state)
                } else {
                    encode_obs(&self.final_obs, enc, &mut self.final_u16)
                }),
                Some(ResetInfo {
                    success: Tensor::from_bool(&starts.iter().map(|i| i.success).collect::<Vec<_>>()),
                    position_error_mm: Tensor::from_f32(
                        &[k],
                        &starts
                            .iter()
                            .map(|i| i.position_error_mm as f32)
                            .collect::<Vec<_>>(),
                    ),
                    rotation_error_deg: Tensor::from_f32(
                        &[k],
                        &starts
                            .iter()
                            .map(|i| i.rotation_error_rad.to_degrees() as f32)
                            .collect::<Vec<_>>(),
                    ),
                    pose: Tensor::from_f64(&[k, 7], &starts.iter().flat_map(|i| i.pose).collect::<Vec<_>>()),
                    scene: Tensor::from_u32(&[k], &self.final_new_scenes),
                }),
            )
        } else {
            (None, None, None)
        };
        StepReply {
            obs,
            reward: Tensor::from_f32(&[n], &self.reward),
            terminated: Tensor::from_bool(&terminated),
            truncated: Tensor::from_bool(&truncated),
            info,
            final_envs,
            final_obs,
            reset_info,
            arena_slot,
            timing: Timing {
                render_ms: self.render_ms,
                total_ms,
            },
        }
    }
}

/// The wire code of an out-of-scene reason.
pub fn out_code(o: Option<OutOfScene>) -> u8 {
    match o {
        None => 0,
        Some(OutOfScene::Lost) => 1,
        Some(OutOfScene::Collision) => 2,
        Some(OutOfScene::Empty) => 3,
    }
}

/// Tensors of a rendered batch, borrowing it (uint16 depth goes through `u16_buf`).
pub fn encode_obs<'a>(batch: &'a RgbdBatch, enc: DepthEncoding, u16_buf: &'a mut Vec<u16>) -> Obs<'a> {
    let (n, h, w) = (batch.frames, batch.height as usize, batch.width as usize);
    let rgb = Tensor::from_bytes(
        DType::Uint8,
        &[n, h, w, 3],
        Cow::Borrowed(&batch.rgb[..n * h * w * 3]),
    );
    let depth = &batch.depth[..n * h * w];
    let depth = match enc {
        DepthEncoding::None => None,
        DepthEncoding::Float32 => Some(Tensor::from_bytes(DType::Float32, &[n, h, w], le_bytes(depth))),
        DepthEncoding::Uint16 => {
            u16_buf.resize(depth.len(), 0);
            u16_buf
                .par_chunks_mut(1 << 14)
                .zip(depth.par_chunks(1 << 14))
                .for_each(|(out, d)| {
                    for (o, &v) in out.iter_mut().zip(d) {
                        *o = depth_to_u16(v);
                    }
                });
            Some(Tensor::from_bytes(DType::Uint16, &[n, h, w], le_bytes(u16_buf)))
        }
    };
    Obs {
        rgb: Some(rgb),
        depth,
        state: None,
    }
}

/// Depth (mm) as the uint16 encoding sends it. `+ 0.5` then the saturating cast rounds
/// non-negative depths (f32::round is a libm call on baseline x86-64 and made this conversion
/// cost more than the transfer).
#[inline(always)]
pub fn depth_to_u16(mm: f32) -> u16 {
    (mm * (1.0 / DEPTH_U16_SCALE_MM) as f32 + 0.5) as u16
}

// Tensors borrow the render buffers as they are, which is the wire's byte order only on
// little-endian hosts.
#[cfg(target_endian = "big")]
compile_error!("the server sends its buffers as little-endian bytes: big-endian hosts are not supported");

fn le_bytes<T: bytemuck::Pod>(values: &[T]) -> Cow<'_, [u8]> {
    Cow::Borrowed(bytemuck::cast_slice(values))
}

pub fn bad(message: impl Into<String>) -> ErrorReply {
    ErrorReply::new(ErrorCode::BadRequest, message)
}

pub fn episode_error(e: EpisodeError) -> ErrorReply {
    let code = match &e {
        EpisodeError::NonFiniteAction { .. } => ErrorCode::NonFiniteAction,
        EpisodeError::NeedsReset { .. } => ErrorCode::NeedsReset,
        EpisodeError::WrongActionCount { .. }
        | EpisodeError::UnknownEnv { .. }
        | EpisodeError::UnknownScene { .. }
        | EpisodeError::DuplicateEnv { .. } => ErrorCode::BadRequest,
        EpisodeError::Augment { .. } | EpisodeError::Render(_) => ErrorCode::Internal,
    };
    ErrorReply::new(code, e.to_string())
}
