//! One function per method: decode the request, act, encode the reply.

use std::time::Instant;

use protocol::{
    ActionSpec, Autoreset, CameraIntrinsics, Close, Closed, CreateGroup, DEPTH_U16_SCALE_MM, DType,
    DemoRecord, DemosReply, DemosRequest, DepthEncoding, Envelope, EpisodeLimits, ErrorCode, ErrorReply,
    ExpertReply, ExpertRequest, GroupCreated, Info, Limits, Load, ObservationKind, ObservationSpec,
    PROTOCOL_VERSION, Pong, Reset, SceneInfo, Step, Tensor, arena_slot_bytes, keys,
};
use serde::{Deserialize, Serialize};

use super::Server;
use super::arena::Arena;
use super::deadline::Deadline;
use super::group::{GroupSpec, STATE_LEN, bad, encode_obs, episode_error};
use crate::augment::{demonstrations, path_seed};
use crate::episode::EpisodeConfig;
use crate::pose::pose_to_tum;
use crate::render::{RgbdBatch, View};

/// Turns a reply message into the bytes to send: a `Vec`, or a shared-memory buffer the
/// message is encoded straight into.
pub trait Encoder {
    /// What it produces.
    type Out;
    /// Encodes one reply.
    fn encode<T: Serialize>(&self, msg: &T) -> Self::Out;
}

/// Encodes into a new `Vec`.
pub struct VecEncoder;

impl Encoder for VecEncoder {
    type Out = Vec<u8>;
    fn encode<T: Serialize>(&self, msg: &T) -> Vec<u8> {
        protocol::encode(msg)
    }
}

/// Handles one request to `method` that arrived at `arrived`; the error is the reply to send
/// instead.
pub fn handle<E: Encoder>(
    server: &Server,
    method: &str,
    payload: &[u8],
    arrived: Instant,
    enc: &E,
) -> Result<E::Out, ErrorReply> {
    let limit = server.config.max_request_bytes;
    if payload.len() as u64 > limit {
        return Err(ErrorReply::new(
            ErrorCode::TooLarge,
            format!("request of {} bytes exceeds the limit of {limit}", payload.len()),
        ));
    }
    match method {
        "ping" => {
            return Ok(enc.encode(&Pong {
                server_id: server.id.clone(),
            }));
        }
        "info" => return Ok(enc.encode(&info(server))),
        m if !keys::METHODS.contains(&m) => {
            return Err(ErrorReply::new(
                ErrorCode::UnknownMethod,
                format!(
                    "no method '{}' (have: {})",
                    m.chars().take(64).collect::<String>(),
                    keys::METHODS.join(", ")
                ),
            ));
        }
        _ => {}
    }
    super::strict::check(payload).map_err(|e| ErrorReply::new(ErrorCode::Malformed, e))?;
    let envelope: Envelope = decode(payload)?;
    let deadline = Deadline::new(arrived, envelope.timeout_ms);
    deadline.check(|| "before any work began (it waited for a worker)".into())?;
    match method {
        "create" => create(server, decode(payload)?, enc),
        "reset" => reset(server, decode(payload)?, enc),
        "step" => step(server, decode(payload)?, enc),
        "expert" => expert(server, decode(payload)?, enc),
        "close" => close(server, decode(payload)?, enc),
        "demos" => demos(server, decode(payload)?, deadline, enc),
        other => unreachable!("method {other} is in keys::METHODS but has no handler"),
    }
}

/// Reply bytes of one frame: RGB and the depth encoding.
fn frame_bytes(width: u32, height: u32, depth: DepthEncoding) -> u64 {
    let d = match depth {
        DepthEncoding::Float32 => DType::Float32.size(),
        DepthEncoding::Uint16 => DType::Uint16.size(),
        DepthEncoding::None => 0,
    };
    width as u64 * height as u64 * (3 + d as u64)
}

/// Reply bytes per env besides its frame (info fields, reward, flags, and same-step's
/// `final_envs` and `reset_info`; generous).
const INFO_BYTES_PER_ENV: u64 = 224;

