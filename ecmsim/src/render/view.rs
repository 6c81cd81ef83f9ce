//! A view to render and the per-view constants both backends compute from it identically.

use crate::camera::Intrinsics;
use crate::points::Aabb;
use crate::pose::Pose;

/// One frame to render: which scene, from where, with which (already scaled) camera.
#[derive(Debug, Clone, Copy)]
pub struct View {
    /// Scene slot returned by `Renderer::add_scene`.
    pub scene: usize,
    /// Camera pose (mm).
    pub world_from_camera: Pose,
    /// Intrinsics at the output size.
    pub intrinsics: Intrinsics,
    /// Near clipping distance (mm).
    pub near: f32,
    /// Far clipping distance (mm).
    pub far: f32,
}

impl View {
    pub(crate) fn check(&self) -> Result<(), String> {
        let m = self.world_from_camera.to_homogeneous();
        if m.iter().any(|v| !v.is_finite()) {
            return Err("pose is not finite".into());
        }
        if !(self.near > 0.0 && self.far > self.near && self.far.is_finite()) {
            return Err(format!("need 0 < near < far, got {}..{}", self.near, self.far));
        }
        self.intrinsics.validate().map_err(|e| e.to_string())
    }
}

/// Per-view constants in f32, laid out as the shader's uniform.
///
/// `rows` is `K' · camera_from_world` (3×4, row-major), where `K'` is the intrinsic matrix with
/// ½ px + the guard band g added to the principal point: for a world point p,
/// `(r0·p, r1·p, r2·p) = (w(u+½+g), w(v+½+g), w)` with w the camera depth, so the z-buffer pixel is
/// simply `⌊r0·p / w⌋, ⌊r1·p / w⌋`; `width`/`height` are the z-buffer's (image + 2g).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ViewParams {
    /// Projection rows, each (a, b, c, d) for `a x + b y + c z + d`.
    pub rows: [[f32; 4]; 3],
    /// Near clipping distance (mm).
    pub near: f32,
    /// Far clipping distance (mm).
    pub far: f32,
    /// Image width (px) as a float, for bounds tests.
    pub width: f32,
    /// Image height (px) as a float.
    pub height: f32,
}

impl ViewParams {
    /// Computes the constants in f64 and rounds once to f32.
    pub fn new(view: &View) -> ViewParams {
        let k = &view.intrinsics;
        let cam_from_world = view.world_from_camera.inverse().to_homogeneous();
        let g = super::GUARD as f64;
        let kp = nalgebra::Matrix3x4::new(
            k.fx,
            0.0,
            k.cx + 0.5 + g,
            0.0, //
            0.0,
            k.fy,
            k.cy + 0.5 + g,
            0.0, //
            0.0,
            0.0,
            1.0,
            0.0,
        );
        let p = kp * cam_from_world;
        ViewParams {
            rows: std::array::from_fn(|r| std::array::from_fn(|c| p[(r, c)] as f32)),
            near: view.near,
            far: view.far,
            width: super::zbuf_size(k.width, k.height).0 as f32,
            height: super::zbuf_size(k.width, k.height).1 as f32,
        }
    }

    /// The three projection rows at a point, in f64: `(w(u+½+g), w(v+½+g), w)`.
    pub fn project_f64(&self, c: [f32; 3]) -> [f64; 3] {
        std::array::from_fn(|r| {
            let row = self.rows[r];
            row[0] as f64 * c[0] as f64
                + row[1] as f64 * c[1] as f64
                + row[2] as f64 * c[2] as f64
                + row[3] as f64
        })
    }

    /// Conservative frustum test: false only when the box is certainly outside the view
    /// (all eight corners beyond one of the six planes, by a margin that covers f32 rounding).
    pub fn may_see(&self, b: &Aabb) -> bool {
        let mut outside = [true; 6];
        for c in b.corners() {
            let [uh, vh, w] = self.project_f64(c);
            let margin = 1e-3 * (1.0 + w.abs());
            let tests = [
                w < self.near as f64 - margin,
                w > self.far as f64 + margin,
                uh < -margin,
                uh > self.width as f64 * w + margin,
                vh < -margin,
                vh > self.height as f64 * w + margin,
            ];
            for (o, t) in outside.iter_mut().zip(tests) {
                *o &= t;
            }
        }
        !outside.iter().any(|&o| o)
    }

    /// The six bounding planes of what [`ViewParams`] accepts, for tests of whole boxes.
    pub fn frustum(&self) -> Frustum {
        let row = |r: usize| self.rows[r].map(|v| v as f64);
        let comb =
            |a: [f64; 4], s: f64, b: [f64; 4]| -> [f64; 4] { std::array::from_fn(|k| a[k] + s * b[k]) };
        let (r0, r1, r2) = (row(0), row(1), row(2));
        let scaled = |s: f64, r: [f64; 4]| r.map(|v| s * v);
        Frustum {
            w: r2,
            planes: [
                r0,
                r1,
                comb(scaled(self.width as f64, r2), -1.0, r0),
                comb(scaled(self.height as f64, r2), -1.0, r1),
                comb(r2, -self.near as f64, [0.0, 0.0, 0.0, 1.0]),
                comb([0.0, 0.0, 0.0, self.far as f64], -1.0, r2),
            ],
        }
    }
}

