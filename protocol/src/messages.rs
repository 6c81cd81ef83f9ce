//! Requests and replies, one pair per method (see PROTOCOL.md for the semantics).
//!
//! Every message is a MessagePack map with the field names below. Optional fields may be left
//! out or sent as nil; unknown fields are ignored (so newer clients can talk to older servers
//! for anything they do not rely on).

use std::collections::BTreeMap;

use serde::{Deserialize, Deserializer, Serialize};

use crate::Tensor;

/// A `?` field that is not an `Option` in Rust: absent or nil both mean its default
/// (PROTOCOL.md §2), where serde alone would take nil for a value of the wrong type.
fn nil_is_default<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de> + Default,
{
    Ok(Option::<T>::deserialize(d)?.unwrap_or_default())
}

/// `info` request (an empty map or an empty payload).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct InfoRequest {}

/// What the server offers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// [`crate::PROTOCOL_VERSION`] of the server.
    pub protocol_version: u32,
    /// Server software version.
    pub server_version: String,
    /// Unique id of this server process.
    pub server_id: String,
    /// Key-expression namespace it serves (`ecmsim/<namespace>/<method>`).
    pub namespace: String,
    /// Renderer backend.
    pub renderer: String,
    /// The scenes, in manifest order.
    pub scenes: Vec<SceneInfo>,
    /// Split name → scene names.
    pub splits: BTreeMap<String, Vec<String>>,
    /// Split name → digest of its scenes' contents (16 hex digits): two servers whose split of
    /// one name has the same digest host the same scenes, so a pool may mix their envs.
    #[serde(default)]
    pub split_digests: BTreeMap<String, String>,
    /// Action space.
    pub action: ActionSpec,
    /// Observation space and defaults.
    pub observation: ObservationSpec,
    /// Default episode rules.
    pub episode: EpisodeLimits,
    /// Server limits.
    pub limits: Limits,
    /// Current load.
    pub load: Load,
}

/// Groups and envs alive when `info` was answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Load {
    /// Live groups.
    pub groups: u32,
    /// Envs in them.
    pub envs: u32,
}

/// One scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneInfo {
    /// Scene name (the id used in requests).
    pub name: String,
    /// Split the manifest puts it in.
    pub split: String,
    /// Number of points.
    pub points: u64,
    /// Expert steps after preprocessing.
    pub expert_steps: u32,
}

/// The action: 6 floats in [-1, 1] in the current camera frame, scaled by the limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionSpec {
    /// `[6]`.
    pub shape: Vec<u64>,
    /// -1.
    pub low: f32,
    /// 1.
    pub high: f32,
    /// Translation of a full action component (mm).
    pub translation_mm: f64,
    /// Rotation of a full action component (degrees).
    pub rotation_deg: f64,
}

/// Observation layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservationSpec {
    /// Default image width (px).
    pub width: u32,
    /// Default image height (px).
    pub height: u32,
    /// Largest width × height accepted.
    pub max_pixels: u64,
    /// Scale of uint16 depth: depth_mm = value × scale (0 = no point).
    pub depth_u16_scale_mm: f64,
}

/// Episode rules (defaults in `info`, overridable per group).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLimits {
    /// Steps before truncation.
    pub max_steps: u32,
    /// Success position threshold (mm).
    pub success_mm: f64,
    /// Success rotation threshold (degrees).
    pub success_deg: f64,
}

/// Server limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Limits {
    /// Most envs in one group.
    pub max_envs_per_group: u32,
    /// Most envs over all groups.
    pub max_envs_total: u32,
    /// Largest request payload (bytes).
    pub max_request_bytes: u64,
    /// Largest reply a request may ask for (bytes; `too_large` beyond, sized before rendering).
    #[serde(default)]
    pub max_reply_bytes: u64,
    /// Most demonstrations in one `demos` reply.
    pub max_demos_per_request: u32,
    /// A group whose owner shows no liveliness token is freed after this long without a request (s).
    pub lease_s: f64,
}

/// How a group restarts finished episodes (gymnasium's `AutoresetMode` names).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Autoreset {
    /// The step after the one that ended an episode resets that env (its action is ignored).
    #[default]
    NextStep,
    /// The step that ends an episode also resets the env; the final observation is in `final_obs`.
    SameStep,
    /// Finished envs must be reset explicitly; stepping them is an error.
    Disabled,
}

/// How depth is sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthEncoding {
    /// float32 mm.
    #[default]
    Float32,
    /// uint16 × `depth_u16_scale_mm` (half the bytes; 15.6 µm steps, ≤ 1023.98 mm).
    Uint16,
    /// No depth.
    None,
}