/// `too_large`, with the numbers, when a reply of `bytes` would exceed the server's budget.
fn check_reply_size(server: &Server, what: &str, bytes: u64) -> Result<(), ErrorReply> {
    let limit = server.config.max_reply_bytes;
    if bytes > limit {
        return Err(ErrorReply::new(
            ErrorCode::TooLarge,
            format!(
                "{what} would be {bytes} bytes ({:.1} MiB), over the server's reply limit of {limit} bytes ({:.1} MiB, --max-reply-bytes): ask for fewer envs, fewer demonstrations or smaller images",
                bytes as f64 / 1048576.0,
                limit as f64 / 1048576.0
            ),
        ));
    }
    Ok(())
}

/// Decodes a payload that `strict::check` has passed.
fn decode<'a, T: Deserialize<'a>>(payload: &'a [u8]) -> Result<T, ErrorReply> {
    protocol::decode(payload).map_err(|e| ErrorReply::new(ErrorCode::Malformed, e.to_string()))
}

/// The `info` reply.
pub fn info(server: &Server) -> Info {
    let c = &server.config;
    let d = EpisodeConfig::default();
    Info {
        protocol_version: PROTOCOL_VERSION,
        server_version: env!("CARGO_PKG_VERSION").into(),
        server_id: server.id.clone(),
        namespace: c.namespace.clone(),
        renderer: server.renderer_name.clone(),
        scenes: server
            .catalog
            .scenes
            .iter()
            .map(|s| SceneInfo {
                name: s.name.clone(),
                split: s.split.clone(),
                points: s.cloud.len() as u64,
                expert_steps: s.task.expert.steps() as u32,
            })
            .collect(),
        splits: server
            .catalog
            .splits
            .iter()
            .map(|(k, ids)| {
                (
                    k.clone(),
                    ids.iter()
                        .map(|&i| server.catalog.scenes[i].name.clone())
                        .collect(),
                )
            })
            .collect(),
        split_digests: server
            .catalog
            .splits
            .iter()
            .map(|(k, ids)| (k.clone(), server.catalog.digest_of(ids)))
            .chain([(
                "all".to_owned(),
                server
                    .catalog
                    .digest_of(&(0..server.catalog.scenes.len()).collect::<Vec<_>>()),
            )])
            .collect(),
        action: ActionSpec {
            shape: vec![6],
            low: -1.0,
            high: 1.0,
            translation_mm: d.limits.translation_mm,
            rotation_deg: d.limits.rotation_rad.to_degrees(),
        },
        observation: ObservationSpec {
            width: c.default_width,
            height: c.default_height,
            max_pixels: c.max_pixels,
            depth_u16_scale_mm: DEPTH_U16_SCALE_MM,
        },
        episode: limits_of(&d),
        limits: Limits {
            max_envs_per_group: c.max_envs_per_group,
            max_envs_total: c.max_envs_total,
            max_request_bytes: c.max_request_bytes,
            max_reply_bytes: c.max_reply_bytes,
            max_demos_per_request: c.max_demos_per_request,
            lease_s: c.lease.as_secs_f64(),
        },
        load: {
            let (groups, envs) = server.counts();
            Load {
                groups: groups as u32,
                envs: envs as u32,
            }
        },
    }
}

fn limits_of(cfg: &EpisodeConfig) -> EpisodeLimits {
    EpisodeLimits {
        max_steps: cfg.max_steps as u32,
        success_mm: cfg.success_position_mm,
        success_deg: cfg.success_rotation_rad.to_degrees(),
    }
}

/// Checks an image size against the limits; absent values take the defaults.
fn image_size(server: &Server, width: Option<u64>, height: Option<u64>) -> Result<(u32, u32), ErrorReply> {
    let w = width.unwrap_or(server.config.default_width.into());
    let h = height.unwrap_or(server.config.default_height.into());
    if !(8..=4096).contains(&w) || !(8..=4096).contains(&h) || w * h > server.config.max_pixels {
        return Err(bad(format!(
            "image {w}x{h}: each side must be 8..=4096 px and width×height at most {}",
            server.config.max_pixels
        )));
    }
    Ok((w as u32, h as u32))
}

fn in_range(name: &str, v: f64, lo: f64, hi: f64) -> Result<f64, ErrorReply> {
    if v.is_finite() && v > lo && v <= hi {
        Ok(v)
    } else {
        Err(bad(format!("{name} = {v}: must be in ({lo}, {hi}]")))
    }
}

