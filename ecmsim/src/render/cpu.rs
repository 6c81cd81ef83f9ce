//! The CPU backend: frames in parallel with rayon, each a single-threaded splat into a private
//! 64-bit z-buffer (`depth_bits << 32 | point index`) followed by the fill/resolve pass.

use std::sync::Arc;

use rayon::prelude::*;

use super::lod::{self, CULLED, Detail};
use super::{
    EMPTY_KEY, FILL_RATIO, GUARD, Inspect, RenderError, Renderer, RgbdBatch, View, ViewParams, check_views,
    zbuf_size,
};
use crate::points::{PointCloud, unpack_rgb};

/// Renders on the CPU with rayon (the fast path on machines without a GPU).
#[derive(Debug)]
pub struct CpuRenderer {
    width: u32,
    height: u32,
    detail: Detail,
    scenes: Vec<Arc<PointCloud>>,
}

impl CpuRenderer {
    /// A renderer for `width`×`height` images that draws every point ([`Detail::Exact`]).
    pub fn new(width: u32, height: u32) -> Self {
        Self::with_detail(width, height, Detail::Exact)
    }

    /// A renderer for `width`×`height` images at the given level of detail (`render::lod`).
    pub fn with_detail(width: u32, height: u32, detail: Detail) -> Self {
        Self {
            width,
            height,
            detail,
            scenes: Vec::new(),
        }
    }
}

impl Renderer for CpuRenderer {
    fn name(&self) -> String {
        let lod = if self.detail == Detail::Lod { ", lod" } else { "" };
        format!("cpu ({} threads{lod})", rayon::current_num_threads())
    }

    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn add_scene(&mut self, cloud: Arc<PointCloud>) -> Result<usize, RenderError> {
        self.scenes.push(cloud);
        Ok(self.scenes.len() - 1)
    }

    fn render(&mut self, views: &[View], out: &mut RgbdBatch) -> Result<(), RenderError> {
        self.render_inspect(views, out, &|_, _| {})
    }

    fn render_inspect(
        &mut self,
        views: &[View],
        out: &mut RgbdBatch,
        inspect: &Inspect<'_>,
    ) -> Result<(), RenderError> {
        check_views(views, self.scenes.len(), (self.width, self.height))?;
        let (w, h) = (self.width as usize, self.height as usize);
        out.reset(self.width, self.height, views.len());
        let px = w * h;
        let zbuf_len = zbuf_len(self.width, self.height);
        views
            .par_iter()
            .zip(out.rgb.par_chunks_mut(px * 3))
            .zip(out.depth.par_chunks_mut(px))
            .enumerate()
            .for_each_init(
                || (vec![EMPTY_KEY; zbuf_len], Vec::new(), Vec::new()),
                |(zbuf, strides, shown), (k, ((view, rgb), depth))| {
                    let cloud = &self.scenes[view.scene];
                    let params = ViewParams::new(view);
                    lod::strides(&params, cloud, self.detail, strides);
                    splat_strided(cloud, &params, strides, zbuf);
                    resolve(cloud, zbuf, w, h, shown, rgb, depth);
                    inspect(k, depth);
                },
            );
        Ok(())
    }
}

/// Points projected per block: the projection runs branch-free over a block (so it vectorizes),
/// then a scalar loop scatters the block into the z-buffer.
const BLOCK: usize = 64;

/// Length of the z-buffer [`splat`] needs for a `width`×`height` image: the image with its guard
/// band, plus one slot past the end that rejected points are sent to (which keeps the scatter
/// loop free of unpredictable branches).
pub fn zbuf_len(width: u32, height: u32) -> usize {
    let (zw, zh) = zbuf_size(width, height);
    zw as usize * zh as usize + 1
}

/// Splats every visible point of `cloud` into `zbuf` (cleared first, [`zbuf_len`] long, row
/// stride `p.width`), keeping the smallest key.
pub fn splat(cloud: &PointCloud, p: &ViewParams, zbuf: &mut [u64]) {
    let mut strides = Vec::new();
    lod::strides(p, cloud, Detail::Exact, &mut strides);
    splat_strided(cloud, p, &strides, zbuf)
}

/// [`splat`] with each chunk's stride given (`render::lod`: [`CULLED`], 1 for every point, `s`
/// for every `s`-th).
pub fn splat_strided(cloud: &PointCloud, p: &ViewParams, strides: &[u32], zbuf: &mut [u64]) {
    assert_eq!(strides.len(), cloud.chunks().len(), "one stride per chunk");
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above. Only the vector width changes, not
        // the arithmetic (no FMA contraction), so the result is bit-identical.
        #[allow(unsafe_code)]
        unsafe {
            return splat_avx2(cloud, p, strides, zbuf);
        }
    }
    splat_portable(cloud, p, strides, zbuf)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn splat_avx2(cloud: &PointCloud, p: &ViewParams, strides: &[u32], zbuf: &mut [u64]) {
    splat_portable(cloud, p, strides, zbuf)
}