/// What a group observes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservationKind {
    /// RGB (and depth, as `depth` asks) frames.
    #[default]
    Images,
    /// No images: the goal's pose relative to the camera, float32 `[n, 6]` (§3.3): a sanity mode
    /// that separates a learning algorithm from vision.
    State,
}

/// `create` request: a new env group.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
// `client_id` and `num_envs` are required (a request without them is `malformed`); the rest
// default.
pub struct CreateGroup {
    /// The client's id; its liveliness token is `ecmsim/<namespace>/client/<client_id>`.
    pub client_id: String,
    /// Number of envs.
    pub num_envs: u64,
    /// Scene names to draw episodes from (exclusive with `split`).
    pub scenes: Option<Vec<String>>,
    /// A split name (`train`, `test`); used when `scenes` is absent. Default: all scenes.
    pub split: Option<String>,
    /// Image width (default: `info.observation.width`).
    pub width: Option<u64>,
    /// Image height.
    pub height: Option<u64>,
    /// Depth encoding (default float32; a state group takes none).
    pub depth: Option<DepthEncoding>,
    /// Images (default) or state.
    #[serde(default, deserialize_with = "nil_is_default")]
    pub observation: ObservationKind,
    /// Steps before truncation (1..=1024).
    pub max_steps: Option<u64>,
    /// Success position threshold (mm).
    pub success_mm: Option<f64>,
    /// Success rotation threshold (degrees).
    pub success_deg: Option<f64>,
    /// Group seed: every start and scene choice derives from it.
    #[serde(default, deserialize_with = "nil_is_default")]
    pub seed: u64,
    /// Autoreset mode.
    #[serde(default, deserialize_with = "nil_is_default")]
    pub autoreset: Autoreset,
    /// Index of this group's first env in a vector env spread over several groups (or
    /// servers): env `i` draws its episodes as env `env_offset + i` would, so the same seed gives
    /// the same episodes however the envs are split into groups. Default 0.
    #[serde(default, deserialize_with = "nil_is_default")]
    pub env_offset: u64,
    /// An observation arena (PROTOCOL.md, "Observation arena"): the path of a shared-memory
    /// file the client made, `/dev/shm/ecmsim-arena-` and 32 lowercase hex digits, exactly
    /// [`arena_bytes`] long. The server renders every reply's frames into it instead of the
    /// reply; an arena it cannot use is refused with `arena_unavailable`. Image groups only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arena: Option<String>,
}

/// Bytes of one of an arena's two slots for `num_envs` frames of `width`×`height`: the RGB
/// (uint8 `[N, H, W, 3]`), then the depth in its encoding (`[N, H, W]`), with no padding.
pub fn arena_slot_bytes(num_envs: u64, width: u64, height: u64, depth: DepthEncoding) -> u64 {
    let depth_bytes = match depth {
        DepthEncoding::Float32 => 4,
        DepthEncoding::Uint16 => 2,
        DepthEncoding::None => 0,
    };
    num_envs * width * height * (3 + depth_bytes)
}

/// Bytes of an arena file: two slots ([`arena_slot_bytes`]), written in turn.
pub fn arena_bytes(num_envs: u64, width: u64, height: u64, depth: DepthEncoding) -> u64 {
    2 * arena_slot_bytes(num_envs, width, height, depth)
}

/// `create` reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupCreated {
    /// The group id for later requests.
    pub group: u64,
    /// Number of envs.
    pub num_envs: u32,
    /// The group's scenes; `info.scene` in replies indexes this list.
    pub scenes: Vec<String>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Depth encoding.
    pub depth: DepthEncoding,
    /// Scale of uint16 depth (mm per unit).
    pub depth_u16_scale_mm: f64,
    /// Episode rules in force.
    pub episode: EpisodeLimits,
    /// Autoreset mode.
    pub autoreset: Autoreset,
    /// What the group observes. A server that predates the field leaves it out (images), which a
    /// client that asked for state must refuse.
    #[serde(default)]
    pub observation: ObservationKind,
    /// Pinhole intrinsics of each of `scenes` at the group's image size: what a policy needs
    /// to turn depth into 3-D points. Empty from servers older than protocol 2's v2 benchmark.
    #[serde(default)]
    pub intrinsics: Vec<CameraIntrinsics>,
    /// The `env_offset` the group's seeding uses. Echoed: a server that predates the field
    /// leaves it out of the map, which a client that spreads envs over groups must refuse.
    #[serde(default)]
    pub env_offset: u64,
    /// True when the group's frames go through the `create` request's arena (PROTOCOL.md §3.8).
    /// A server that predates arenas leaves it out: its replies carry the frames.
    #[serde(default)]
    pub arena: bool,
}

