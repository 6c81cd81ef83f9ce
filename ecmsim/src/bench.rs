//! Render throughput measurement shared by `ecmsim bench render` and the criterion bench.

use std::sync::Arc;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::pose::{Pose, interpolate};
use crate::render::{RenderError, Renderer, RgbdBatch, View};
use crate::scene::Scene;

/// `n` views of the given scenes (round-robin over `slots`): poses along each expert trajectory
/// with a little random offset, as an episode would see them. Deterministic for a seed.
pub fn sample_views(
    scenes: &[&Scene],
    slots: &[usize],
    n: usize,
    width: u32,
    height: u32,
    seed: u64,
) -> Vec<View> {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let k = i % scenes.len();
            let scene = scenes[k];
            let poses = &scene.trajectory.poses;
            let s: f64 = rng.random();
            let j = ((poses.len() - 1) as f64 * s) as usize;
            let base: Pose = interpolate(&poses[j], &poses[(j + 1).min(poses.len() - 1)], rng.random());
            let jitter = crate::pose::camera_from_next(
                &std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
                &crate::pose::ActionLimits::default(),
            );
            View {
                scene: slots[k],
                world_from_camera: base * jitter,
                intrinsics: scene.meta.intrinsics.scaled_to(width, height),
                near: scene.meta.near as f32,
                far: scene.meta.far as f32,
            }
        })
        .collect()
}

/// Throughput at one batch size.
#[derive(Debug, Clone, Serialize)]
pub struct BatchResult {
    /// Frames per render call.
    pub batch: usize,
    /// Median frames per second over the repeats.
    pub median_fps: f64,
    /// Median seconds per render call.
    pub median_s: f64,
    /// Number of timed repeats.
    pub repeats: usize,
}

/// Times `renderer` on `views[..batch]` for each batch size: one warm-up call, then repeats
/// until `min_seconds` have passed (at least 5), reporting the median.
pub fn time_batches(
    renderer: &mut dyn Renderer,
    views: &[View],
    batches: &[usize],
    min_seconds: f64,
) -> Result<Vec<BatchResult>, RenderError> {
    let mut out = RgbdBatch::default();
    let mut results = Vec::new();
    for &batch in batches {
        let vs: Vec<View> = views.iter().cycle().take(batch).copied().collect();
        renderer.render(&vs, &mut out)?;
        let mut times = Vec::new();
        let start = Instant::now();
        while times.len() < 5 || start.elapsed().as_secs_f64() < min_seconds {
            let t = Instant::now();
            renderer.render(&vs, &mut out)?;
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        let median_s = times[times.len() / 2];
        results.push(BatchResult {
            batch,
            median_fps: batch as f64 / median_s,
            median_s,
            repeats: times.len(),
        });
    }
    Ok(results)
}

/// Adds the scenes to the renderer and returns their slots.
pub fn add_scenes(renderer: &mut dyn Renderer, scenes: &[&Scene]) -> Result<Vec<usize>, RenderError> {
    scenes
        .iter()
        .map(|s| renderer.add_scene(Arc::new(s.cloud.clone())))
        .collect()
}
