//! First-order Savitzky–Golay smoothing of raw expert trajectories (paper §III-B).
//!
//! With polyorder 1 the filter fits a straight line to each window by least squares. Interior
//! samples take the fitted line at the window centre (the window mean); the first and last
//! `window / 2` samples take the line fitted to the first/last full window, evaluated at their
//! own position, which is `scipy.signal.savgol_filter(x, window, 1, mode="interp")`.
//!
//! Samples are taken as equally spaced in time (the filter ignores timestamps, as scipy does);
//! the output keeps the input's timestamps.

use nalgebra::{Isometry3, Translation3, Vector3};

use super::AugmentError;
use super::so3::{exp_rotation, log_rotation};
use crate::pose::Pose;
use crate::trajectory::Trajectory;

/// Default window length (samples).
pub const DEFAULT_WINDOW: usize = 5;

/// Checks a window length: odd and at least 3.
fn validate_window(window: usize) -> Result<(), AugmentError> {
    if window < 3 || window.is_multiple_of(2) {
        return Err(AugmentError::BadWindow(window));
    }
    Ok(())
}

/// The window actually used for `len` samples: `window` itself when it fits, otherwise the
/// largest odd length ≤ `len` (scipy refuses such input; shrinking keeps short trajectories
/// usable). A result below 3 means the signal passes through unchanged.
pub fn effective_window(window: usize, len: usize) -> usize {
    if window <= len {
        window
    } else if len.is_multiple_of(2) {
        len.saturating_sub(1)
    } else {
        len
    }
}

/// For output sample `i` of `n`: the start of its fitting window of length `w` and the sample's
/// offset from that window's centre.
fn window_of(i: usize, n: usize, w: usize) -> (usize, f64) {
    let h = w / 2;
    let start = i.saturating_sub(h).min(n - w);
    (start, i as f64 - (start + h) as f64)
}

/// The least-squares line through `values` (at offsets −h..=h from the centre) evaluated at
/// offset `t`.
fn line_at(values: &[f64], t: f64) -> f64 {
    let w = values.len();
    let h = (w / 2) as f64;
    let mean = values.iter().sum::<f64>() / w as f64;
    if t == 0.0 {
        return mean;
    }
    let sxx = (w * (w * w - 1)) as f64 / 12.0;
    let sxy: f64 = values.iter().enumerate().map(|(k, v)| (k as f64 - h) * v).sum();
    mean + sxy / sxx * t
}

/// First-order Savitzky–Golay filter of a 1-D signal with edge handling `mode="interp"`.
///
/// `window` must be odd and ≥ 3; when it exceeds the signal it shrinks ([`effective_window`]),
/// and signals of fewer than 3 samples come back unchanged.
pub fn savgol_linear(x: &[f64], window: usize) -> Result<Vec<f64>, AugmentError> {
    validate_window(window)?;
    let n = x.len();
    let w = effective_window(window, n);
    if w < 3 {
        return Ok(x.to_vec());
    }
    Ok((0..n)
        .map(|i| {
            let (start, t) = window_of(i, n, w);
            line_at(&x[start..start + w], t)
        })
        .collect())
}