/// Pinhole intrinsics in pixels (OpenCV: pixel centres at integers; +x right, +y down).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    /// Focal length along x (px).
    pub fx: f64,
    /// Focal length along y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
}

/// `reset` request.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Reset {
    /// Group id.
    pub group: u64,
    /// Which envs to reset (length num_envs); absent = all.
    pub mask: Option<Vec<bool>>,
    /// Reseeds the group: episode seeds restart from this seed (as gymnasium's `reset(seed=)`).
    pub seed: Option<u64>,
    /// Scene per reset env (names, one per env reset, in env order); absent = drawn from the seed.
    pub scenes: Option<Vec<String>>,
    /// Evaluation episode index per reset env (needs `scenes`): env k starts the canonical start
    /// of episode `episodes[k]` of `scenes[k]` under this reset's seed (or the group's), the
    /// same start `ecmsim expert` uses. Absent = the group's ordinary episode draws.
    pub episodes: Option<Vec<u64>>,
}

/// `step` request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Step<'a> {
    /// Group id.
    pub group: u64,
    /// float32 or float64 `[num_envs, 6]`.
    #[serde(borrow)]
    pub actions: Tensor<'a>,
}

/// Observations of some envs: images, or (a state group) the goal relative to the camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Obs<'a> {
    /// uint8 `[n, height, width, 3]`; absent in a state group.
    #[serde(borrow, default, skip_serializing_if = "Option::is_none")]
    pub rgb: Option<Tensor<'a>>,
    /// float32 mm or uint16 `[n, height, width]` (0 = no point); absent when depth is off.
    #[serde(borrow)]
    pub depth: Option<Tensor<'a>>,
    /// float32 `[n, 6]`, a state group's only observation: the goal's pose in the camera's frame
    /// as the motion that reaches it, `tx ty tz` (mm) and the Euler angles `α β γ` (rad) of the
    /// action's convention (DESIGN.md §2). Absent in an image group.
    #[serde(borrow, default, skip_serializing_if = "Option::is_none")]
    pub state: Option<Tensor<'a>>,
}

/// Per-env facts, one entry per env (struct of arrays).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvInfo<'a> {
    /// bool: within both success thresholds.
    #[serde(borrow)]
    pub success: Tensor<'a>,
    /// float32 Δp to the goal (mm).
    #[serde(borrow)]
    pub position_error_mm: Tensor<'a>,
    /// float32 Δr to the goal (degrees).
    #[serde(borrow)]
    pub rotation_error_deg: Tensor<'a>,
    /// int32 steps since the episode's reset.
    #[serde(borrow)]
    pub steps: Tensor<'a>,
    /// bool: an action component was clipped to [-1, 1].
    #[serde(borrow)]
    pub clipped: Tensor<'a>,
    /// uint8: 0 in the scene, 1 lost, 2 collision, 3 empty view.
    #[serde(borrow)]
    pub out_of_scene: Tensor<'a>,
    /// uint32 index into the group's scenes.
    #[serde(borrow)]
    pub scene: Tensor<'a>,
    /// float64 `[n, 7]` camera pose `tx ty tz qx qy qz qw` (world_from_camera, mm).
    #[serde(borrow)]
    pub pose: Tensor<'a>,
    /// bool: the env was reset by this reply (its reward is 0 and its obs is an episode start).
    #[serde(borrow)]
    pub reset: Tensor<'a>,
}

/// Server-side timing of a request.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Rendering (ms).
    pub render_ms: f64,
    /// Everything from decoded request to encoded reply (ms).
    pub total_ms: f64,
}

/// `reset` and `step` reply: the whole group's state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepReply<'a> {
    /// Observation of every env.
    #[serde(borrow)]
    pub obs: Obs<'a>,
    /// float32 rewards.
    #[serde(borrow)]
    pub reward: Tensor<'a>,
    /// bool.
    #[serde(borrow)]
    pub terminated: Tensor<'a>,
    /// bool.
    #[serde(borrow)]
    pub truncated: Tensor<'a>,
    /// Per-env facts (in same-step autoreset: of the step that ended the episode).
    #[serde(borrow)]
    pub info: EnvInfo<'a>,
    /// uint32 envs whose episode ended in this step and were reset (same-step autoreset only).
    #[serde(borrow)]
    pub final_envs: Option<Tensor<'a>>,
    /// Their last observations, in `final_envs` order.
    #[serde(borrow)]
    pub final_obs: Option<Obs<'a>>,
    /// The first state of the episodes they started, in `final_envs` order: what `info` says of
    /// an env after a `reset` (same-step autoreset only; a server that predates it leaves it out).
    #[serde(borrow, default)]
    pub reset_info: Option<ResetInfo<'a>>,
    /// In a group with an arena: the slot (0 or 1) this reply's frames were written to, in
    /// place of `obs.rgb` and `obs.depth` (absent then). `final_obs` stays in the reply.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arena_slot: Option<u32>,
    /// Server timing.
    pub timing: Timing,
}

