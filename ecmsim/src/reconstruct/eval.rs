//! How good a reconstruction is, against the ground truth of a rendered clip: trajectory error
//! (ATE after a rigid alignment, as evo's `ape --align`; RPE frame to frame) and cloud-to-cloud
//! (chamfer) distance.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::pose::Pose;

/// Trajectory errors.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TrajectoryError {
    /// Absolute trajectory error of the positions after the best rigid alignment, RMS (mm).
    pub ate_rmse_mm: f64,
    /// Its largest value (mm).
    pub ate_max_mm: f64,
    /// Relative pose error between consecutive frames, translation, RMS (mm).
    pub rpe_rmse_mm: f64,
    /// Relative pose error between consecutive frames, rotation, RMS (°).
    pub rpe_rmse_deg: f64,
}

/// The rigid motion that best maps `from` onto `to` in the least-squares sense (Horn / Umeyama
/// without scale).
pub fn rigid_alignment(from: &[Vector3<f64>], to: &[Vector3<f64>]) -> Pose {
    let n = from.len().max(1) as f64;
    let (ca, cb) = (
        from.iter().sum::<Vector3<f64>>() / n,
        to.iter().sum::<Vector3<f64>>() / n,
    );
    let mut cov = Matrix3::zeros();
    for (a, b) in from.iter().zip(to) {
        cov += (b - cb) * (a - ca).transpose();
    }
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u.expect("u"), svd.v_t.expect("v_t"));
    let mut s = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let r = Rotation3::from_matrix_unchecked(u * s * v_t);
    let t = cb - r * ca;
    Pose::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&r))
}

/// ATE and RPE of `estimate` against `truth` (same length, same frames).
pub fn trajectory_error(estimate: &[Pose], truth: &[Pose]) -> TrajectoryError {
    assert_eq!(estimate.len(), truth.len(), "one estimate per true pose");
    let pe: Vec<Vector3<f64>> = estimate.iter().map(|p| p.translation.vector).collect();
    let pt: Vec<Vector3<f64>> = truth.iter().map(|p| p.translation.vector).collect();
    let align = rigid_alignment(&pe, &pt);
    let errs: Vec<f64> = pe
        .iter()
        .zip(&pt)
        .map(|(e, t)| ((align * Point3::from(*e)).coords - t).norm())
        .collect();
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let (mut dt, mut dr) = (Vec::new(), Vec::new());
    for i in 1..estimate.len() {
        let rel_e = estimate[i - 1].inverse() * estimate[i];
        let rel_t = truth[i - 1].inverse() * truth[i];
        let d = rel_t.inverse() * rel_e;
        dt.push(d.translation.vector.norm());
        dr.push(d.rotation.angle().to_degrees());
    }
    TrajectoryError {
        ate_rmse_mm: rms(&errs),
        ate_max_mm: errs.iter().copied().fold(0.0, f64::max),
        rpe_rmse_mm: rms(&dt),
        rpe_rmse_deg: rms(&dr),
    }
}

/// `points` moved by `pose` (e.g. a reconstruction, whose world is its first camera, into the
/// world of a ground truth whose first pose is `pose`).
pub fn transformed(points: &[[f32; 3]], pose: &Pose) -> Vec<[f32; 3]> {
    points
        .iter()
        .map(|p| {
            let q = pose * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            [q.x as f32, q.y as f32, q.z as f32]
        })
        .collect()
}

/// Mean nearest-neighbour distances `(a → b, b → a)` (mm); the chamfer distance is their mean.
pub fn chamfer(a: &[[f32; 3]], b: &[[f32; 3]]) -> (f64, f64) {
    let one_way = |from: &[[f32; 3]], to: &[[f32; 3]]| {
        let coords: Vec<[f64; 3]> = to.iter().map(|p| p.map(f64::from)).collect();
        let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&coords);
        from.iter()
            .map(|p| {
                tree.nearest_one::<SquaredEuclidean>(&p.map(f64::from))
                    .distance
                    .sqrt()
            })
            .sum::<f64>()
            / from.len().max(1) as f64
    };
    (one_way(a, b), one_way(b, a))
}

/// The points of `cloud` (world, mm) that some frame saw: in front of its camera
/// (`world_from_camera` in `poses`), inside its image, and within `tol_mm` of its depth map
/// (`intrinsics`' size, mm, 0 = none) there. A reconstruction can only recover these, so the
/// chamfer distance from the truth is taken over them.
pub fn seen_points(
    cloud: &[[f32; 3]],
    poses: &[Pose],
    depth: &[Vec<f32>],
    k: &crate::camera::Intrinsics,
    tol_mm: f64,
) -> Vec<[f32; 3]> {
    let (w, h) = (k.width as i64, k.height as i64);
    let cameras: Vec<Pose> = poses.iter().map(Pose::inverse).collect();
    cloud
        .iter()
        .filter(|p| {
            let world = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            cameras.iter().zip(depth).any(|(c, d)| {
                let q = (c * world).coords;
                if q.z <= 0.0 {
                    return false;
                }
                let (u, v) = k.project(&q);
                let (x, y) = (u.round() as i64, v.round() as i64);
                if x < 0 || y < 0 || x >= w || y >= h {
                    return false;
                }
                let z = f64::from(d[(y * w + x) as usize]);
                z > 0.0 && (z - q.z).abs() <= tol_mm
            })
        })
        .copied()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rigidly_moved_path_has_no_ate_and_a_perturbed_one_has_its_rms() {
        let truth: Vec<Pose> = (0..20)
            .map(|i| {
                let s = i as f64;
                Pose::from_parts(
                    Translation3::new(s, (s / 3.0).sin() * 4.0, s * 0.5),
                    UnitQuaternion::from_euler_angles(0.0, 0.01 * s, 0.0),
                )
            })
            .collect();
        let motion = Pose::from_parts(
            Translation3::new(5.0, -2.0, 1.0),
            UnitQuaternion::from_euler_angles(0.3, 0.1, -0.2),
        );
        let moved: Vec<Pose> = truth.iter().map(|p| motion * p).collect();
        let e = trajectory_error(&moved, &truth);
        assert!(
            e.ate_rmse_mm < 1e-9 && e.rpe_rmse_mm < 1e-9 && e.rpe_rmse_deg < 1e-9,
            "{e:?}"
        );
        // ±0.5 mm along z alternately: RMS 0.5 (the alignment cannot remove an alternating error).
        let bumped: Vec<Pose> = truth
            .iter()
            .enumerate()
            .map(|(i, p)| {
                Pose::from_parts(
                    Translation3::new(0.0, 0.0, if i % 2 == 0 { 0.5 } else { -0.5 }),
                    UnitQuaternion::identity(),
                ) * p
            })
            .collect();
        let e = trajectory_error(&bumped, &truth);
        assert!((e.ate_rmse_mm - 0.5).abs() < 0.02, "{e:?}");
        assert!((e.rpe_rmse_mm - 1.0).abs() < 1e-9, "{e:?}");
    }

    #[test]
    fn chamfer_of_a_shifted_grid() {
        let a: Vec<[f32; 3]> = (0..100)
            .map(|i| [(i % 10) as f32, (i / 10) as f32, 0.0])
            .collect();
        let b: Vec<[f32; 3]> = a.iter().map(|p| [p[0], p[1], 0.25]).collect();
        let (ab, ba) = chamfer(&a, &b);
        assert!((ab - 0.25).abs() < 1e-6 && (ba - 0.25).abs() < 1e-6);
    }
}
