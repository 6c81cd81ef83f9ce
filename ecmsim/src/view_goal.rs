//! The benchmark's goal rule, computed from one RGB-D view and the intrinsics alone.
//!
//! The expert's final view of every v2 scene is the fixed point of [`estimate_goal`]: rendered at
//! [`RULE_WIDTH`]×[`RULE_HEIGHT`] from the goal, the estimate is the identity. Any view of the
//! same instruments and tissue therefore determines the goal, which is what lets an image-only
//! policy (the servo baseline, `agents-py/src/ecmsim_agents/servo.py`, the same steps in numpy)
//! reach it. The steps, in the camera frame (OpenCV, mm):
//!
//! 1. **Instrument pixels**: valid depth and chroma `max(rgb) − min(rgb) ≤` [`CHROMA_MAX`]
//!    (steel and black shafts are grey; tissue is red, pink or yellow). The 4-connected components
//!    with at least [`MIN_INSTRUMENT_PIXELS`] interior pixels (all four neighbours instrument
//!    pixels too); the two largest are the instruments.
//! 2. **Shaft direction** `u_k`: the principal axis of the back-projected points of the
//!    component's interior (the renderer's silhouette pixels carry a neighbour's depth),
//!    pointing towards the camera (the shaft rises from the tip to its port).
//! 3. **Tip** `t_k`: the mean of the component's points weighted by `exp(−s/λ)`, `s` the distance
//!    along `u_k` and `λ =` [`TIP_SCALE_MM`]: the jaw ends, without depending on any single
//!    extreme pixel. The aim `a` is the mean of the tips.
//! 4. **Tissue normal** `n`: the weighted least-squares plane (smallest principal axis) of the
//!    tissue pixels (valid depth, chroma above [`CHROMA_MAX`]) with Gaussian weights of σ =
//!    [`PLANE_SIGMA_MM`] in their distance to `a`, cut at 2.5σ, facing the camera.
//! 5. **Goal**: optical axis `z = −n`; image down `y` = the projection of `Σ u_k` onto the image
//!    plane (instruments enter from the bottom edge, symmetric about the vertical: the
//!    baseball-diamond layout); `x = y × z`; the aim on the axis at [`WORKING_DISTANCE_MM`].

use nalgebra::{Isometry3, Matrix3, Rotation3, SymmetricEigen, Translation3, UnitQuaternion, Vector3};

use crate::camera::Intrinsics;
use crate::pose::{ActionLimits, Pose, motion_of, normalize_motion};

/// Width of the view the rule is defined on (px).
pub const RULE_WIDTH: u32 = 160;
/// Height of the view the rule is defined on (px).
pub const RULE_HEIGHT: u32 = 128;
/// Largest chroma (`max − min` of RGB) of an instrument pixel.
pub const CHROMA_MAX: u8 = 16;
/// Fewest interior pixels of a connected instrument region that counts as an instrument.
pub const MIN_INSTRUMENT_PIXELS: usize = 30;
/// Length scale of the tip's distal weighting (mm).
pub const TIP_SCALE_MM: f64 = 1.5;
/// Width of the tissue patch around the aim whose plane fixes the optical axis (mm, Gaussian σ).
pub const PLANE_SIGMA_MM: f64 = 10.0;
/// Tissue points farther than this from the aim are left out of the plane fit (mm).
pub const PLANE_RADIUS_MM: f64 = 2.5 * PLANE_SIGMA_MM;
/// Fewest tissue points for a plane fit.
pub const MIN_PLANE_POINTS: usize = 100;
/// Distance from the camera to the aim (the tips' mean) along the optical axis (mm).
pub const WORKING_DISTANCE_MM: f64 = 45.0;
/// Shortest projection of `Σ u_k` on the image plane that still fixes the horizon.
const MIN_HORIZON_NORM: f64 = 0.2;

/// What the rule found in a view.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalEstimate {
    /// The goal camera in the frame of the camera that took the view.
    pub camera_from_goal: Pose,
    /// Instrument tips (camera frame, mm), largest instrument first.
    pub tips: Vec<Vector3<f64>>,
    /// Shaft directions towards the ports (camera frame, unit).
    pub shafts: Vec<Vector3<f64>>,
    /// Tissue normal facing the camera (camera frame, unit).
    pub normal: Vector3<f64>,
    /// Pixels of each instrument.
    pub instrument_pixels: Vec<usize>,
    /// Tissue points in the plane fit.
    pub plane_points: usize,
}