fn create<E: Encoder>(server: &Server, req: CreateGroup, enc: &E) -> Result<E::Out, ErrorReply> {
    let c = &server.config;
    if !keys::valid_chunk(&req.client_id) {
        return Err(bad("client_id must be 1..=128 characters of [A-Za-z0-9_.-]"));
    }
    if req.num_envs == 0 || req.num_envs > u64::from(c.max_envs_per_group) {
        return Err(ErrorReply::new(
            if req.num_envs == 0 {
                ErrorCode::BadRequest
            } else {
                ErrorCode::LimitExceeded
            },
            format!(
                "num_envs = {}: must be 1..={}",
                req.num_envs, c.max_envs_per_group
            ),
        ));
    }
    let scenes = server
        .catalog
        .select(req.scenes.as_deref(), req.split.as_deref())?;
    let (width, height) = image_size(server, req.width, req.height)?;
    let depth = match (req.observation, req.depth) {
        (ObservationKind::State, Some(d)) if d != DepthEncoding::None => {
            return Err(bad(format!(
                "depth = {}: a state group sends no images; leave depth out, or create an image group",
                serde_json::to_string(&d).unwrap_or_default()
            )));
        }
        (ObservationKind::State, _) => DepthEncoding::None,
        (ObservationKind::Images, d) => d.unwrap_or_default(),
    };
    // A step reply holds every env's frame (and, same-step, up to as many final frames): sized
    // here, so that no reset or step of the group can outgrow the budget.
    let frames = req.num_envs
        * if req.autoreset == Autoreset::SameStep {
            2
        } else {
            1
        };
    let per_frame = match req.observation {
        ObservationKind::Images => frame_bytes(width, height, depth),
        ObservationKind::State => STATE_LEN as u64 * DType::Float32.size() as u64,
    };
    check_reply_size(
        server,
        "a step reply of this group",
        frames * per_frame + req.num_envs * INFO_BYTES_PER_ENV,
    )?;
    let mut episode = EpisodeConfig::default();
    if let Some(m) = req.max_steps {
        if !(1..=1024).contains(&m) {
            return Err(bad(format!("max_steps = {m}: must be 1..=1024")));
        }
        episode.max_steps = m as usize;
    }
    if let Some(v) = req.success_mm {
        episode.success_position_mm = in_range("success_mm", v, 0.0, 100.0)?;
    }
    if let Some(v) = req.success_deg {
        episode.success_rotation_rad = in_range("success_deg", v, 0.0, 180.0)?.to_radians();
    }
    // Mapped before any env is reserved: a refused arena leaves nothing behind.
    let arena = match (&req.arena, req.observation) {
        (None, _) => None,
        (Some(_), ObservationKind::State) => {
            return Err(ErrorReply::new(
                ErrorCode::ArenaUnavailable,
                "arena: a state group sends no frames; create it without one",
            ));
        }
        (Some(path), ObservationKind::Images) => Some(Arena::open(
            path,
            arena_slot_bytes(req.num_envs, width.into(), height.into(), depth),
        )?),
    };
    let spec = GroupSpec {
        scenes,
        num_envs: req.num_envs as usize,
        width,
        height,
        depth,
        observation: req.observation,
        episode,
        seed: req.seed,
        autoreset: req.autoreset,
        env_offset: req.env_offset,
    };
    server.registry.reserve(spec.num_envs)?;
    let with_arena = arena.is_some();
    let group = match super::group::Group::new(&server.catalog, spec.clone()) {
        Ok(mut g) => {
            if let Some(a) = arena {
                g.set_arena(a);
            }
            g
        }
        Err(e) => {
            server.registry.release(spec.num_envs);
            return Err(e);
        }
    };
    let id = server.registry.insert(&req.client_id, group);
    tracing::info!(
        client = %req.client_id,
        group = id,
        envs = spec.num_envs,
        scenes = spec.scenes.len(),
        "create {width}x{height}"
    );
    Ok(enc.encode(&GroupCreated {
        group: id,
        num_envs: spec.num_envs as u32,
        scenes: spec
            .scenes
            .iter()
            .map(|&i| server.catalog.scenes[i].name.clone())
            .collect(),
        width,
        height,
        depth: spec.depth,
        depth_u16_scale_mm: DEPTH_U16_SCALE_MM,
        episode: limits_of(&spec.episode),
        autoreset: spec.autoreset,
        observation: spec.observation,
        env_offset: spec.env_offset,
        arena: with_arena,
        intrinsics: spec
            .scenes
            .iter()
            .map(|&i| {
                let k = server.catalog.scenes[i].task.intrinsics.scaled_to(width, height);
                CameraIntrinsics {
                    fx: k.fx,
                    fy: k.fy,
                    cx: k.cx,
                    cy: k.cy,
                }
            })
            .collect(),
    }))
}

