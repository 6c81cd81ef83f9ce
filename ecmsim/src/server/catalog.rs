//! The scenes a server holds, loaded once and shared by every group.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use protocol::{ErrorCode, ErrorReply};

use crate::episode::{EpisodeConfig, EpisodeError, Task};
use crate::points::PointCloud;
use crate::render::{self, Detail, RenderError, Renderer, RendererKind, RgbdBatch, View};
use crate::scene::SceneSet;
use crate::trajectory::Trajectory;

/// One hosted scene.
pub struct HostedScene {
    /// Name (the id on the wire).
    pub name: String,
    /// Split named for it in the manifest (`train`, `test`, ...; empty if none).
    pub split: String,
    /// The cloud, shared by every renderer.
    pub cloud: Arc<PointCloud>,
    /// The expert task under the default preprocessing.
    pub task: Arc<Task>,
    /// The raw expert trajectory (for demonstrations).
    pub trajectory: Trajectory,
    /// Digest of the name, the cloud (positions and colours) and the trajectory.
    pub digest: u64,
}

/// FNV-1a over 32-bit words: a fingerprint of a scene's contents (not a defence against an
/// adversary: it tells apart scene sets that were generated or reconstructed differently).
fn fnv_words(mut h: u64, words: impl Iterator<Item = u32>) -> u64 {
    for w in words {
        h = (h ^ u64::from(w)).wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

fn scene_digest(name: &str, cloud: &PointCloud, trajectory: &Trajectory) -> u64 {
    let mut h = fnv_words(0xCBF2_9CE4_8422_2325, name.bytes().map(u32::from));
    for axis in [cloud.xs(), cloud.ys(), cloud.zs()] {
        h = fnv_words(h, axis.iter().map(|v| v.to_bits()));
    }
    h = fnv_words(h, cloud.colors().iter().copied());
    let halves = |v: f64| {
        let b = v.to_bits();
        [b as u32, (b >> 32) as u32]
    };
    for (t, p) in trajectory.timestamps.iter().zip(&trajectory.poses) {
        let (q, x) = (p.rotation.coords, p.translation.vector);
        let row = [*t, x.x, x.y, x.z, q.x, q.y, q.z, q.w];
        h = fnv_words(h, row.into_iter().flat_map(halves));
    }
    h
}

/// All scenes of a set, in manifest order (index = scene id), with their splits.
pub struct Catalog {
    /// The scenes.
    pub scenes: Vec<HostedScene>,
    /// Split name → scene indices.
    pub splits: BTreeMap<String, Vec<usize>>,
    /// Never `Auto`: resolved once at construction, so that CPU renderers are never shared.
    kind: RendererKind,
    /// The level of detail every renderer draws at.
    detail: Detail,
    /// wgpu renderers are shared per image size (scenes are uploaded once per size); CPU
    /// renderers are cheap and made per group, so groups render concurrently.
    shared: Mutex<Vec<((u32, u32), SharedHandle)>>,
}

impl Catalog {
    /// Builds the catalog of a loaded set (the set's clouds move into shared ownership); `Auto`
    /// is resolved here, once, into the backend this machine has ([`render::resolve`]).
    pub fn new(set: SceneSet, kind: RendererKind) -> Result<Catalog, EpisodeError> {
        let kind = render::resolve(kind);
        let cfg = EpisodeConfig::default();
        let mut splits: BTreeMap<String, Vec<usize>> = BTreeMap::new();
        for name in set.manifest.splits.keys() {
            splits.insert(name.clone(), set.split(name).unwrap_or_default());
        }
        let mut scenes = Vec::with_capacity(set.scenes.len());
        for (i, s) in set.scenes.into_iter().enumerate() {
            let task = Arc::new(Task::new(&s, &cfg)?);
            let split = splits
                .iter()
                .find(|(_, ids)| ids.contains(&i))
                .map(|(n, _)| n.clone())
                .unwrap_or_default();
            scenes.push(HostedScene {
                digest: scene_digest(&s.name, &s.cloud, &s.trajectory),
                name: s.name,
                split,
                cloud: Arc::new(s.cloud),
                task,
                trajectory: s.trajectory,
            });
        }
        Ok(Catalog {
            scenes,
            splits,
            kind,
            detail: Detail::Exact,
            shared: Mutex::new(Vec::new()),
        })
    }

    /// The same catalog with renderers that draw at `detail` (`render::lod`; exact by default).
    pub fn with_detail(mut self, detail: Detail) -> Catalog {
        self.detail = detail;
        self
    }

    /// The digest of a list of scenes (16 hex digits): their digests in order, folded.
    pub fn digest_of(&self, ids: &[usize]) -> String {
        let words = ids.iter().flat_map(|&i| {
            let d = self.scenes[i].digest;
            [d as u32, (d >> 32) as u32]
        });
        format!("{:016x}", fnv_words(0xCBF2_9CE4_8422_2325, words))
    }

    /// The backend every renderer of this catalog uses (never `Auto`).
    pub fn kind(&self) -> RendererKind {
        self.kind
    }

    /// Whether groups of one image size share one renderer (GPU backends) or each has its own.
    pub fn shares_renderers(&self) -> bool {
        self.kind != RendererKind::Cpu
    }

    /// Scene indices for a request's `scenes` / `split` (absent both: all scenes).
    pub fn select(&self, scenes: Option<&[String]>, split: Option<&str>) -> Result<Vec<usize>, ErrorReply> {
        match (scenes, split) {
            (Some(_), Some(_)) => Err(ErrorReply::new(
                ErrorCode::BadRequest,
                "give either scenes or split, not both",
            )),
            (Some(names), None) => {
                if names.is_empty() {
                    return Err(ErrorReply::new(ErrorCode::BadRequest, "scenes is empty"));
                }
                names.iter().map(|n| self.scene_index(n)).collect()
            }
            (None, Some("all")) | (None, None) => Ok((0..self.scenes.len()).collect()),
            (None, Some(split)) => match self.splits.get(split) {
                Some(ids) if !ids.is_empty() => Ok(ids.clone()),
                Some(_) => Err(ErrorReply::new(
                    ErrorCode::UnknownSplit,
                    format!("split '{split}' is empty"),
                )),
                None => Err(ErrorReply::new(
                    ErrorCode::UnknownSplit,
                    format!(
                        "no split '{split}' (have: {})",
                        self.splits.keys().cloned().collect::<Vec<_>>().join(", ")
                    ),
                )),
            },
        }
    }

    /// Index of a scene by name.
    pub fn scene_index(&self, name: &str) -> Result<usize, ErrorReply> {
        self.scenes.iter().position(|s| s.name == name).ok_or_else(|| {
            let shown: String = name.chars().take(64).collect();
            ErrorReply::new(ErrorCode::UnknownScene, format!("no scene '{shown}'"))
        })
    }

    /// A renderer of the given size with every scene added (slot = scene index).
    pub fn renderer(&self, width: u32, height: u32) -> Result<Box<dyn Renderer>, RenderError> {
        let make = || -> Result<Box<dyn Renderer>, RenderError> {
            let mut r = render::create_with_detail(self.kind, width, height, self.detail)?;
            for s in &self.scenes {
                // A scene the device cannot hold is named, at load rather than mid-episode.
                r.add_scene(s.cloud.clone()).map_err(|e| match e {
                    RenderError::Gpu(m) => RenderError::Gpu(format!("scene {}: {m}", s.name)),
                    other => other,
                })?;
            }
            Ok(r)
        };
        if !self.shares_renderers() {
            return make();
        }
        let mut shared = self.shared.lock().expect("renderer list lock");
        if let Some((_, r)) = shared.iter().find(|(size, _)| *size == (width, height)) {
            return Ok(Box::new(SharedRenderer(r.clone())));
        }
        let r = Arc::new(Mutex::new(make()?));
        shared.push(((width, height), r.clone()));
        Ok(Box::new(SharedRenderer(r)))
    }
}

/// A renderer several groups use in turn.
type SharedHandle = Arc<Mutex<Box<dyn Renderer>>>;

/// One GPU renderer used by several groups in turn.
struct SharedRenderer(SharedHandle);

impl Renderer for SharedRenderer {
    fn name(&self) -> String {
        self.0.lock().expect("renderer lock").name()
    }

    fn size(&self) -> (u32, u32) {
        self.0.lock().expect("renderer lock").size()
    }

    fn add_scene(&mut self, _cloud: Arc<PointCloud>) -> Result<usize, RenderError> {
        Err(RenderError::Gpu(
            "a shared renderer already holds every scene".into(),
        ))
    }

    fn render(&mut self, views: &[View], out: &mut RgbdBatch) -> Result<(), RenderError> {
        self.0.lock().expect("renderer lock").render(views, out)
    }
}
