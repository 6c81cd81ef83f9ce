//! Level of detail: per view, how many of each chunk's points a frame needs.
//!
//! A chunk is [`CHUNK`] consecutive points of the Morton-ordered cloud, so it covers a compact
//! cell of space, and every `s`-th point of it (`s` a power of two) is an even subsample of that
//! cell: the points are already a multi-resolution set, with no copy. Per view a chunk's pixel
//! footprint is the smaller of two bounds:
//! - the patch of surface its points sample (`PointCloud::chunk_surfaces`: area and normal, 16
//!   bytes a chunk) projected from its centre: `area · |n · d̂| · fx · fy / (z² cos θ)` pixels for
//!   the unit ray `d̂` to it, its camera depth `z` and its angle θ off the optical axis, with
//!   `|n · d̂|` floored at [`MIN_FACING`] (a chunk of two layers has no one normal);
//! - the screen rectangle of its bounding box's eight projected corners, clipped to the z-buffer.
//!
//! The chunk is drawn with the largest stride that still leaves [`POINTS_PER_PIXEL`] points on
//! each of those pixels. Chunks that cross the near plane are drawn whole. [`Detail::Exact`]
//! draws every point (the reference).
//!
//! Both backends take the same strides from [`strides`], so they draw the same points and keep
//! their parity; a drawn point keeps its index, so ties resolve as in the exact render.

use super::ViewParams;
use crate::points::{Aabb, CHUNK, PointCloud, Surface};

/// How much of a cloud a frame draws.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Detail {
    /// Every point in the frustum (the reference).
    #[default]
    Exact,
    /// Each chunk's points thinned to what its pixel footprint needs (this module).
    Lod,
}

impl std::fmt::Display for Detail {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Detail::Exact => "exact",
            Detail::Lod => "lod",
        })
    }
}

/// Points a thinned chunk keeps per pixel of its footprint. The colour error grows as it falls:
/// a pixel shows its nearest point, and a thinned chunk often drops that one for a neighbour of
/// another colour (docs/benchmarks.md, "Level of detail": 1.5 keeps 88 % of the points at
/// 160×128 and 37.6 dB; 1.0 keeps 76 % at 33.7 dB).
pub const POINTS_PER_PIXEL: f64 = 1.5;

/// The smallest `|n · d̂|` the surface bound uses.
pub const MIN_FACING: f64 = 0.25;

/// The largest stride (a chunk keeps at least `CHUNK / MAX_STRIDE` points).
pub const MAX_STRIDE: u32 = 64;

/// A stride that means "culled: outside the view".
pub const CULLED: u32 = 0;