fn reset<E: Encoder>(server: &Server, req: Reset, enc: &E) -> Result<E::Out, ErrorReply> {
    let t = Instant::now();
    let entry = server.registry.get(req.group)?;
    let mut group = entry.group.lock().expect("group lock");
    let scenes = match &req.scenes {
        None => None,
        Some(names) => Some(
            names
                .iter()
                .map(|n| {
                    let global = server.catalog.scene_index(n)?;
                    group
                        .spec()
                        .scenes
                        .iter()
                        .position(|&s| s == global)
                        .ok_or_else(|| {
                            ErrorReply::new(
                                ErrorCode::UnknownScene,
                                format!("scene '{n}' is not in this group"),
                            )
                        })
                })
                .collect::<Result<Vec<_>, _>>()?,
        ),
    };
    group.reset(
        req.mask.as_deref(),
        req.seed,
        scenes.as_deref(),
        req.episodes.as_deref(),
    )?;
    let reply = group.reply(t.elapsed().as_secs_f64() * 1e3);
    Ok(enc.encode(&reply))
}

fn step<E: Encoder>(server: &Server, req: Step<'_>, enc: &E) -> Result<E::Out, ErrorReply> {
    let t = Instant::now();
    let entry = server.registry.get(req.group)?;
    let mut group = entry.group.lock().expect("group lock");
    let n = group.len();
    req.actions
        .check_shape(&[n, 6])
        .map_err(|e| bad(format!("actions: {e} (one row of 6 per env)")))?;
    let flat = req
        .actions
        .to_f64_lossless()
        .map_err(|e| bad(format!("actions: {e}")))?;
    let actions: Vec<[f64; 6]> = flat
        .chunks_exact(6)
        .map(|c| c.try_into().expect("rows of 6"))
        .collect();
    group.step(&actions)?;
    let reply = group.reply(t.elapsed().as_secs_f64() * 1e3);
    Ok(enc.encode(&reply))
}

fn expert<E: Encoder>(server: &Server, req: ExpertRequest, enc: &E) -> Result<E::Out, ErrorReply> {
    let entry = server.registry.get(req.group)?;
    let group = entry.group.lock().expect("group lock");
    if let Some(e) = group.never_reset() {
        return Err(ErrorReply::new(
            ErrorCode::NeedsReset,
            format!("env {e} was never reset: the expert acts from a pose, call reset first"),
        ));
    }
    let actions = group.expert();
    Ok(enc.encode(&ExpertReply {
        actions: Tensor::from_f32(&[group.len(), 6], &actions),
    }))
}

fn close<E: Encoder>(server: &Server, req: Close, enc: &E) -> Result<E::Out, ErrorReply> {
    let entry = server.registry.remove(req.group)?;
    tracing::info!(client = %entry.owner, group = req.group, "close");
    Ok(enc.encode(&Closed { group: req.group }))
}

/// Pixels rendered between two deadline checks of a `demos` page (≈ 100 frames of 160×128; a
/// check costs nothing next to them).
const DEMOS_CHUNK_PIXELS: usize = 2 << 20;

