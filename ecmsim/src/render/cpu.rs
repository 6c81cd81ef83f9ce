//! The CPU backend: frames in parallel with rayon, each a single-threaded splat into a private
//! 64-bit z-buffer (`depth_bits << 32 | point index`) followed by the fill/resolve pass.

use std::sync::Arc;

use rayon::prelude::*;

use super::{EMPTY_KEY, FILL_RATIO, RenderError, Renderer, RgbdBatch, View, ViewParams, check_views};
use crate::points::{CHUNK, PointCloud, unpack_rgb};

/// Renders on the CPU with rayon (the fast path on machines without a GPU).
#[derive(Debug)]
pub struct CpuRenderer {
    width: u32,
    height: u32,
    scenes: Vec<Arc<PointCloud>>,
}

impl CpuRenderer {
    /// A renderer for `width`×`height` images.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            scenes: Vec::new(),
        }
    }
}

impl Renderer for CpuRenderer {
    fn name(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }

    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn add_scene(&mut self, cloud: Arc<PointCloud>) -> Result<usize, RenderError> {
        self.scenes.push(cloud);
        Ok(self.scenes.len() - 1)
    }

    fn render(&mut self, views: &[View], out: &mut RgbdBatch) -> Result<(), RenderError> {
        check_views(views, self.scenes.len())?;
        let (w, h) = (self.width as usize, self.height as usize);
        out.reset(self.width, self.height, views.len());
        let px = w * h;
        views
            .par_iter()
            .zip(out.rgb.par_chunks_mut(px * 3))
            .zip(out.depth.par_chunks_mut(px))
            .for_each_init(
                || vec![EMPTY_KEY; px],
                |zbuf, ((view, rgb), depth)| {
                    let cloud = &self.scenes[view.scene];
                    let params = ViewParams::new(view);
                    splat(cloud, &params, w, zbuf);
                    resolve(cloud, zbuf, w, h, rgb, depth);
                },
            );
        Ok(())
    }
}

/// Splats every visible point of `cloud` into `zbuf` (cleared first), keeping the smallest key.
pub fn splat(cloud: &PointCloud, p: &ViewParams, width: usize, zbuf: &mut [u64]) {
    zbuf.fill(EMPTY_KEY);
    let (xs, ys, zs) = (cloud.xs(), cloud.ys(), cloud.zs());
    let [r0, r1, r2] = p.rows;
    for (c, bounds) in cloud.chunks().iter().enumerate() {
        if !p.may_see(bounds) {
            continue;
        }
        let start = c * CHUNK;
        let end = (start + CHUNK).min(xs.len());
        for i in start..end {
            let (x, y, z) = (xs[i], ys[i], zs[i]);
            let w = r2[0] * x + r2[1] * y + r2[2] * z + r2[3];
            // The negated form also rejects NaN.
            if !(w >= p.near && w <= p.far) {
                continue;
            }
            let u = (r0[0] * x + r0[1] * y + r0[2] * z + r0[3]) / w;
            let v = (r1[0] * x + r1[1] * y + r1[2] * z + r1[3]) / w;
            if !(u >= 0.0 && u < p.width && v >= 0.0 && v < p.height) {
                continue;
            }
            let pixel = v as usize * width + u as usize;
            let key = (w.to_bits() as u64) << 32 | i as u64;
            if key < zbuf[pixel] {
                zbuf[pixel] = key;
            }
        }
    }
}

/// Depth (mm) stored in a z-buffer key.
pub fn key_depth(key: u64) -> f32 {
    f32::from_bits((key >> 32) as u32)
}

/// The key a pixel shows after the fill rule (see the module docs of `render`).
pub fn filled_key(zbuf: &[u64], width: usize, height: usize, x: usize, y: usize) -> u64 {
    let own = zbuf[y * width + x];
    let mut best = own;
    for ny in y.saturating_sub(1)..=(y + 1).min(height - 1) {
        for nx in x.saturating_sub(1)..=(x + 1).min(width - 1) {
            best = best.min(zbuf[ny * width + nx]);
        }
    }
    if own == EMPTY_KEY || key_depth(own) > key_depth(best) * FILL_RATIO {
        best
    } else {
        own
    }
}

/// Applies the fill rule and writes RGB and depth for one frame.
pub fn resolve(
    cloud: &PointCloud,
    zbuf: &[u64],
    width: usize,
    height: usize,
    rgb: &mut [u8],
    depth: &mut [f32],
) {
    let colors = cloud.colors();
    for y in 0..height {
        for x in 0..width {
            let key = filled_key(zbuf, width, height, x, y);
            let o = y * width + x;
            if key == EMPTY_KEY {
                rgb[3 * o..3 * o + 3].fill(0);
                depth[o] = 0.0;
            } else {
                let c = unpack_rgb(colors[(key & 0xffff_ffff) as usize]);
                rgb[3 * o..3 * o + 3].copy_from_slice(&c);
                depth[o] = key_depth(key);
            }
        }
    }
}