/// Smooths a pose sequence: positions per world axis, orientations in the tangent space of each
/// fitting window's centre rotation.
///
/// For output `i` with fitting window `start..start+w` and centre `c`, every rotation of the
/// window is expressed as the rotation vector `log(R_c⁻¹·R_k)` (shortest arc, so the sign of
/// each input quaternion is irrelevant), the three components are fitted like positions, and
/// the result maps back as `R_c·exp(r̂)`. A local reference keeps the log map far from its
/// singularity at π however much the whole trajectory turns; only a window must turn < π.
pub fn smooth_poses(poses: &[Pose], window: usize) -> Result<Vec<Pose>, AugmentError> {
    validate_window(window)?;
    let n = poses.len();
    let w = effective_window(window, n);
    if w < 3 {
        return Ok(poses.to_vec());
    }
    let mut columns = [vec![0.0; w], vec![0.0; w], vec![0.0; w]];
    let mut fit = |values: &dyn Fn(usize) -> Vector3<f64>, start: usize, t: f64| {
        for k in 0..w {
            let v = values(start + k);
            for (axis, col) in columns.iter_mut().enumerate() {
                col[k] = v[axis];
            }
        }
        Vector3::new(
            line_at(&columns[0], t),
            line_at(&columns[1], t),
            line_at(&columns[2], t),
        )
    };
    Ok((0..n)
        .map(|i| {
            let (start, t) = window_of(i, n, w);
            let position = fit(&|k| poses[k].translation.vector, start, t);
            let centre = poses[start + w / 2].rotation;
            let inv_centre = centre.inverse();
            let r = fit(&|k| log_rotation(&(inv_centre * poses[k].rotation)), start, t);
            Isometry3::from_parts(Translation3::from(position), centre * exp_rotation(&r))
        })
        .collect())
}

/// Smooths a raw trajectory ([`smooth_poses`]); timestamps are kept.
///
/// Needs at least 2 poses; a 2-pose trajectory comes back unchanged (no window fits).
pub fn smooth(raw: &Trajectory, window: usize) -> Result<Trajectory, AugmentError> {
    if raw.timestamps.len() != raw.poses.len() {
        return Err(AugmentError::LengthMismatch {
            poses: raw.poses.len(),
            timestamps: raw.timestamps.len(),
        });
    }
    if raw.len() < 2 {
        return Err(AugmentError::TooFewPoses {
            what: "smoothing",
            need: 2,
            got: raw.len(),
        });
    }
    Ok(Trajectory {
        timestamps: raw.timestamps.clone(),
        poses: smooth_poses(&raw.poses, window)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn lines_pass_through_and_noise_shrinks() {
        let line: Vec<f64> = (0..11).map(|i| 2.0 - 0.7 * i as f64).collect();
        for w in [3, 5, 7, 11, 13] {
            let s = savgol_linear(&line, w).unwrap();
            for (a, b) in s.iter().zip(&line) {
                assert!((a - b).abs() < 1e-12, "w={w}");
            }
        }
        let zigzag: Vec<f64> = (0..12).map(|i| if i % 2 == 0 { 1.0 } else { -1.0 }).collect();
        let s = savgol_linear(&zigzag, 5).unwrap();
        assert!(s[2..10].iter().all(|v| v.abs() <= 0.2 + 1e-12), "{s:?}");
    }

    #[test]
    fn windows_are_validated_and_shrunk() {
        for bad in [0, 1, 2, 4, 6] {
            assert_eq!(savgol_linear(&[1.0; 9], bad), Err(AugmentError::BadWindow(bad)));
        }
        assert_eq!(effective_window(5, 9), 5);
        assert_eq!(effective_window(9, 6), 5);
        assert_eq!(effective_window(9, 7), 7);
        assert_eq!(effective_window(5, 2), 1);
        let x = [0.0, 3.0, -1.0, 4.0];
        assert_eq!(savgol_linear(&x, 21).unwrap(), savgol_linear(&x, 3).unwrap());
        assert_eq!(savgol_linear(&[1.0, 5.0], 5).unwrap(), vec![1.0, 5.0]);
    }

    #[test]
    fn rotation_about_one_axis_filters_its_angle() {
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        let angles: Vec<f64> = (0..13)
            .map(|i| 0.05 * i as f64 + 0.01 * ((i * 7 % 5) as f64 - 2.0))
            .collect();
        let poses: Vec<Pose> = angles
            .iter()
            .map(|a| {
                Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_scaled_axis(axis * *a),
                )
            })
            .collect();
        let expected = savgol_linear(&angles, 5).unwrap();
        let smoothed = smooth_poses(&poses, 5).unwrap();
        for (p, a) in smoothed.iter().zip(expected) {
            let r = log_rotation(&p.rotation);
            assert!((r - axis * a).norm() < 1e-12, "{r:?} vs {a}");
        }
    }
}