#[inline(always)]
fn splat_portable(cloud: &PointCloud, p: &ViewParams, strides: &[u32], zbuf: &mut [u64]) {
    zbuf.fill(EMPTY_KEY);
    let trash = (zbuf.len() - 1) as u32;
    let (xs, ys, zs) = (cloud.xs(), cloud.ys(), cloud.zs());
    let mut pixel = [0u32; BLOCK];
    let mut depth = [0u32; BLOCK];
    for (c, &stride) in strides.iter().enumerate() {
        if stride == CULLED {
            continue;
        }
        let chunk = cloud.chunk_range(c);
        let (start, end) = (chunk.start, chunk.end);
        if stride > 1 {
            splat_thinned(cloud, p, start..end, stride as usize, trash, zbuf);
            continue;
        }
        for block in (start..end).step_by(BLOCK) {
            let n = (end - block).min(BLOCK);
            if n == BLOCK {
                let r = block..block + BLOCK;
                let (x, y, z) = (&xs[r.clone()], &ys[r.clone()], &zs[r]);
                project_block(
                    p,
                    trash,
                    [x, y, z].map(|a| a.try_into().expect("full block")),
                    &mut pixel,
                    &mut depth,
                );
            } else {
                // The tail: pad with NaN points, which every frustum test rejects.
                let pad = |a: &[f32]| {
                    let mut b = [f32::NAN; BLOCK];
                    b[..n].copy_from_slice(&a[block..block + n]);
                    b
                };
                let (x, y, z) = (pad(xs), pad(ys), pad(zs));
                project_block(p, trash, [&x, &y, &z], &mut pixel, &mut depth);
            }
            for k in 0..n {
                let key = (depth[k] as u64) << 32 | (block + k) as u64;
                let slot = &mut zbuf[pixel[k] as usize];
                *slot = (*slot).min(key);
            }
        }
    }
    zbuf[trash as usize] = EMPTY_KEY;
}

/// Splats every `stride`-th point of `range` (a thinned chunk): gathered into one padded block,
/// projected as [`splat`] projects, scattered with the points' own indices.
#[inline(always)]
fn splat_thinned(
    cloud: &PointCloud,
    p: &ViewParams,
    range: std::ops::Range<usize>,
    stride: usize,
    trash: u32,
    zbuf: &mut [u64],
) {
    let (xs, ys, zs) = (cloud.xs(), cloud.ys(), cloud.zs());
    let mut pixel = [0u32; BLOCK];
    let mut depth = [0u32; BLOCK];
    let mut index = [0u32; BLOCK];
    let mut block = [[f32::NAN; BLOCK]; 3];
    let mut n = 0;
    let mut flush = |block: &mut [[f32; BLOCK]; 3], index: &[u32; BLOCK], n: usize| {
        let [x, y, z] = &*block;
        project_block(p, trash, [x, y, z], &mut pixel, &mut depth);
        for k in 0..n {
            let key = (depth[k] as u64) << 32 | index[k] as u64;
            let slot = &mut zbuf[pixel[k] as usize];
            *slot = (*slot).min(key);
        }
    };
    for i in range.step_by(stride) {
        block[0][n] = xs[i];
        block[1][n] = ys[i];
        block[2][n] = zs[i];
        index[n] = i as u32;
        n += 1;
        if n == BLOCK {
            flush(&mut block, &index, n);
            n = 0;
        }
    }
    if n > 0 {
        for b in block.iter_mut() {
            b[n..].fill(f32::NAN);
        }
        flush(&mut block, &index, n);
    }
}

/// Projects a block of points: pixel index (or `trash` when outside the frustum) and depth bits.
/// Fixed-size arrays let the compiler drop bounds checks and vectorize the loop.
#[inline(always)]
fn project_block(
    p: &ViewParams,
    trash: u32,
    [xs, ys, zs]: [&[f32; BLOCK]; 3],
    pixel: &mut [u32; BLOCK],
    depth: &mut [u32; BLOCK],
) {
    let [r0, r1, r2] = p.rows;
    for k in 0..BLOCK {
        let (x, y, z) = (xs[k], ys[k], zs[k]);
        let w = r2[0] * x + r2[1] * y + r2[2] * z + r2[3];
        let u = (r0[0] * x + r0[1] * y + r0[2] * z + r0[3]) / w;
        let v = (r1[0] * x + r1[1] * y + r1[2] * z + r1[3]) / w;
        // Written so that NaN fails every comparison and is rejected.
        let inside = w >= p.near && w <= p.far && u >= 0.0 && u < p.width && v >= 0.0 && v < p.height;
        // The pixel index computed in f32 (exact: it is an integer below 2^24) and read out of
        // the bit pattern after adding 2^23: unlike a saturating `as` cast this vectorizes.
        // Clamping first keeps rejected (even NaN) points in range.
        let uf = u.max(0.0).min(p.width - 1.0).floor();
        let vf = v.max(0.0).min(p.height - 1.0).floor();
        let index = (vf * p.width + uf + 8_388_608.0).to_bits() - 0x4B00_0000;
        pixel[k] = if inside { index } else { trash };
        depth[k] = w.to_bits();
    }
}

