//! Camera pose maths shared by every part (DESIGN.md §2).
//!
//! Poses are `world_from_camera` isometries in millimetres, camera frame OpenCV (+x right, +y down,
//! +z forward). An action is six numbers in [-1, 1]: a translation and the Euler angles (α, β, γ) of
//! `R = Rz(γ)·Ry(β)·Rx(α)`, both in the *current* camera frame, scaled by [`ActionLimits`].

use nalgebra::{Isometry3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A camera pose: the transform taking camera coordinates to world coordinates (mm).
pub type Pose = Isometry3<f64>;

/// Largest step one action may take; the paper's limits are ±1.5 mm and ±3°.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ActionLimits {
    /// Translation limit per axis (mm).
    pub translation_mm: f64,
    /// Rotation limit per Euler angle (radians).
    pub rotation_rad: f64,
}

impl Default for ActionLimits {
    fn default() -> Self {
        Self {
            translation_mm: 1.5,
            rotation_rad: 3f64.to_radians(),
        }
    }
}

/// The relative motion `camera_from_next` encoded by a normalized 6-D action.
pub fn camera_from_next(action: &[f64; 6], limits: &ActionLimits) -> Pose {
    let t = Vector3::new(action[0], action[1], action[2]) * limits.translation_mm;
    let (a, b, g) = (
        action[3] * limits.rotation_rad,
        action[4] * limits.rotation_rad,
        action[5] * limits.rotation_rad,
    );
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_euler_angles(a, b, g)),
    )
}

/// Applies a normalized action: `world_from_camera ← world_from_camera · camera_from_next`.
pub fn apply_action(world_from_camera: &Pose, action: &[f64; 6], limits: &ActionLimits) -> Pose {
    world_from_camera * camera_from_next(action, limits)
}

/// The unnormalized 6-D motion (mm, rad) of a relative transform: translation and Euler angles.
pub fn motion_of(camera_from_next: &Pose) -> [f64; 6] {
    let t = camera_from_next.translation.vector;
    let (a, b, g) = camera_from_next.rotation.euler_angles();
    [t.x, t.y, t.z, a, b, g]
}

/// The normalized action that moves `from` to `to` in one step (may exceed [-1, 1]; see
/// [`split_motion`]).
pub fn action_between(from: &Pose, to: &Pose, limits: &ActionLimits) -> [f64; 6] {
    let m = motion_of(&(from.inverse() * to));
    normalize_motion(&m, limits)
}

/// Divides an unnormalized motion by the limits.
pub fn normalize_motion(m: &[f64; 6], limits: &ActionLimits) -> [f64; 6] {
    let mut a = *m;
    for (i, v) in a.iter_mut().enumerate() {
        *v /= if i < 3 {
            limits.translation_mm
        } else {
            limits.rotation_rad
        };
    }
    a
}

/// Splits the relative motion `from → to` into the fewest equal steps whose normalized actions all
/// lie in [-1, 1] (up to 1e-9; a step over a limit is split, DESIGN.md §2). The steps are
/// interpolated linearly in translation and by slerp in rotation, in the `from` frame, so
/// replaying them with [`apply_action`] reproduces `to`.
///
/// Each step's translation is expressed in the rotated frame it starts from, so a component can
/// exceed what the whole motion suggests; the count then grows until every step fits.
pub fn split_motion(from: &Pose, to: &Pose, limits: &ActionLimits) -> Vec<[f64; 6]> {
    let rel = from.inverse() * to;
    let largest = action_between(from, to, limits)
        .iter()
        .fold(0.0f64, |acc, v| acc.max(v.abs()));
    let mut n = (largest - 1e-9).ceil().max(1.0) as usize;
    loop {
        let mut steps = Vec::with_capacity(n);
        let mut prev = Pose::identity();
        for k in 1..=n {
            let next = interpolate(&Pose::identity(), &rel, k as f64 / n as f64);
            steps.push(action_between(&prev, &next, limits));
            prev = next;
        }
        if steps.iter().all(|s| s.iter().all(|v| v.abs() <= 1.0 + 1e-9)) {
            return steps;
        }
        n += 1;
    }
}

/// Interpolates between two poses: linear in position, slerp in orientation.
pub fn interpolate(a: &Pose, b: &Pose, s: f64) -> Pose {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a.rotation.slerp(&b.rotation, s);
    Isometry3::from_parts(Translation3::from(t), r)
}

/// Position error Δp = ‖p − p*‖₂ (mm).
pub fn position_error(a: &Pose, b: &Pose) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
}