/// The first state of the episodes a same-step autoreset started (`StepReply::reset_info`), one
/// entry per env of `final_envs`; their `steps` are 0 and their `reset` true.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResetInfo<'a> {
    /// bool `[K]`: within both thresholds at the start.
    #[serde(borrow)]
    pub success: Tensor<'a>,
    /// float32 `[K]`.
    #[serde(borrow)]
    pub position_error_mm: Tensor<'a>,
    /// float32 `[K]`.
    #[serde(borrow)]
    pub rotation_error_deg: Tensor<'a>,
    /// float64 `[K, 7]`: TUM poses.
    #[serde(borrow)]
    pub pose: Tensor<'a>,
    /// uint32 `[K]`: index into the group's scenes.
    #[serde(borrow)]
    pub scene: Tensor<'a>,
}

/// `expert` request: the expert's action for each env's current pose.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ExpertRequest {
    /// Group id.
    pub group: u64,
}

/// `expert` reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExpertReply<'a> {
    /// float32 `[num_envs, 6]`.
    #[serde(borrow)]
    pub actions: Tensor<'a>,
}

/// `close` request (also frees the group's envs).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Close {
    /// Group id.
    pub group: u64,
}

/// `close` reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Closed {
    /// Group id.
    pub group: u64,
}

/// `demos` request: expert and SPTA-augmented demonstrations, paged.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DemosRequest {
    /// Scene names (exclusive with `split`).
    pub scenes: Option<Vec<String>>,
    /// Split name; absent with `scenes` absent = all scenes.
    pub split: Option<String>,
    /// SPTA paths per scene (0 = expert only). At most 256.
    pub rate: u64,
    /// Augmentation seed (scene k of the manifest uses `path_seed(seed, k)`, as `ecmsim demos`).
    pub seed: u64,
    /// First demonstration (scene-major: scene 0's expert, its SPTA paths, then scene 1's...).
    pub start: u64,
    /// Demonstrations wanted (at most `limits.max_demos_per_request`; a page may hold fewer when
    /// its rendered frames would exceed `limits.max_reply_bytes`).
    pub count: u64,
    /// Render the states (else poses and actions only).
    pub observations: bool,
    /// Image width when rendering.
    pub width: Option<u64>,
    /// Image height when rendering.
    pub height: Option<u64>,
    /// Depth encoding when rendering.
    #[serde(deserialize_with = "nil_is_default")]
    pub depth: DepthEncoding,
}

/// One demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoRecord<'a> {
    /// Scene name.
    pub scene: String,
    /// 0 = the expert's own path, r ≥ 1 = SPTA path r.
    pub path: u32,
    /// float64 `[T + 1, 7]` the states (TUM poses) before each action and the final one.
    #[serde(borrow)]
    pub poses: Tensor<'a>,
    /// float32 `[T, 6]` normalized actions.
    #[serde(borrow)]
    pub actions: Tensor<'a>,
}

/// `demos` reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemosReply<'a> {
    /// Demonstrations the request's scenes and rate give in all.
    pub total: u64,
    /// Index of the first one here.
    pub start: u64,
    /// The demonstrations.
    #[serde(borrow)]
    pub demos: Vec<DemoRecord<'a>>,
    /// With `observations`: every state of every demonstration here, in order (Σ(T+1) frames).
    #[serde(borrow)]
    pub obs: Option<Obs<'a>>,
}

/// The fields every request map may carry besides its own (PROTOCOL.md §2, "Deadlines").
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct Envelope {
    /// Milliseconds, counted from the server's receipt of the request, after which the server
    /// drops the request's remaining work and replies `deadline_exceeded` (absent: no deadline).
    /// Clients set it to their own call timeout, so no work goes on for a caller that gave up.
    pub timeout_ms: Option<u64>,
}

/// A request message with envelope fields, encoded as one flat map (the request's fields
/// and `timeout_ms`).
#[derive(Debug, Clone, Serialize)]
pub struct WithEnvelope<'a, T> {
    /// The request.
    #[serde(flatten)]
    pub request: &'a T,
    /// See [`Envelope::timeout_ms`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timeout_ms: Option<u64>,
}

/// `ping` reply (any request payload is ignored).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pong {
    /// Server id.
    pub server_id: String,
}
