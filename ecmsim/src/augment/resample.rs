//! Equally spaced waypoints along a smoothed path (paper §III-B, eq. 1).
//!
//! The paper resamples "each of x, y, z, α, β, γ" at a fixed separation `d_fixed` but leaves
//! open how position and orientation share one parameter, and what a pure rotation does
//! (DESIGN.md §5). Here both are measured by one metric,
//! `D(a, b) = sqrt(‖p_a − p_b‖² + (ρ·∠(R_a, R_b))²)`, by default with `ρ = translation limit /
//! rotation limit` (1.5 mm ≙ 3°, ≈ 28.6 mm/rad): a step of one action's worth of translation and
//! one of rotation weigh the same, and a pure rotation of θ gets `ρ·θ / d_fixed` steps. With
//! `ρ = 0` the metric is the paper's position-only one; rotation-only stretches then become
//! single waypoint steps that [`expert_actions`](super::expert_actions) splits at the 3° limit.

use super::AugmentError;
use super::so3::{interpolate_pose, rotation_angle};
use crate::pose::{ActionLimits, Pose};

/// A last remainder shorter than this fraction of `d_fixed` is merged into the previous step
/// instead of becoming a step of its own, so no demonstration ends with a token step.
pub const MERGE_FRACTION: f64 = 0.5;

/// Bisection halvings per waypoint: far below f64 resolution of the segment parameter.
const BISECTION_STEPS: usize = 80;

/// The default ρ of the combined metric: millimetres counted per radian of rotation, the ratio
/// of the action limits.
pub fn rotation_scale_mm_per_rad(limits: &ActionLimits) -> f64 {
    limits.translation_mm / limits.rotation_rad
}

/// The combined distance `sqrt(‖Δp‖² + (ρ·Δθ)²)` between two poses (mm), Δθ geodesic.
pub fn combined_distance(a: &Pose, b: &Pose, rho_mm_per_rad: f64) -> f64 {
    let dp = (a.translation.vector - b.translation.vector).norm();
    let dr = rho_mm_per_rad * rotation_angle(&a.rotation, &b.rotation);
    dp.hypot(dr)
}