/// Depth (mm) stored in a z-buffer key.
pub fn key_depth(key: u64) -> f32 {
    f32::from_bits((key >> 32) as u32)
}

/// The key output pixel (x, y) shows after the fill rule (see the module docs of `render`); the
/// reference definition, used by tests. [`resolve`] computes the same thing for a whole frame.
/// `zbuf` is laid out as [`splat`] writes it (guard band included).
pub fn filled_key(zbuf: &[u64], width: usize, x: usize, y: usize) -> u64 {
    let g = GUARD as usize;
    let zw = width + 2 * g;
    let (cx, cy) = (x + g, y + g);
    let own = zbuf[cy * zw + cx];
    let window_min = |r: usize| {
        let mut best = EMPTY_KEY;
        for ny in cy - r..=cy + r {
            for nx in cx - r..=cx + r {
                best = best.min(zbuf[ny * zw + nx]);
            }
        }
        best
    };
    let key = choose(own, window_min(1));
    if key == EMPTY_KEY { window_min(2) } else { key }
}

#[inline(always)]
fn choose(own: u64, best: u64) -> u64 {
    if own == EMPTY_KEY || key_depth(own) > key_depth(best) * FILL_RATIO {
        best
    } else {
        own
    }
}

/// What [`resolve`] records for a pixel showing no point.
const NO_POINT: u32 = u32::MAX;

/// Applies the fill rule and writes RGB and depth for one frame. The 3×3 minimum is separable:
/// a horizontal 3-minimum per z-buffer row, then the minimum of three such rows; the rare pixels
/// still empty then scan their 5×5 window. The guard band means no window is ever clipped.
///
/// The colours are gathered in a second pass, from the point index each pixel shows (kept in
/// `shown`, reused between calls): a scene's colours do not fit the core's cache, and a loop
/// that does nothing else keeps many of those misses in flight at once, where the fill pass
/// would wait for them one at a time (measured: the colour load was ≈ 2/3 of the pass).
pub fn resolve(
    cloud: &PointCloud,
    zbuf: &[u64],
    width: usize,
    height: usize,
    shown: &mut Vec<u32>,
    rgb: &mut [u8],
    depth: &mut [f32],
) {
    let g = GUARD as usize;
    let zw = width + 2 * g;
    shown.resize(width * height, NO_POINT);
    // Horizontal 3-minima of z-buffer row r, for the image columns.
    let hmin = |r: usize, out: &mut [u64]| {
        let row = &zbuf[r * zw + g - 1..r * zw + g + width + 1];
        for (x, o) in out.iter_mut().enumerate() {
            *o = row[x].min(row[x + 1]).min(row[x + 2]);
        }
    };
    let mut rows = [
        vec![EMPTY_KEY; width],
        vec![EMPTY_KEY; width],
        vec![EMPTY_KEY; width],
    ];
    hmin(g - 1, &mut rows[0]);
    hmin(g, &mut rows[1]);
    for y in 0..height {
        // rows[0], rows[1], rows[2] hold the horizontal minima of z-buffer rows around image row y.
        hmin(y + g + 1, &mut rows[2]);
        let own_row = &zbuf[(y + g) * zw + g..(y + g) * zw + g + width];
        let shown_row = &mut shown[y * width..(y + 1) * width];
        let depth_row = &mut depth[y * width..(y + 1) * width];
        for x in 0..width {
            let best = rows[0][x].min(rows[1][x]).min(rows[2][x]);
            let mut key = choose(own_row[x], best);
            if key == EMPTY_KEY {
                key = filled_key(zbuf, width, x, y);
            }
            if key == EMPTY_KEY {
                shown_row[x] = NO_POINT;
                depth_row[x] = 0.0;
            } else {
                shown_row[x] = key as u32;
                depth_row[x] = key_depth(key);
            }
        }
        rows.rotate_left(1);
    }
    let colors = cloud.colors();
    for (&i, c) in shown.iter().zip(rgb.chunks_exact_mut(3)) {
        // A cloud never holds u32::MAX points (indices are 32-bit), so NO_POINT is no index.
        let packed = if i == NO_POINT { 0 } else { colors[i as usize] };
        c.copy_from_slice(&unpack_rgb(packed));
    }
}