/// Why a view does not determine the goal.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GoalError {
    /// The image buffers do not match the intrinsics' size.
    #[error(
        "image buffers hold {rgb} RGB bytes and {depth} depths, {width}x{height} needs {expected} pixels"
    )]
    BadSize {
        /// RGB bytes given.
        rgb: usize,
        /// Depth values given.
        depth: usize,
        /// Width (px).
        width: u32,
        /// Height (px).
        height: u32,
        /// width × height.
        expected: usize,
    },
    /// No instrument region is large enough.
    #[error("no instrument in view")]
    NoInstrument,
    /// Too few tissue points around the aim.
    #[error("only {found} tissue points within {PLANE_RADIUS_MM} mm of the tips (need {MIN_PLANE_POINTS})")]
    NoTissue {
        /// Points found.
        found: usize,
    },
    /// The shafts point along the optical axis or cancel out.
    #[error("the shafts do not fix the horizon (|Σu| on the image plane = {0:.3})")]
    NoHorizon(f64),
}

/// Applies the rule to one view: `rgb` is H×W×3, `depth` H×W (mm, 0 = empty), `k` the
/// intrinsics at that size.
pub fn estimate_goal(rgb: &[u8], depth: &[f32], k: &Intrinsics) -> Result<GoalEstimate, GoalError> {
    let (w, h) = (k.width as usize, k.height as usize);
    if rgb.len() != 3 * w * h || depth.len() != w * h {
        return Err(GoalError::BadSize {
            rgb: rgb.len(),
            depth: depth.len(),
            width: k.width,
            height: k.height,
            expected: w * h,
        });
    }
    let point = |i: usize| {
        let z = depth[i] as f64;
        let (u, v) = ((i % w) as f64, (i / w) as f64);
        Vector3::new((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z)
    };
    let chroma = |i: usize| {
        let c = &rgb[3 * i..3 * i + 3];
        c.iter().max().unwrap() - c.iter().min().unwrap()
    };
    let grey: Vec<bool> = (0..w * h)
        .map(|i| depth[i] > 0.0 && chroma(i) <= CHROMA_MAX)
        .collect();
    // The renderer grows silhouettes by a pixel whose depth belongs to its neighbour: the
    // interior (all four neighbours grey) places points without that error.
    let is_interior = |i: usize| {
        let (x, y) = (i % w, i / w);
        x > 0 && y > 0 && x + 1 < w && y + 1 < h && grey[i - 1] && grey[i + 1] && grey[i - w] && grey[i + w]
    };
    let mut regions = components(&grey, w, h);
    regions.retain(|r| r.iter().filter(|&&i| is_interior(i)).count() >= MIN_INSTRUMENT_PIXELS);
    // Largest first; equal sizes by first pixel, so the order never depends on anything else.
    regions.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    regions.truncate(2);
    if regions.is_empty() {
        return Err(GoalError::NoInstrument);
    }

    let (mut tips, mut shafts) = (Vec::new(), Vec::new());
    for region in &regions {
        let pts: Vec<Vector3<f64>> = region
            .iter()
            .copied()
            .filter(|&i| is_interior(i))
            .map(point)
            .collect();
        let (_, axes) = principal_axes(&pts, None);
        let mut u = axes.column(2).into_owned();
        if u.z > 0.0 {
            u = -u;
        }
        // Weights relative to the most distal point, for range only: normalized weights do not
        // depend on that reference.
        let s_min = pts.iter().map(|p| p.dot(&u)).fold(f64::INFINITY, f64::min);
        let weights: Vec<f64> = pts
            .iter()
            .map(|p| (-(p.dot(&u) - s_min) / TIP_SCALE_MM).exp())
            .collect();
        tips.push(weighted_mean(&pts, &weights));
        shafts.push(u);
    }
    let aim = tips.iter().sum::<Vector3<f64>>() / tips.len() as f64;

    let tissue: Vec<Vector3<f64>> = (0..w * h)
        .filter(|&i| depth[i] > 0.0 && chroma(i) > CHROMA_MAX)
        .map(point)
        .filter(|p| (p - aim).norm() <= PLANE_RADIUS_MM)
        .collect();
    if tissue.len() < MIN_PLANE_POINTS {
        return Err(GoalError::NoTissue { found: tissue.len() });
    }
    let weights: Vec<f64> = tissue
        .iter()
        .map(|p| (-(p - aim).norm_squared() / (2.0 * PLANE_SIGMA_MM * PLANE_SIGMA_MM)).exp())
        .collect();
    let (_, axes) = principal_axes(&tissue, Some(&weights));
    let mut normal = axes.column(0).into_owned();
    if normal.z > 0.0 {
        normal = -normal;
    }

    let z = -normal;
    let sum: Vector3<f64> = shafts.iter().sum();
    let down = sum - z * sum.dot(&z);
    if down.norm() < MIN_HORIZON_NORM {
        return Err(GoalError::NoHorizon(down.norm()));
    }
    let y = down.normalize();
    let x = y.cross(&z);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let camera_from_goal = Isometry3::from_parts(
        Translation3::from(aim - z * WORKING_DISTANCE_MM),
        UnitQuaternion::from_rotation_matrix(&rotation),
    );
    Ok(GoalEstimate {
        camera_from_goal,
        tips,
        shafts,
        normal,
        instrument_pixels: regions.iter().map(Vec::len).collect(),
        plane_points: tissue.len(),
    })
}

/// 4-connected components of the set pixels, each as its pixel indices in scan order.
fn components(mask: &[bool], w: usize, h: usize) -> Vec<Vec<usize>> {
    let mut seen = vec![false; mask.len()];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..mask.len() {
        if !mask[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let mut region = Vec::new();
        while let Some(i) = stack.pop() {
            region.push(i);
            let (x, y) = (i % w, i / w);
            let mut visit = |j: usize| {
                if mask[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        region.sort_unstable();
        out.push(region);
    }
    out
}

/// The weighted mean of the points.
fn weighted_mean(pts: &[Vector3<f64>], weights: &[f64]) -> Vector3<f64> {
    let total: f64 = weights.iter().sum();
    pts.iter().zip(weights).map(|(p, w)| p * *w).sum::<Vector3<f64>>() / total
}

/// Eigenvalues (ascending) and eigenvectors (columns, same order) of the points' covariance,
/// weighted when `weights` is given.
fn principal_axes(pts: &[Vector3<f64>], weights: Option<&[f64]>) -> (Vector3<f64>, Matrix3<f64>) {
    let ones = vec![1.0; pts.len()];
    let weights = weights.unwrap_or(&ones);
    let mean = weighted_mean(pts, weights);
    let cov = pts
        .iter()
        .zip(weights)
        .map(|(p, w)| (p - mean) * (p - mean).transpose() * *w)
        .sum::<Matrix3<f64>>()
        / weights.iter().sum::<f64>();
    let eig = SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let values = Vector3::from_fn(|i, _| eig.eigenvalues[order[i]]);
    let vectors = Matrix3::from_columns(&order.map(|i| eig.eigenvectors.column(i).into_owned()));
    (values, vectors)
}

/// The image-only servo's action for a view: the normalized action towards the rule's goal,
/// scaled down as a whole (a straight step along the same motion) until every component is
/// within [-1, 1]. Where the view does not determine the goal it backs off along the optical
/// axis to see more.
pub fn servo_action(view: Result<&GoalEstimate, &GoalError>, limits: &ActionLimits) -> [f64; 6] {
    let Ok(e) = view else {
        return [0.0, 0.0, -1.0, 0.0, 0.0, 0.0];
    };
    let full = &e.camera_from_goal;
    let action = |s: f64| {
        let partial = Isometry3::from_parts(
            Translation3::from(full.translation.vector * s),
            UnitQuaternion::from_scaled_axis(full.rotation.scaled_axis() * s),
        );
        normalize_motion(&motion_of(&partial), limits)
    };
    let largest = action(1.0).iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let a = if largest <= 1.0 {
        action(1.0)
    } else {
        action(1.0 / largest)
    };
    a.map(|v| v.clamp(-1.0, 1.0))
}

/// A view's correction to the goal, as (translation mm, rotation rad): how far the rule's goal
/// is from the camera that took the view.
pub fn correction(estimate: &GoalEstimate) -> (f64, f64) {
    let c = &estimate.camera_from_goal;
    (c.translation.vector.norm(), c.rotation.angle())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn components_are_four_connected() {
        // Two diagonal pixels are separate regions; a horizontal pair is one.
        #[rustfmt::skip]
        let mask = [
            true, false, false,
            false, true, true,
            false, false, false,
        ];
        let c = components(&mask, 3, 3);
        assert_eq!(c, vec![vec![0], vec![4, 5]]);
    }

    #[test]
    fn principal_axes_of_a_line_and_a_plane() {
        let line: Vec<_> = (0..10)
            .map(|i| Vector3::new(i as f64, 0.1 * (i % 2) as f64, 0.0))
            .collect();
        let (_, axes) = principal_axes(&line, None);
        assert!(axes.column(2).x.abs() > 0.99);
        let plane: Vec<_> = (0..100)
            .map(|i| Vector3::new((i % 10) as f64, (i / 10) as f64, 5.0))
            .collect();
        let (values, axes) = principal_axes(&plane, None);
        assert!(values[0].abs() < 1e-12);
        assert!(axes.column(0).z.abs() > 0.999);
    }

    #[test]
    fn bad_sizes_and_empty_views_are_typed_errors() {
        let k = Intrinsics {
            fx: 10.0,
            fy: 10.0,
            cx: 1.5,
            cy: 1.5,
            width: 4,
            height: 4,
        };
        assert!(matches!(
            estimate_goal(&[0; 3], &[0.0; 16], &k),
            Err(GoalError::BadSize { .. })
        ));
        assert_eq!(
            estimate_goal(&[0; 48], &[0.0; 16], &k),
            Err(GoalError::NoInstrument)
        );
    }
}