/// What [`chunk_stride`] needs of a view beyond its projection: the camera centre (world, mm)
/// and `fx · fy` (px²), both read back from the projection rows.
#[derive(Debug, Clone, Copy)]
pub struct ViewGeometry {
    /// Camera centre in world coordinates (mm).
    pub centre: [f64; 3],
    /// Unit optical axis (camera +z) in world coordinates.
    pub axis: [f64; 3],
    /// `fx · fy` (px²).
    pub focal_area: f64,
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl ViewGeometry {
    /// From `K' · camera_from_world`: row 2 is `(r₃, t_z)` with `r₃` the optical axis, row 0 is
    /// `fx·r₁ + c·r₃`, so `fx² = |row 0|² − (row 0 · r₃)²` (as `r₁ ⊥ r₃`, both unit), and the
    /// centre is where all three rows vanish.
    pub fn of(p: &ViewParams) -> ViewGeometry {
        let row = |r: usize| [p.rows[r][0] as f64, p.rows[r][1] as f64, p.rows[r][2] as f64];
        let axis = row(2);
        let f = |r: usize| (dot(row(r), row(r)) - dot(row(r), axis).powi(2)).max(0.0).sqrt();
        let m = nalgebra::Matrix3::from_fn(|r, c| p.rows[r][c] as f64);
        let t = nalgebra::Vector3::from_fn(|r, _| -(p.rows[r][3] as f64));
        let centre = m.lu().solve(&t).map_or([0.0; 3], |c| [c[0], c[1], c[2]]);
        ViewGeometry {
            centre,
            axis,
            focal_area: f(0) * f(1),
        }
    }
}

/// The stride of a chunk (`bounds`, `n` points sampling `surface`) in view `p` (geometry `g`):
/// [`CULLED`], 1 (every point) or a power of two up to [`MAX_STRIDE`].
pub fn chunk_stride(
    p: &ViewParams,
    g: &ViewGeometry,
    bounds: &Aabb,
    n: usize,
    surface: &Surface,
    detail: Detail,
) -> u32 {
    if !p.may_see(bounds) {
        return CULLED;
    }
    if detail == Detail::Exact || n < 2 {
        return 1;
    }
    let (mut u0, mut u1, mut v0, mut v1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for c in bounds.corners() {
        let [uh, vh, w] = p.project_f64(c);
        if w < p.near as f64 {
            // Behind or across the near plane: the rectangle is unbounded.
            return 1;
        }
        let (u, v) = (uh / w, vh / w);
        u0 = u0.min(u);
        u1 = u1.max(u);
        v0 = v0.min(v);
        v1 = v1.max(v);
    }
    let span = |lo: f64, hi: f64, size: f32| (hi.min(size as f64) - lo.max(0.0)).max(0.0) + 1.0;
    let rectangle = span(u0, u1, p.width) * span(v0, v1, p.height);
    let centre: [f64; 3] = std::array::from_fn(|k| 0.5 * (bounds.min[k] as f64 + bounds.max[k] as f64));
    let d: [f64; 3] = std::array::from_fn(|k| centre[k] - g.centre[k]);
    let dist = dot(d, d).sqrt();
    let z = dot(d, g.axis);
    let normal = surface.normal.map(|v| v as f64);
    let facing = (dot(normal, d).abs() / dist).max(MIN_FACING);
    let patch = if z > 0.0 && dist > 0.0 {
        surface.area as f64 * facing * g.focal_area * dist / (z * z * z) + 1.0
    } else {
        f64::INFINITY
    };
    let keep = POINTS_PER_PIXEL * rectangle.min(patch);
    let mut stride = 1u32;
    while stride < MAX_STRIDE && n as f64 / (2 * stride) as f64 >= keep {
        stride *= 2;
    }
    stride
}

/// Strides of every chunk of `cloud` in one view (see [`chunk_stride`]), into `out`.
pub fn strides(p: &ViewParams, cloud: &PointCloud, detail: Detail, out: &mut Vec<u32>) {
    strides_of(
        p,
        cloud.chunks(),
        cloud.chunk_surfaces(),
        cloud.len(),
        detail,
        out,
    )
}

/// [`strides`] from a cloud's parts: `chunks` bounds, `surfaces`, `points` in all.
fn strides_of(
    p: &ViewParams,
    chunks: &[Aabb],
    surfaces: &[Surface],
    points: usize,
    detail: Detail,
    out: &mut Vec<u32>,
) {
    let g = ViewGeometry::of(p);
    out.clear();
    out.extend(chunks.iter().zip(surfaces).enumerate().map(|(c, (b, s))| {
        let n = (points - c * CHUNK).min(CHUNK);
        chunk_stride(p, &g, b, n, s, detail)
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(width: f32, height: f32) -> ViewParams {
        // Camera at the origin looking along +z, f = 100 px, principal point at the centre.
        ViewParams {
            rows: [
                [100.0, 0.0, width / 2.0, 0.0],
                [0.0, 100.0, height / 2.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
            ],
            near: 1.0,
            far: 1000.0,
            width,
            height,
        }
    }

    fn cube(centre: [f32; 3], half: f32) -> Aabb {
        Aabb {
            min: centre.map(|c| c - half),
            max: centre.map(|c| c + half),
        }
    }

    /// A face-on patch of `area` mm² (normal along the optical axis).
    fn facing(area: f32) -> Surface {
        Surface {
            area,
            normal: [0.0, 0.0, 1.0],
        }
    }

    fn stride(p: &ViewParams, b: &Aabb, n: usize, s: &Surface, d: Detail) -> u32 {
        chunk_stride(p, &ViewGeometry::of(p), b, n, s, d)
    }

    #[test]
    fn geometry_is_read_back_from_the_rows() {
        let g = ViewGeometry::of(&params(160.0, 128.0));
        assert_eq!(g.axis, [0.0, 0.0, 1.0]);
        assert!((g.focal_area - 1e4).abs() < 1e-6);
        assert!(g.centre.iter().all(|c| c.abs() < 1e-9), "{:?}", g.centre);
        // A camera moved to (1, 2, 3): the rows' last column is −K'·c.
        let mut p = params(160.0, 128.0);
        for r in 0..3 {
            p.rows[r][3] = -(p.rows[r][0] + 2.0 * p.rows[r][1] + 3.0 * p.rows[r][2]);
        }
        let c = ViewGeometry::of(&p).centre;
        assert!(
            (c[0] - 1.0).abs() < 1e-4 && (c[1] - 2.0).abs() < 1e-4 && (c[2] - 3.0).abs() < 1e-4,
            "{c:?}"
        );
    }

    #[test]
    fn exact_draws_every_visible_chunk_whole() {
        let p = params(160.0, 128.0);
        let s = facing(1.0);
        assert_eq!(
            stride(&p, &cube([0.0, 0.0, 100.0], 0.1), 512, &s, Detail::Exact),
            1
        );
        assert_eq!(
            stride(&p, &cube([0.0, 0.0, -100.0], 0.1), 512, &s, Detail::Exact),
            CULLED
        );
        assert_eq!(
            stride(&p, &cube([0.0, 0.0, -100.0], 0.1), 512, &s, Detail::Lod),
            CULLED
        );
    }

    #[test]
    fn stride_follows_the_footprint() {
        let p = params(160.0, 128.0);
        // 16 mm² face on at 100 mm: 16 · 1e4 / 1e4 = 16 px, + 1 = 17 px, keep 25.5 points:
        // 512 / 16 = 32 ≥ 25.5 and 512 / 32 = 16 < 25.5 → stride 16. The rectangle (a 4 mm
        // cube: 5.08² ≈ 25.8 px) is the looser bound here.
        let b = cube([0.0, 0.0, 100.0], 2.0);
        assert_eq!(stride(&p, &b, 512, &facing(16.0), Detail::Lod), 16);
        // Twice as near: 4 × the pixels (65 px, keep 97.5): 512 / 4 = 128 ≥ 97.5 → stride 4.
        assert_eq!(
            stride(&p, &cube([0.0, 0.0, 50.0], 2.0), 512, &facing(16.0), Detail::Lod),
            4
        );
        // Seen edge on, the facing is floored at 1/4: 4 + 1 = 5 px, keep 7.5 → stride 64 (the cap).
        let edge = Surface {
            area: 16.0,
            normal: [1.0, 0.0, 0.0],
        };
        assert_eq!(stride(&p, &b, 512, &edge, Detail::Lod), MAX_STRIDE);
        // A huge patch is bounded by the rectangle, itself clipped to the z-buffer: the whole
        // image (161 × 129 px) needs every point.
        assert_eq!(
            stride(
                &p,
                &cube([0.0, 0.0, 100.0], 500.0),
                512,
                &facing(1e6),
                Detail::Lod
            ),
            1
        );
        // Across the near plane: whole.
        assert_eq!(
            stride(&p, &cube([0.0, 0.0, 1.0], 2.0), 512, &facing(0.0), Detail::Lod),
            1
        );
        // One point is drawn as it is.
        assert_eq!(
            stride(&p, &cube([0.0, 0.0, 100.0], 0.0), 1, &facing(0.0), Detail::Lod),
            1
        );
    }

    #[test]
    fn strides_of_a_cloud_count_the_last_chunk_short() {
        let p = params(160.0, 128.0);
        let chunks = vec![cube([0.0, 0.0, 100.0], 0.1); 2];
        let mut out = Vec::new();
        // One pixel each (area 0): 512 points thin to the cap; the second chunk's 2 points keep
        // both (2 / 2 = 1 < 1.5).
        strides_of(&p, &chunks, &[facing(0.0); 2], CHUNK + 2, Detail::Lod, &mut out);
        assert_eq!(out, vec![MAX_STRIDE, 1]);
    }
}
