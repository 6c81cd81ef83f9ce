//! Demonstration files: the (SPTA-augmented) expert transitions of a split, rendered, written as
//! a folder of safetensors shards plus `index.json`, readable from Python with the `safetensors`
//! package alone (format: `docs/demos.md`).

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};

use crate::augment::{AugmentError, PreprocessConfig, SptaConfig, demonstrations, path_seed};
use crate::pose::pose_to_tum;
use crate::render::{RenderError, Renderer, RgbdBatch, View};
use crate::scene::Scene;

/// File format tag in `index.json` and in every shard's metadata.
pub const FORMAT: &str = "ecmsim-demos/1";

/// What to write.
#[derive(Debug, Clone)]
pub struct DemoConfig {
    /// Smoothing and resampling of the raw trajectories.
    pub preprocess: PreprocessConfig,
    /// Augmentation (its `rate` is R: augmented demonstrations per scene).
    pub spta: SptaConfig,
    /// Seed; scene i uses `path_seed(seed, i)` (i = the scene's index in the manifest).
    pub seed: u64,
    /// Transitions per shard (the last shard may hold fewer).
    pub shard_transitions: usize,
    /// States rendered per renderer call.
    pub render_batch: usize,
    /// How depth is stored.
    pub depth: DepthStorage,
}

/// Storage type of the `depth` tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum DepthStorage {
    /// float32 mm, exact.
    #[default]
    F32,
    /// float16 mm: half the size; relative error ≤ 2^-11 (≤ 0.03 mm at 60 mm).
    F16,
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            preprocess: PreprocessConfig::default(),
            spta: SptaConfig::default(),
            seed: 0,
            shard_transitions: 2048,
            render_batch: 256,
            depth: DepthStorage::F32,
        }
    }
}

/// One shard's entry in the index.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardInfo {
    /// File name inside the folder.
    pub file: String,
    /// Transitions in it.
    pub transitions: usize,
    /// Rendered states in it.
    pub states: usize,
}

/// `index.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoIndex {
    /// [`FORMAT`].
    pub format: String,
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Scene names; the `scene` tensor indexes this list.
    pub scenes: Vec<String>,
    /// Augmentation rate R.
    pub rate: usize,
    /// Storage type of `depth`.
    pub depth: DepthStorage,
    /// Seed.
    pub seed: u64,
    /// Total transitions.
    pub transitions: usize,
    /// Demonstrations (expert + augmented) in all scenes.
    pub demonstrations: usize,
    /// The shards, in order.
    pub shards: Vec<ShardInfo>,
}

/// Why demonstrations could not be written.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// A trajectory could not be preprocessed or augmented.
    #[error("scene `{scene}`: {source}")]
    Augment {
        /// Scene name.
        scene: String,
        /// Why.
        source: AugmentError,
    },
    /// Rendering failed.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// Writing a file failed.
    #[error("{path}: {message}")]
    Write {
        /// The file.
        path: std::path::PathBuf,
        /// What went wrong.
        message: String,
    },
}

#[derive(Default)]
struct Shard {
    poses: Vec<(usize, crate::pose::Pose)>,
    obs: Vec<i64>,
    next: Vec<i64>,
    action: Vec<f32>,
    done: Vec<u8>,
    scene: Vec<i32>,
    demo: Vec<i32>,
    step: Vec<i32>,
}

/// Writes the demonstrations of `scenes` (scene k rendered from renderer slot `slots[k]`, with
/// manifest index `ids[k]` for seeding) into the folder `out`. `on_scene` is called after each.
pub fn write_demos(
    scenes: &[&Scene],
    ids: &[usize],
    slots: &[usize],
    renderer: &mut dyn Renderer,
    cfg: &DemoConfig,
    out: &Path,
    on_scene: impl Fn(),
) -> Result<DemoIndex, DemoError> {
    let write_err = |path: &Path, e: &dyn std::fmt::Display| DemoError::Write {
        path: path.to_owned(),
        message: e.to_string(),
    };
    std::fs::create_dir_all(out).map_err(|e| write_err(out, &e))?;
    let (width, height) = renderer.size();
    let mut index = DemoIndex {
        format: FORMAT.into(),
        width,
        height,
        scenes: scenes.iter().map(|s| s.name.clone()).collect(),
        rate: cfg.spta.rate,
        depth: cfg.depth,
        seed: cfg.seed,
        transitions: 0,
        demonstrations: 0,
        shards: Vec::new(),
    };
    let mut shard = Shard::default();
    for (k, scene) in scenes.iter().enumerate() {
        let demos = demonstrations(
            &scene.trajectory,
            &cfg.preprocess,
            &cfg.spta,
            path_seed(cfg.seed, ids[k]),
        )
        .map_err(|source| DemoError::Augment {
            scene: scene.name.clone(),
            source,
        })?;
        index.demonstrations += demos.len();
        for (d, demo) in demos.iter().enumerate() {
            let states = demo.states();
            let base = shard.poses.len() as i64;
            shard.poses.extend(states.iter().map(|p| (k, *p)));
            for (t, a) in demo.actions.iter().enumerate() {
                shard.obs.push(base + t as i64);
                shard.next.push(base + t as i64 + 1);
                shard.action.extend(a.iter().map(|&v| v as f32));
                shard.done.push(u8::from(t + 1 == demo.actions.len()));
                shard.scene.push(k as i32);
                shard.demo.push(d as i32);
                shard.step.push(t as i32);
            }
            if shard.obs.len() >= cfg.shard_transitions {
                flush(&mut shard, scenes, slots, renderer, cfg, out, &mut index)?;
            }
        }
        on_scene();
    }
    if !shard.obs.is_empty() {
        flush(&mut shard, scenes, slots, renderer, cfg, out, &mut index)?;
    }
    let path = out.join("index.json");
    let tmp = out.join("index.json.tmp");
    let text = serde_json::to_string_pretty(&index).map_err(|e| write_err(&path, &e))?;
    std::fs::write(&tmp, text).map_err(|e| write_err(&tmp, &e))?;
    std::fs::rename(&tmp, &path).map_err(|e| write_err(&path, &e))?;
    Ok(index)
}

