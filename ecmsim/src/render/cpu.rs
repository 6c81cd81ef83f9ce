//! The CPU backend: frames in parallel with rayon, each a single-threaded splat into a private
//! 64-bit z-buffer (`depth_bits << 32 | point index`) followed by the fill/resolve pass.

use std::sync::Arc;

use rayon::prelude::*;

use super::lod::{self, CULLED, Detail};
use super::{
    EMPTY_KEY, FILL_RATIO, Frustum, GUARD, Inspect, RenderError, Renderer, RgbdBatch, View, ViewParams,
    check_views, zbuf_size,
};
// Points are projected a block at a time: branch-free over the block (so it vectorizes), then a
// scalar loop scatters it into the z-buffer.
use crate::points::{BLOCK, PointCloud, unpack_rgb};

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

/// Slots past the end of the z-buffer that rejected points are sent to, which keeps the scatter
/// loop free of unpredictable branches. Point k of a block goes to slot `k % TRASH_SLOTS`, so
/// that successive rejected points do not wait on each other's write to one slot.
pub const TRASH_SLOTS: usize = 8;

/// Length of the z-buffer [`splat`] needs for a `width`×`height` image: the image with its guard
/// band, then the [`TRASH_SLOTS`].
pub fn zbuf_len(width: u32, height: u32) -> usize {
    let (zw, zh) = zbuf_size(width, height);
    zw as usize * zh as usize + TRASH_SLOTS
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
    let trash = (zbuf.len() - TRASH_SLOTS) as u32;
    let frustum = p.frustum();
    let blocks = cloud.blocks();
    for (c, &stride) in strides.iter().enumerate() {
        if stride == CULLED {
            continue;
        }
        let chunk = cloud.chunk_range(c);
        if stride > 1 {
            splat_thinned(cloud, p, chunk, stride as usize, trash, zbuf);
            continue;
        }
        // The blocks of a chunk the frustum cuts are tested against the planes that cut it:
        // those wholly outside would only feed the trash slots (measured: 29 % of the points
        // of the chunks kept).
        let Some(cut) = frustum.cuts(&cloud.chunks()[c], Frustum::ALL) else {
            continue;
        };
        for start in chunk.step_by(BLOCK) {
            if cut == 0 || frustum.cuts(&blocks[start / BLOCK], cut).is_some() {
                splat_block(cloud, p, start, trash, zbuf);
            }
        }
    }
    zbuf[trash as usize..].fill(EMPTY_KEY);
}

/// Splats the block of (at most [`BLOCK`]) points starting at storage index `start`.
#[inline(always)]
fn splat_block(cloud: &PointCloud, p: &ViewParams, start: usize, trash: u32, zbuf: &mut [u64]) {
    let (xs, ys, zs) = (cloud.xs(), cloud.ys(), cloud.zs());
    let mut pixel = [0u32; BLOCK];
    let mut depth = [0u32; BLOCK];
    let n = (cloud.len() - start).min(BLOCK);
    if n == BLOCK {
        let r = start..start + BLOCK;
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
            b[..n].copy_from_slice(&a[start..start + n]);
            b
        };
        let (x, y, z) = (pad(xs), pad(ys), pad(zs));
        project_block(p, trash, [&x, &y, &z], &mut pixel, &mut depth);
    }
    for k in 0..n {
        let key = (depth[k] as u64) << 32 | (start + k) as u64;
        let slot = &mut zbuf[pixel[k] as usize];
        *slot = (*slot).min(key);
    }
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

/// Projects a block of points: pixel index (or a trash slot from `trash` on, when outside the
/// frustum) and depth bits.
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
        pixel[k] = if inside {
            index
        } else {
            trash + (k % TRASH_SLOTS) as u32
        };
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

/// What [`resolve`] records for a pixel showing no point: the low half of [`EMPTY_KEY`] (a
/// cloud never holds u32::MAX points, indices being 32-bit, so it is no point's index).
const NO_POINT: u32 = EMPTY_KEY as u32;