/// Waypoints `W_0..W_n` at separation `d_fixed_mm` in the combined metric with weight
/// `rho_mm_per_rad` along the polyline of `path` (linear in position, geodesic in orientation
/// between consecutive poses, i.e. [`crate::pose::interpolate`]'s path).
///
/// Rule (the paper's eq. 1, kept on the path): `W_0 = P_0`; `W_j` is the first point of the path
/// after `W_{j−1}` whose combined distance from `W_{j−1}` is exactly `d_fixed`, found by
/// bisection on the segment `P_{i*−1}P_{i*}` where `P_{i*}` is the first pose beyond
/// `d_fixed` (the paper moves straight towards `P_{i*}` instead, which cuts corners). The
/// distance to a fixed pose is convex along a segment, so that crossing is unique. When no pose
/// is left beyond `d_fixed`, the smoothed endpoint becomes the last waypoint: it replaces the
/// previous waypoint if the remainder is below [`MERGE_FRACTION`]·`d_fixed` (the last step
/// then lies in (d/2, 3d/2)), and is appended otherwise (last step in [d/2, d]). Only a path
/// that never gets d/2 away from its start has a shorter last step, and one whose endpoint
/// equals its start yields the single waypoint `P_0`.
///
/// Errors: fewer than 2 poses; `d_fixed_mm` not in (0, `limits.translation_mm`]; a negative or
/// non-finite `rho_mm_per_rad`.
pub fn resample(
    path: &[Pose],
    d_fixed_mm: f64,
    rho_mm_per_rad: f64,
    limits: &ActionLimits,
) -> Result<Vec<Pose>, AugmentError> {
    super::validate_limits(limits)?;
    if !(rho_mm_per_rad.is_finite() && rho_mm_per_rad >= 0.0) {
        return Err(AugmentError::BadParameter {
            name: "rho_mm_per_rad",
            value: rho_mm_per_rad,
            expected: "finite and ≥ 0",
        });
    }
    if !(d_fixed_mm > 0.0 && d_fixed_mm <= limits.translation_mm) {
        return Err(AugmentError::BadSpacing {
            d_fixed_mm,
            limit_mm: limits.translation_mm,
        });
    }
    if path.len() < 2 {
        return Err(AugmentError::TooFewPoses {
            what: "resampling",
            need: 2,
            got: path.len(),
        });
    }
    let dist = |a: &Pose, b: &Pose| combined_distance(a, b, rho_mm_per_rad);
    let mut waypoints = vec![path[0]];
    // The last waypoint lies on segment `seg` (path[seg] → path[seg + 1]) at parameter `u0`.
    let (mut seg, mut u0) = (0usize, 0.0f64);
    loop {
        let from = *waypoints.last().expect("starts with P_0");
        let Some(beyond) = (seg + 1..path.len()).find(|&i| dist(&from, &path[i]) > d_fixed_mm) else {
            break;
        };
        let (a, b) = (&path[beyond - 1], &path[beyond]);
        let (mut lo, mut hi) = (if beyond - 1 == seg { u0 } else { 0.0 }, 1.0);
        for _ in 0..BISECTION_STEPS {
            let mid = 0.5 * (lo + hi);
            if dist(&from, &interpolate_pose(a, b, mid)) > d_fixed_mm {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        let u = 0.5 * (lo + hi);
        waypoints.push(interpolate_pose(a, b, u));
        (seg, u0) = (beyond - 1, u);
    }
    let end = *path.last().expect("at least 2 poses");
    let last = *waypoints.last().expect("starts with P_0");
    let remainder = dist(&last, &end);
    if waypoints.len() > 1 && remainder < MERGE_FRACTION * d_fixed_mm {
        *waypoints.last_mut().expect("more than one") = end;
    } else if last != end {
        // Also when the remainder is 0 only because ρ = 0 ignores a final rotation.
        waypoints.push(end);
    }
    Ok(waypoints)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

    fn at(x: f64, angle: f64) -> Pose {
        Isometry3::from_parts(
            Translation3::new(x, 0.0, 0.0),
            UnitQuaternion::from_scaled_axis(Vector3::z() * angle),
        )
    }

    fn steps(w: &[Pose], rho: f64) -> Vec<f64> {
        w.windows(2)
            .map(|p| combined_distance(&p[0], &p[1], rho))
            .collect()
    }

    #[test]
    fn straight_line_merges_or_appends_the_remainder() {
        let lim = ActionLimits::default();
        let rho = rotation_scale_mm_per_rad(&lim);
        let line = |len: f64| [at(0.0, 0.0), at(0.4 * len, 0.0), at(len, 0.0)];
        let merged = steps(&resample(&line(5.3), 1.0, rho, &lim).unwrap(), rho);
        assert_eq!(merged.len(), 5);
        assert!(merged[..4].iter().all(|s| (s - 1.0).abs() < 1e-9), "{merged:?}");
        assert!((merged[4] - 1.3).abs() < 1e-9, "{merged:?}");
        let appended = steps(&resample(&line(5.6), 1.0, rho, &lim).unwrap(), rho);
        assert_eq!(appended.len(), 6);
        assert!((appended[5] - 0.6).abs() < 1e-9, "{appended:?}");
        // A path shorter than d/2 still reaches its end in one step.
        assert_eq!(resample(&line(0.2), 1.0, rho, &lim).unwrap().len(), 2);
        assert_eq!(
            resample(&[at(1.0, 0.1), at(1.0, 0.1)], 1.0, rho, &lim)
                .unwrap()
                .len(),
            1
        );
    }

    #[test]
    fn rotation_counts_by_the_limits_ratio() {
        let lim = ActionLimits::default();
        // 30° about z is ten rotation limits: 15 combined mm, 15 steps of 1 mm (2° each).
        let rho = rotation_scale_mm_per_rad(&lim);
        let turn = [at(0.0, 0.0), at(0.0, 30f64.to_radians())];
        let w = resample(&turn, 1.0, rho, &lim).unwrap();
        assert_eq!(w.len(), 16);
        let second = rotation_angle(&w[0].rotation, &w[1].rotation);
        assert!((second - 2f64.to_radians()).abs() < 1e-12);
        // Position-only: the turn is one waypoint step, still ending at the end.
        assert_eq!(resample(&turn, 1.0, 0.0, &lim).unwrap(), turn.to_vec());
    }

    #[test]
    fn spacing_is_validated() {
        let lim = ActionLimits::default();
        let p = [at(0.0, 0.0), at(3.0, 0.0)];
        for bad in [0.0, -1.0, 1.5000001, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                resample(&p, bad, 1.0, &lim),
                Err(AugmentError::BadSpacing { .. })
            ));
        }
        assert!(resample(&p, 1.5, 1.0, &lim).is_ok());
        assert!(matches!(
            resample(&p, 1.0, -1.0, &lim),
            Err(AugmentError::BadParameter { .. })
        ));
        assert!(matches!(
            resample(&p[..1], 1.0, 1.0, &lim),
            Err(AugmentError::TooFewPoses { got: 1, .. })
        ));
    }
}
