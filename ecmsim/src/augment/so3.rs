//! Rotation-vector maps that stay accurate for tiny angles (nalgebra's `angle()` goes through
//! `acos(w)`, which loses half the digits near the identity, exactly where smoothing and the
//! resampling bisection work).

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::pose::Pose;

/// The rotation vector (axis · angle, angle in [0, π]) of a rotation: the log map on the
/// shortest arc, so `q` and `−q` give the same vector.
pub fn log_rotation(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    // The shortest arc is the hemisphere w ≥ 0; this is what makes sign flips irrelevant.
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n = v.norm();
    if n == 0.0 {
        return Vector3::zeros();
    }
    v * (2.0 * n.atan2(w) / n)
}

/// The rotation of a rotation vector (exp map), the inverse of [`log_rotation`] for angles < π.
pub fn exp_rotation(r: &Vector3<f64>) -> UnitQuaternion<f64> {
    let theta = r.norm();
    if theta == 0.0 {
        return UnitQuaternion::identity();
    }
    let half = 0.5 * theta;
    let v = r * (half.sin() / theta);
    UnitQuaternion::new_normalize(Quaternion::new(half.cos(), v.x, v.y, v.z))
}

/// Geodesic angle between two rotations (rad, in [0, π]), accurate near zero.
pub fn rotation_angle(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let q = (a.inverse() * b).into_inner();
    2.0 * q.imag().norm().atan2(q.w.abs())
}

/// The pose a fraction `s` of the way from `a` to `b`: linear in position, geodesic in
/// orientation. The same path as [`crate::pose::interpolate`]'s slerp, but through
/// [`log_rotation`]/[`exp_rotation`], so it stays a unit quaternion for nearly equal rotations.
pub fn interpolate_pose(a: &Pose, b: &Pose, s: f64) -> Pose {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a.rotation * exp_rotation(&(log_rotation(&(a.rotation.inverse() * b.rotation)) * s));
    Isometry3::from_parts(Translation3::from(t), r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_exp_round_trip_and_ignore_sign() {
        for r in [
            Vector3::new(0.3, -0.2, 0.1),
            Vector3::new(1e-12, 0.0, -2e-12),
            Vector3::new(0.0, 3.0, 0.0),
        ] {
            let q = exp_rotation(&r);
            assert!((log_rotation(&q) - r).norm() < 1e-12, "{r:?}");
            let flipped = UnitQuaternion::new_unchecked(-q.into_inner());
            assert_eq!(log_rotation(&flipped), log_rotation(&q));
            assert!((rotation_angle(&UnitQuaternion::identity(), &q) - r.norm()).abs() < 1e-12);
        }
        assert_eq!(log_rotation(&UnitQuaternion::identity()), Vector3::zeros());
    }

    #[test]
    fn interpolation_matches_slerp() {
        let a = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        );
        let b = Isometry3::from_parts(
            Translation3::new(-1.0, 0.0, 5.0),
            UnitQuaternion::from_euler_angles(-0.2, 0.4, 0.1),
        );
        for s in [0.0, 0.25, 0.5, 1.0] {
            let (ours, slerp) = (interpolate_pose(&a, &b, s), crate::pose::interpolate(&a, &b, s));
            assert!((ours.translation.vector - slerp.translation.vector).norm() < 1e-12);
            assert!(rotation_angle(&ours.rotation, &slerp.rotation) < 1e-12);
        }
        let tiny = Isometry3::from_parts(
            a.translation,
            a.rotation * exp_rotation(&Vector3::new(1e-9, 0.0, 0.0)),
        );
        let mid = interpolate_pose(&a, &tiny, 0.5);
        assert!((mid.rotation.into_inner().norm() - 1.0).abs() < 1e-15);
    }
}