/// Applies the fill rule and writes RGB and depth for one frame. The 3×3 minimum is separable:
/// a horizontal 3-minimum per z-buffer row, then the minimum of three such rows; the rare pixels
/// still empty then scan their 5×5 window. The guard band means no window is ever clipped.
///
/// The colours are gathered from the point index each pixel shows (kept in `shown`, reused
/// between calls), one row behind the fill, whose loop prefetches them: a scene's colours do
/// not fit the core's cache, and a load that waits for its miss costs more than the rest of the
/// pixel (measured: the colour load was ≈ 2/3 of the pass when the fill loop made it, and a
/// third of the pass when a second loop did).
pub fn resolve(
    cloud: &PointCloud,
    zbuf: &[u64],
    width: usize,
    height: usize,
    shown: &mut Vec<u32>,
    rgb: &mut [u8],
    depth: &mut [f32],
) {
    let job = Resolve {
        cloud,
        zbuf,
        width,
        height,
        shown,
        rgb,
        depth,
    };
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above; only the vector width changes.
        #[allow(unsafe_code)]
        unsafe {
            return resolve_avx2(job);
        }
    }
    resolve_portable(job)
}

/// [`resolve`]'s arguments, passed on to the variant the CPU runs.
struct Resolve<'a> {
    cloud: &'a PointCloud,
    zbuf: &'a [u64],
    width: usize,
    height: usize,
    shown: &'a mut Vec<u32>,
    rgb: &'a mut [u8],
    depth: &'a mut [f32],
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn resolve_avx2(job: Resolve<'_>) {
    resolve_portable(job)
}

#[inline(always)]
fn resolve_portable(job: Resolve<'_>) {
    let Resolve {
        cloud,
        zbuf,
        width,
        height,
        shown,
        rgb,
        depth,
    } = job;
    let g = GUARD as usize;
    let zw = width + 2 * g;
    shown.resize(width * height, NO_POINT);
    let colors = cloud.colors();
    // Horizontal 3-minima of z-buffer row r, for the image columns.
    let hmin = |r: usize, out: &mut [u64]| {
        let row = &zbuf[r * zw + g - 1..r * zw + g + width + 1];
        for ((o, a), (b, c)) in out.iter_mut().zip(row).zip(row[1..].iter().zip(&row[2..])) {
            *o = (*a).min(*b).min(*c);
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
        let mut empty = false;
        let neighbours = rows[0].iter().zip(&rows[1]).zip(&rows[2]);
        for ((((a, b), c), &own), (s, d)) in neighbours
            .zip(own_row)
            .zip(shown_row.iter_mut().zip(depth_row.iter_mut()))
        {
            // choose() without branches, so that the loop vectorizes.
            let best = (*a).min(*b).min(*c);
            let far = (own == EMPTY_KEY) | (key_depth(own) > key_depth(best) * FILL_RATIO);
            let key = if far { best } else { own };
            empty |= key == EMPTY_KEY;
            *s = key as u32;
            *d = if key == EMPTY_KEY { 0.0 } else { key_depth(key) };
        }
        if empty {
            for x in 0..width {
                if shown_row[x] == NO_POINT {
                    let key = filled_key(zbuf, width, x, y);
                    if key != EMPTY_KEY {
                        shown_row[x] = key as u32;
                        depth_row[x] = key_depth(key);
                    }
                }
            }
        }
        prefetch_colors(colors, shown_row);
        if y > 0 {
            let r = (y - 1) * width..y * width;
            gather_colors(colors, &shown[r.clone()], &mut rgb[3 * r.start..3 * r.end]);
        }
        rows.rotate_left(1);
    }
    let r = (height.max(1) - 1) * width..height * width;
    gather_colors(colors, &shown[r.clone()], &mut rgb[3 * r.start..3 * r.end]);
}

/// Asks the cache for the colours of `indices` ahead of [`gather_colors`] (x86; elsewhere the
/// gather waits for them).
#[inline(always)]
fn prefetch_colors(colors: &[u32], indices: &[u32]) {
    #[cfg(target_arch = "x86_64")]
    for &i in indices {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let i = if i == NO_POINT { 0 } else { i as usize };
        // SAFETY: a prefetch never faults; the address is within `colors` anyway.
        #[allow(unsafe_code)]
        unsafe {
            _mm_prefetch::<_MM_HINT_T0>(colors.as_ptr().wrapping_add(i).cast());
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (colors, indices);
}

/// Writes the colour of each point of `indices` (black for [`NO_POINT`]) into `rgb`.
#[inline(always)]
fn gather_colors(colors: &[u32], indices: &[u32], rgb: &mut [u8]) {
    for (&i, c) in indices.iter().zip(rgb.chunks_exact_mut(3)) {
        let packed = if i == NO_POINT { 0 } else { colors[i as usize] };
        c.copy_from_slice(&unpack_rgb(packed));
    }
}
