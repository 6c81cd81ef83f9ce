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
}