fn flush(
    shard: &mut Shard,
    scenes: &[&Scene],
    slots: &[usize],
    renderer: &mut dyn Renderer,
    cfg: &DemoConfig,
    out: &Path,
    index: &mut DemoIndex,
) -> Result<(), DemoError> {
    let (w, h) = renderer.size();
    let n_states = shard.poses.len();
    let px = w as usize * h as usize;
    let mut rgb = Vec::with_capacity(n_states * px * 3);
    let mut depth: Vec<u8> = Vec::with_capacity(n_states * px * 4);
    let mut batch = RgbdBatch::default();
    for chunk in shard.poses.chunks(cfg.render_batch.max(1)) {
        let views: Vec<View> = chunk
            .iter()
            .map(|&(k, pose)| View {
                scene: slots[k],
                world_from_camera: pose,
                intrinsics: scenes[k].meta.intrinsics.scaled_to(w, h),
                near: scenes[k].meta.near as f32,
                far: scenes[k].meta.far as f32,
            })
            .collect();
        renderer.render(&views, &mut batch)?;
        rgb.extend_from_slice(&batch.rgb);
        match cfg.depth {
            DepthStorage::F32 => depth.extend(batch.depth.iter().flat_map(|d| d.to_le_bytes())),
            DepthStorage::F16 => depth.extend(
                batch
                    .depth
                    .iter()
                    .flat_map(|&d| half::f16::from_f32(d).to_le_bytes()),
            ),
        }
    }
    let poses: Vec<u8> = shard
        .poses
        .iter()
        .flat_map(|(_, p)| {
            let (t, q) = pose_to_tum(p);
            [t[0], t[1], t[2], q[0], q[1], q[2], q[3]]
        })
        .flat_map(f64::to_le_bytes)
        .collect();
    let le = |v: &[i64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let le32 = |v: &[i32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let (obs, next) = (le(&shard.obs), le(&shard.next));
    let action: Vec<u8> = shard.action.iter().flat_map(|x| x.to_le_bytes()).collect();
    let (scene, demo, step) = (le32(&shard.scene), le32(&shard.demo), le32(&shard.step));
    let n = shard.obs.len();
    let (hh, ww) = (h as usize, w as usize);
    let depth_dtype = match cfg.depth {
        DepthStorage::F32 => Dtype::F32,
        DepthStorage::F16 => Dtype::F16,
    };
    let file = format!("shard-{:05}.safetensors", index.shards.len());
    let path = out.join(&file);
    let bad = |e: safetensors::SafeTensorError| DemoError::Write {
        path: path.clone(),
        message: e.to_string(),
    };
    let tensors = vec![
        (
            "rgb",
            TensorView::new(Dtype::U8, vec![n_states, hh, ww, 3], &rgb).map_err(bad)?,
        ),
        (
            "depth",
            TensorView::new(depth_dtype, vec![n_states, hh, ww], &depth).map_err(bad)?,
        ),
        (
            "state_pose",
            TensorView::new(Dtype::F64, vec![n_states, 7], &poses).map_err(bad)?,
        ),
        ("obs", TensorView::new(Dtype::I64, vec![n], &obs).map_err(bad)?),
        (
            "next_obs",
            TensorView::new(Dtype::I64, vec![n], &next).map_err(bad)?,
        ),
        (
            "action",
            TensorView::new(Dtype::F32, vec![n, 6], &action).map_err(bad)?,
        ),
        (
            "done",
            TensorView::new(Dtype::U8, vec![n], &shard.done).map_err(bad)?,
        ),
        (
            "scene",
            TensorView::new(Dtype::I32, vec![n], &scene).map_err(bad)?,
        ),
        ("demo", TensorView::new(Dtype::I32, vec![n], &demo).map_err(bad)?),
        ("step", TensorView::new(Dtype::I32, vec![n], &step).map_err(bad)?),
    ];
    let meta = HashMap::from([
        ("format".to_owned(), FORMAT.to_owned()),
        (
            "units".to_owned(),
            "depth mm (0 = empty), pose TUM tx ty tz qx qy qz qw (mm)".to_owned(),
        ),
    ]);
    safetensors::serialize_to_file(tensors, Some(meta), &path).map_err(bad)?;
    index.shards.push(ShardInfo {
        file,
        transitions: n,
        states: n_states,
    });
    index.transitions += n;
    *shard = Shard::default();
    Ok(())
}