/// Geodesic rotation error Δr = arccos((tr(Rᵀ R*) − 1) / 2) in radians, in [0, π].
pub fn rotation_error(a: &Pose, b: &Pose) -> f64 {
    let r = a.rotation.to_rotation_matrix().matrix().transpose() * b.rotation.to_rotation_matrix().matrix();
    ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// Builds a pose from a TUM row's translation and quaternion (qx, qy, qz, qw).
///
/// Returns `None` when the quaternion's norm is further than `tol` from 1 (a corrupt row) or not
/// finite; a nearly unit quaternion is renormalized.
pub fn pose_from_tum(t: [f64; 3], q_xyzw: [f64; 4], tol: f64) -> Option<Pose> {
    let q = Quaternion::new(q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]);
    let norm = q.norm();
    if !norm.is_finite() || (norm - 1.0).abs() > tol || t.iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// The TUM translation and quaternion (qx, qy, qz, qw) of a pose, with qw ≥ 0.
pub fn pose_to_tum(pose: &Pose) -> ([f64; 3], [f64; 4]) {
    let t = pose.translation.vector;
    let mut q = *pose.rotation.quaternion();
    if q.w < 0.0 {
        q = -q;
    }
    ([t.x, t.y, t.z], [q.i, q.j, q.k, q.w])
}

/// A camera at `eye` whose optical axis (+z) points at `target`, with image "up" (−y) as close to
/// `up` as possible. Used by the scene generator and tests.
pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Pose {
    let z = (target - eye).normalize();
    let x = z.cross(up);
    let x = if x.norm() < 1e-9 {
        z.cross(&Vector3::x()).normalize()
    } else {
        x.normalize()
    };
    let y = z.cross(&x);
    let m = nalgebra::Matrix3::from_columns(&[x, y, z]);
    Isometry3::from_parts(
        Translation3::from(*eye),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(t: [f64; 3], rpy: [f64; 3]) -> Pose {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
        )
    }

    #[test]
    fn action_moves_in_camera_frame() {
        // A camera looking down world −z (x right = world +x, y down = world −y).
        let p = look_at(&Vector3::new(0.0, 0.0, 50.0), &Vector3::zeros(), &Vector3::y());
        let lim = ActionLimits::default();
        let next = apply_action(&p, &[0.0, 0.0, 1.0, 0.0, 0.0, 0.0], &lim);
        // Forward (+z camera) is world −z: 1.5 mm closer to the origin.
        assert!((next.translation.vector - Vector3::new(0.0, 0.0, 48.5)).norm() < 1e-12);
        let right = apply_action(&p, &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0], &lim);
        assert!((right.translation.vector - Vector3::new(1.5, 0.0, 50.0)).norm() < 1e-12);
    }

    #[test]
    fn euler_convention_is_rz_ry_rx() {
        let (a, b, g) = (0.02, -0.03, 0.04);
        let r = Rotation3::from_euler_angles(a, b, g);
        let manual = Rotation3::from_axis_angle(&Vector3::z_axis(), g)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), b)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), a);
        assert!((r.matrix() - manual.matrix()).norm() < 1e-12);
    }

    #[test]
    fn action_between_round_trips() {
        let lim = ActionLimits::default();
        let a = pose([1.0, 2.0, 3.0], [0.1, 0.2, -0.3]);
        let act = [0.3, -0.7, 0.9, 0.5, -0.2, 0.8];
        let b = apply_action(&a, &act, &lim);
        let back = action_between(&a, &b, &lim);
        for (x, y) in act.iter().zip(back) {
            assert!((x - y).abs() < 1e-9, "{act:?} vs {back:?}");
        }
    }

    #[test]
    fn split_motion_respects_limits_and_reaches_target() {
        let lim = ActionLimits::default();
        let a = pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]);
        let b = pose([4.0, -1.0, 2.0], [0.2, 0.0, -0.1]);
        let steps = split_motion(&a, &b, &lim);
        assert!(steps.len() >= 4, "0.2 rad needs 4 steps of 3°");
        let mut p = a;
        for s in &steps {
            assert!(s.iter().all(|v| v.abs() <= 1.0 + 1e-9), "{s:?}");
            p = apply_action(&p, s, &lim);
        }
        assert!(position_error(&p, &b) < 1e-9);
        assert!(rotation_error(&p, &b) < 1e-9);
    }

    #[test]
    fn errors_are_geodesic() {
        let a = pose([0.0; 3], [0.0; 3]);
        let b = pose([3.0, 4.0, 0.0], [0.0, 0.0, 0.3]);
        assert!((position_error(&a, &b) - 5.0).abs() < 1e-12);
        assert!((rotation_error(&a, &b) - 0.3).abs() < 1e-9);
        assert!(rotation_error(&a, &a).abs() < 1e-7);
    }

    #[test]
    fn tum_round_trip_and_rejects_non_unit() {
        let p = pose([1.0, -2.0, 30.0], [0.5, -0.4, 2.5]);
        let (t, q) = pose_to_tum(&p);
        assert!(q[3] >= 0.0);
        let back = pose_from_tum(t, q, 1e-6).unwrap();
        assert!(position_error(&p, &back) < 1e-12 && rotation_error(&p, &back) < 1e-7);
        assert!(pose_from_tum([0.0; 3], [0.0, 0.0, 0.0, 2.0], 1e-3).is_none());
        assert!(pose_from_tum([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], 1e-3).is_none());
    }
}