fn demos<E: Encoder>(
    server: &Server,
    req: DemosRequest,
    deadline: Deadline,
    enc: &E,
) -> Result<E::Out, ErrorReply> {
    let catalog = &server.catalog;
    if req.rate > 256 {
        return Err(bad(format!("rate = {}: at most 256", req.rate)));
    }
    let scenes = catalog.select(req.scenes.as_deref(), req.split.as_deref())?;
    let per_scene = 1 + req.rate as usize;
    let total = scenes.len() * per_scene;
    // Any u64 is a valid `start`: one past the end gives an empty page (no overflow below).
    let start = usize::try_from(req.start).unwrap_or(usize::MAX);
    if req.count > u64::from(server.config.max_demos_per_request) {
        return Err(ErrorReply::new(
            ErrorCode::LimitExceeded,
            format!(
                "count = {}: at most {} demonstrations per request (limits.max_demos_per_request)",
                req.count, server.config.max_demos_per_request
            ),
        ));
    }
    let count = (req.count as usize).min(total.saturating_sub(start));
    // Frames are sized before anything is rendered; the page ends before the reply budget.
    let size = if req.observations {
        Some(image_size(server, req.width, req.height)?)
    } else {
        None
    };
    let per_frame = size.map_or(0, |(w, h)| frame_bytes(w, h, req.depth));
    let mut reply_bytes = 0u64;
    let pre = EpisodeConfig::default().preprocess;
    let spta_cfg = crate::augment::SptaConfig {
        rate: req.rate as usize,
        ..Default::default()
    };
    let mut records = Vec::with_capacity(count);
    let mut states = Vec::new();
    let mut cached: Option<(usize, Vec<crate::augment::Demonstration>)> = None;
    for k in start..start + count {
        let (scene, path) = (scenes[k / per_scene], k % per_scene);
        let s = &catalog.scenes[scene];
        // A page recomputes its scenes' paths (cheap next to rendering): demos keep no state.
        if cached.as_ref().is_none_or(|(c, _)| *c != scene) {
            let d = demonstrations(&s.trajectory, &pre, &spta_cfg, path_seed(req.seed, scene))
                .map_err(|e| ErrorReply::new(ErrorCode::Internal, format!("scene {}: {e}", s.name)))?;
            cached = Some((scene, d));
        }
        let demo = &cached.as_ref().expect("filled above").1[path];
        let poses = demo.states();
        let bytes = poses.len() as u64 * (per_frame + 7 * 8) + demo.actions.len() as u64 * 6 * 4 + 64;
        if reply_bytes + bytes > server.config.max_reply_bytes {
            if records.is_empty() {
                check_reply_size(server, "one demonstration", bytes)?;
            }
            break;
        }
        reply_bytes += bytes;
        let tum: Vec<f64> = poses
            .iter()
            .flat_map(|p| {
                let (t, q) = pose_to_tum(p);
                [t[0], t[1], t[2], q[0], q[1], q[2], q[3]]
            })
            .collect();
        let actions: Vec<f32> = demo.actions.iter().flat_map(|a| a.map(|v| v as f32)).collect();
        if req.observations {
            states.extend(poses.iter().map(|p| (scene, *p)));
        }
        records.push(DemoRecord {
            scene: s.name.clone(),
            path: path as u32,
            poses: Tensor::from_f64(&[poses.len(), 7], &tum),
            actions: Tensor::from_f32(&[demo.actions.len(), 6], &actions),
        });
    }
    let mut batch = RgbdBatch::default();
    let mut u16_buf = Vec::new();
    let obs = if let Some((w, h)) = size {
        let mut renderer = catalog
            .renderer(w, h)
            .map_err(|e| ErrorReply::new(ErrorCode::Internal, format!("renderer: {e}")))?;
        let views: Vec<View> = states
            .iter()
            .map(|&(scene, pose)| {
                let t = &catalog.scenes[scene].task;
                View {
                    scene,
                    world_from_camera: pose,
                    intrinsics: t.intrinsics.scaled_to(w, h),
                    near: t.near,
                    far: t.far,
                }
            })
            .collect();
        // In chunks, so that a page whose caller has given up stops between two of them.
        let chunk = (DEMOS_CHUNK_PIXELS / (w as usize * h as usize)).max(1);
        batch.reset(w, h, 0);
        batch.rgb.reserve(states.len() * w as usize * h as usize * 3);
        batch.depth.reserve(states.len() * w as usize * h as usize);
        let mut part = RgbdBatch::default();
        for (k, views) in views.chunks(chunk).enumerate() {
            deadline.check(|| format!("{} of {} frames rendered", k * chunk, states.len()))?;
            renderer
                .render(views, &mut part)
                .map_err(|e| episode_error(e.into()))?;
            batch.rgb.extend_from_slice(&part.rgb);
            batch.depth.extend_from_slice(&part.depth);
            batch.frames += part.frames;
        }
        Some(encode_obs(&batch, req.depth, &mut u16_buf))
    } else {
        None
    };
    Ok(enc.encode(&DemosReply {
        total: total as u64,
        start: req.start,
        demos: records,
        obs,
    }))
}