/// The planes `a·p + d ≥ 0` a drawn point satisfies: `uh ≥ 0`, `vh ≥ 0`, `uh ≤ width·w`,
/// `vh ≤ height·w`, `w ≥ near`, `w ≤ far` (in the projection rows' units, see [`ViewParams`]).
#[derive(Debug, Clone, Copy)]
pub struct Frustum {
    w: [f64; 4],
    planes: [[f64; 4]; 6],
}

impl Frustum {
    /// Every plane, as a [`Frustum::cuts`] mask.
    pub const ALL: u8 = 0b11_1111;

    /// Which of the planes in `planes` (bit i for plane i) cut the box `b`, or `None` when it lies
    /// wholly outside one of them (then the splat draws none of its points). The box is taken
    /// as its centre and half extents (f64, exact from the f32 bounds). The margin is
    /// [`ViewParams::may_see`]'s, `1e-3 (1 + |w|)`, far above the f32 rounding of a point's
    /// projection, so `None` never drops a point the splat would draw.
    pub fn cuts(&self, b: &Aabb, planes: u8) -> Option<u8> {
        let c: [f64; 3] = std::array::from_fn(|k| 0.5 * (b.min[k] as f64 + b.max[k] as f64));
        let e: [f64; 3] = std::array::from_fn(|k| 0.5 * (b.max[k] as f64 - b.min[k] as f64));
        let at = |a: &[f64; 4]| a[0] * c[0] + a[1] * c[1] + a[2] * c[2] + a[3];
        let reach = |a: &[f64; 4]| a[0].abs() * e[0] + a[1].abs() * e[1] + a[2].abs() * e[2];
        let margin = 1e-3 * (1.0 + at(&self.w).abs() + reach(&self.w));
        let mut cut = 0;
        for (i, a) in self.planes.iter().enumerate() {
            if planes & 1 << i == 0 {
                continue;
            }
            let (v, r) = (at(a), reach(a));
            if v + r < -margin {
                return None;
            }
            if v - r <= margin {
                cut |= 1 << i;
            }
        }
        Some(cut)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera at the origin looking along +z: f = 100 px, a 164×132 z-buffer, depth 1..300.
    fn params() -> ViewParams {
        ViewParams {
            rows: [
                [100.0, 0.0, 82.0, 0.0],
                [0.0, 100.0, 66.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
            ],
            near: 1.0,
            far: 300.0,
            width: 164.0,
            height: 132.0,
        }
    }

    fn cube(c: [f32; 3], half: f32) -> Aabb {
        Aabb {
            min: c.map(|v| v - half),
            max: c.map(|v| v + half),
        }
    }

    #[test]
    fn boxes_inside_outside_and_cut() {
        let f = params().frustum();
        assert_eq!(f.cuts(&cube([0.0, 0.0, 100.0], 1.0), Frustum::ALL), Some(0));
        // Behind the camera, beyond the far plane, left of the image (u < 0 at x < −82 at z 100).
        for c in [[0.0, 0.0, -50.0], [0.0, 0.0, 400.0], [-90.0, 0.0, 100.0]] {
            assert_eq!(f.cuts(&cube(c, 1.0), Frustum::ALL), None, "{c:?}");
        }
        // Across the left edge (plane 0: uh ≥ 0) and across the near plane (plane 4).
        assert_eq!(
            f.cuts(&cube([-82.0, 0.0, 100.0], 1.0), Frustum::ALL),
            Some(1 << 0)
        );
        assert_eq!(f.cuts(&cube([0.0, 0.0, 1.0], 0.01), Frustum::ALL), Some(1 << 4));
        // Only the planes asked about are tested.
        assert_eq!(f.cuts(&cube([-90.0, 0.0, 100.0], 1.0), 1 << 4), Some(0));
    }

    #[test]
    fn no_box_called_outside_holds_a_point_the_splat_draws() {
        // Points scattered across every plane of the frustum, each as a box of its own, accepted
        // or not by the splat's f32 arithmetic (`cpu::project_block`).
        let p = params();
        let f = p.frustum();
        let mut seed = 1u64;
        let mut uniform = |lo: f32, hi: f32| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            lo + (hi - lo) * ((seed >> 40) as f32 / (1u64 << 24) as f32)
        };
        let (mut outside, mut drawn) = (0, 0);
        for _ in 0..200_000 {
            let z = uniform(-2.0, 310.0);
            let q = [uniform(-1.0, 1.0) * z, uniform(-0.8, 0.8) * z, z];
            let [r0, r1, r2] = p.rows;
            let w = r2[0] * q[0] + r2[1] * q[1] + r2[2] * q[2] + r2[3];
            let u = (r0[0] * q[0] + r0[1] * q[1] + r0[2] * q[2] + r0[3]) / w;
            let v = (r1[0] * q[0] + r1[1] * q[1] + r1[2] * q[2] + r1[3]) / w;
            let accepted = w >= p.near && w <= p.far && u >= 0.0 && u < p.width && v >= 0.0 && v < p.height;
            let b = Aabb { min: q, max: q };
            if f.cuts(&b, Frustum::ALL).is_none() {
                outside += 1;
                assert!(!accepted, "{q:?} is drawn but its box is called outside");
            }
            drawn += accepted as usize;
        }
        assert!(
            outside > 50_000 && drawn > 50_000,
            "{outside} outside, {drawn} drawn"
        );
    }
}
