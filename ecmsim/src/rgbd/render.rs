//! A scene's expert clip rendered into the layout: what `ecmsim render --format tum-rgbd` writes
//! and what reconstruction is validated on.

use std::path::Path;
use std::sync::Arc;

use super::{DepthNoise, RgbdError, RgbdIntrinsics, TUM_DEPTH_UNITS_PER_MM, write_clip};
use crate::camera::Intrinsics;
use crate::render::{RenderError, Renderer, RgbdBatch, View};
use crate::scene::Scene;

/// The error of a render call made while writing the clip at `dir`.
pub(super) fn render_error(dir: &Path) -> impl Fn(RenderError) -> RgbdError + Copy + '_ {
    move |e| RgbdError::Image {
        path: dir.to_owned(),
        message: format!("rendering: {e}"),
    }
}

/// Adds `scene` to `renderer` to write a clip to `dir`: its slot, and its camera scaled to the
/// renderer's size.
pub(super) fn add_clip_scene(
    scene: &Scene,
    renderer: &mut dyn Renderer,
    dir: &Path,
) -> Result<(usize, Intrinsics), RgbdError> {
    let (w, h) = renderer.size();
    let slot = renderer
        .add_scene(Arc::new(scene.cloud.clone()))
        .map_err(render_error(dir))?;
    Ok((slot, scene.meta.intrinsics.scaled_to(w, h)))
}

/// The views of `poses` in the scene at renderer slot `slot`, with the scene's camera scaled to
/// `width`×`height` and its clipping planes.
pub fn scene_views(
    scene: &Scene,
    slot: usize,
    poses: &[crate::pose::Pose],
    width: u32,
    height: u32,
) -> Vec<View> {
    let intrinsics = scene.meta.intrinsics.scaled_to(width, height);
    poses
        .iter()
        .map(|p| View {
            scene: slot,
            world_from_camera: *p,
            intrinsics,
            near: scene.meta.near as f32,
            far: scene.meta.far as f32,
        })
        .collect()
}

/// Renders every pose of `scene`'s trajectory with `renderer` (its size), adds `noise` to the
/// depth if given, and writes the clip to `dir` (ground truth: the trajectory as it is).
/// Returns the number of frames.
pub fn write_scene_clip(
    scene: &Scene,
    renderer: &mut dyn Renderer,
    noise: Option<&DepthNoise>,
    dir: &Path,
) -> Result<usize, RgbdError> {
    let (w, h) = renderer.size();
    let (slot, intrinsics) = add_clip_scene(scene, renderer, dir)?;
    let render_err = render_error(dir);
    let views = scene_views(scene, slot, &scene.trajectory.poses, w, h);
    let (mut rgb, mut depth) = (Vec::with_capacity(views.len()), Vec::with_capacity(views.len()));
    let mut batch = RgbdBatch::default();
    // In batches: a long clip at full size does not have to fit in memory twice.
    for (c, chunk) in views.chunks(32).enumerate() {
        renderer.render(chunk, &mut batch).map_err(render_err)?;
        for f in 0..batch.frames {
            rgb.push(batch.rgb_frame(f).to_vec());
            let d = batch.depth_frame(f);
            depth.push(match noise {
                Some(n) => n.apply(d, &intrinsics, (c * 32 + f) as u64),
                None => d.to_vec(),
            });
        }
    }
    let camera = RgbdIntrinsics {
        depth_units_per_mm: TUM_DEPTH_UNITS_PER_MM,
        intrinsics,
    };
    write_clip(dir, &camera, &scene.trajectory, &rgb, &depth)?;
    Ok(views.len())
}
