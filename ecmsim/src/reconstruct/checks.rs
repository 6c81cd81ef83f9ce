//! Which frames a reconstruction may trust: a depth map with too few measurements, one whose
//! depths are mostly out of range (a depth-scale mistake when it is the first), and an alignment
//! that ended far from what the clip's other frames give (ICP diverged, or the frame does not
//! show what the others do) are skipped rather than fused into the scene; so is a frame whose
//! images cannot be read (a corrupt PNG, another size, depth that is not 16-bit grey).

use std::fmt;
use std::path::PathBuf;

/// Thresholds of the checks; `ReconstructConfig` holds them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameChecks {
    /// A frame needs at least this fraction of its pixels with a depth in `[near, far]`.
    pub min_valid_fraction: f64,
    /// At least this fraction of a frame's measured (finite, non-zero) depths must lie in
    /// `[near, far]`; when the first measured frame fails it, the depth scale is wrong.
    pub min_in_range_fraction: f64,
    /// ICP must pair at least this fraction of the finest level's points.
    pub min_inlier_ratio: f64,
    /// The RMS residual of those pairs may not exceed this (mm): half the finest level's
    /// correspondence distance, where a misaligned frame's residuals spread out to.
    pub max_residual_mm: f64,
    /// Once `history` frames are tracked, a frame's residual may be at most this many times the
    /// median of the frames kept so far (and its inlier ratio at least the inverse times theirs).
    /// On rendered clips, clean or noisy, a good frame stays within 1.07× of that median; a frame
    /// of another scene, or with its depth scaled by 1.15, comes out 2.4–5× above it.
    pub max_residual_ratio: f64,
    /// Tracked frames needed before the relative test applies.
    pub history: usize,
    /// A clip with more than this fraction of its frames skipped is an error, not a scene.
    pub max_skipped_fraction: f64,
}

impl Default for FrameChecks {
    fn default() -> Self {
        FrameChecks {
            min_valid_fraction: 0.05,
            min_in_range_fraction: 0.5,
            min_inlier_ratio: 0.1,
            max_residual_mm: 0.5,
            max_residual_ratio: 2.0,
            history: 3,
            max_skipped_fraction: 0.2,
        }
    }
}

/// Why a frame was left out of the scene and its trajectory.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum Skip {
    /// One of the frame's images (RGB, depth or mask) cannot be used: not a PNG, truncated or
    /// corrupt, of another size than the clip's intrinsics, or depth that is not 16-bit grey.
    Image {
        /// The image.
        file: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// Too few pixels with depth in `[near, far]`: an all-zero or NaN depth map, a covered lens,
    /// or (with most measured depths out of range) a frame too close to or far from the tissue.
    Depth {
        /// Pixels with depth in `[near, far]`, over all pixels.
        valid_fraction: f64,
        /// Pixels with a finite, non-zero depth, over all pixels.
        measured_fraction: f64,
    },
    /// ICP ended with too few inliers or too large a residual.
    Alignment {
        /// Inliers over the finest level's points.
        inlier_ratio: f64,
        /// The least ratio accepted for this frame.
        min_inlier_ratio: f64,
        /// RMS residual of the inliers (mm; NaN without any).
        residual_mm: f64,
        /// The largest residual accepted for this frame (mm).
        max_residual_mm: f64,
    },
}

impl fmt::Display for Skip {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Skip::Image {
                ref file,
                ref message,
            } => write!(f, "unusable image {}: {message}", file.display()),
            Skip::Depth {
                measured_fraction: 0.0,
                ..
            } => write!(f, "no depth (every pixel 0 or NaN)"),
            Skip::Depth {
                valid_fraction,
                measured_fraction,
            } => write!(
                f,
                "too little depth in range: {:.1} % of the pixels ({:.1} % measured)",
                100.0 * valid_fraction,
                100.0 * measured_fraction
            ),
            Skip::Alignment {
                inlier_ratio,
                min_inlier_ratio,
                residual_mm,
                max_residual_mm,
            } => write!(
                f,
                "ICP failed: inlier ratio {:.2} (at least {min_inlier_ratio:.2} wanted), residual \
                 {residual_mm:.3} mm (at most {max_residual_mm:.3} mm wanted)",
                inlier_ratio
            ),
        }
    }
}

/// What a depth map measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthStats {
    /// Pixels.
    pub pixels: usize,
    /// Pixels with a finite depth above 0.
    pub measured: usize,
    /// Of those, the ones within `[near, far]`.
    pub in_range: usize,
    /// Median of the measured depths when too few are in range (mm; NaN otherwise).
    pub median_mm: f64,
}

impl DepthStats {
    /// Counts a depth map (mm, 0 = none). The median is found only when the frame is not
    /// `plausible` (for the error message), so a good frame costs one pass.
    pub fn of(depth_mm: &[f32], near: f64, far: f64, checks: &FrameChecks) -> DepthStats {
        let measured = |z: &&f32| z.is_finite() && **z > 0.0;
        let (mut count, mut in_range) = (0, 0);
        for z in depth_mm.iter().filter(measured) {
            count += 1;
            in_range += usize::from((near..=far).contains(&f64::from(*z)));
        }
        let median_mm = if count == 0 || Self::fraction(in_range, count) >= checks.min_in_range_fraction {
            f64::NAN
        } else {
            let mut v: Vec<f32> = depth_mm.iter().filter(measured).copied().collect();
            let mid = v.len() / 2;
            f64::from(*v.select_nth_unstable_by(mid, f32::total_cmp).1)
        };
        DepthStats {
            pixels: depth_mm.len(),
            measured: count,
            in_range,
            median_mm,
        }
    }

    fn fraction(n: usize, of: usize) -> f64 {
        if of == 0 { 0.0 } else { n as f64 / of as f64 }
    }

    /// Whether there are enough measurements to judge the depth scale by.
    pub fn has_measurements(&self, checks: &FrameChecks) -> bool {
        Self::fraction(self.measured, self.pixels) >= checks.min_valid_fraction
    }

    /// Whether most measurements lie in range.
    pub fn plausible(&self, checks: &FrameChecks) -> bool {
        Self::fraction(self.in_range, self.measured) >= checks.min_in_range_fraction
    }

    /// The skip for a frame with `valid` points, if it has too few.
    pub fn check(&self, valid: usize, checks: &FrameChecks) -> Option<Skip> {
        let valid_fraction = Self::fraction(valid, self.pixels);
        (valid_fraction < checks.min_valid_fraction || !self.plausible(checks)).then(|| Skip::Depth {
            valid_fraction,
            measured_fraction: Self::fraction(self.measured, self.pixels),
        })
    }
}

/// A depth scale that would bring a median depth of `median_mm` (read with
/// `depth_units_per_mm`) into `[near, far]`, nearest a laparoscope's typical 60 mm: the common
/// mistakes are powers of ten (metres, 0.1 mm units) and TUM's 5000 units per metre.
pub fn likely_units_per_mm(median_mm: f64, depth_units_per_mm: f64, near: f64, far: f64) -> Option<f64> {
    const FACTORS: [f64; 10] = [1e-3, 1e-2, 0.1, 0.2, 0.5, 2.0, 5.0, 10.0, 100.0, 1000.0];
    FACTORS
        .iter()
        .map(|f| (f, median_mm / f))
        .filter(|(_, m)| (near..=far).contains(m))
        .min_by(|(_, a), (_, b)| (a / 60.0).ln().abs().total_cmp(&(b / 60.0).ln().abs()))
        .map(|(f, _)| depth_units_per_mm * f)
}

/// The running test of alignments: absolute bounds, then bounds relative to the frames kept.
#[derive(Debug, Clone, Default)]
pub struct AlignmentCheck {
    residuals: Vec<f64>,
    inliers: Vec<f64>,
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}

impl AlignmentCheck {
    /// The skip for an alignment with this inlier ratio and residual, if it fails.
    pub fn check(&self, inlier_ratio: f64, residual_mm: f64, checks: &FrameChecks) -> Option<Skip> {
        let (mut min_inliers, mut max_residual) = (checks.min_inlier_ratio, checks.max_residual_mm);
        if self.residuals.len() >= checks.history.max(1) {
            let ratio = checks.max_residual_ratio.max(1.0);
            min_inliers = min_inliers.max(median(&self.inliers) / ratio);
            max_residual = max_residual.min(median(&self.residuals) * ratio);
        }
        let ok = inlier_ratio >= min_inliers && residual_mm.is_finite() && residual_mm <= max_residual;
        (!ok).then_some(Skip::Alignment {
            inlier_ratio,
            min_inlier_ratio: min_inliers,
            residual_mm,
            max_residual_mm: max_residual,
        })
    }

    /// Records a kept alignment.
    pub fn keep(&mut self, inlier_ratio: f64, residual_mm: f64) {
        self.inliers.push(inlier_ratio);
        self.residuals.push(residual_mm);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_stats_flag_empty_nan_and_out_of_range_maps() {
        let checks = FrameChecks::default();
        let zero = DepthStats::of(&[0.0; 100], 1.0, 250.0, &checks);
        assert_eq!(zero.measured, 0);
        let skip = zero.check(0, &checks).unwrap();
        assert_eq!(skip.to_string(), "no depth (every pixel 0 or NaN)");
        let nan = DepthStats::of(&[f32::NAN; 100], 1.0, 250.0, &checks);
        assert!(nan.check(0, &checks).is_some() && !nan.has_measurements(&checks));
        // Metres read as millimetres: everything beyond far.
        let far: Vec<f32> = (0..100).map(|i| 400.0 + i as f32).collect();
        let s = DepthStats::of(&far, 1.0, 250.0, &checks);
        assert!(s.has_measurements(&checks) && !s.plausible(&checks));
        assert_eq!(s.median_mm, 450.0);
        let good: Vec<f32> = (0..100).map(|i| 40.0 + i as f32 * 0.1).collect();
        assert_eq!(
            DepthStats::of(&good, 1.0, 250.0, &checks).check(100, &checks),
            None
        );
    }

    #[test]
    fn the_likely_scale_brings_the_median_near_a_laparoscopes_range() {
        // 0.1 mm units read as millimetres: a median of 600 "mm" is 60 mm.
        assert_eq!(likely_units_per_mm(600.0, 1.0, 1.0, 250.0), Some(10.0));
        // Millimetre PNGs read with TUM's 5 units per mm: 10 mm is 50 mm.
        assert_eq!(likely_units_per_mm(10.0, 5.0, 1.0, 250.0), Some(1.0));
        assert_eq!(likely_units_per_mm(0.06, 1000.0, 1.0, 250.0), Some(1.0));
    }

    #[test]
    fn alignments_are_judged_against_the_frames_kept() {
        let checks = FrameChecks::default();
        let mut a = AlignmentCheck::default();
        // Before any history: the absolute bounds only.
        assert_eq!(a.check(0.35, 0.2, &checks), None);
        assert!(a.check(0.05, 0.2, &checks).is_some());
        assert!(a.check(0.5, 0.6, &checks).is_some());
        assert!(a.check(0.0, f64::NAN, &checks).is_some());
        for _ in 0..3 {
            a.keep(0.9, 0.09);
        }
        // A clean clip's frame at 0.44 mm is now far outside its 0.09 mm.
        let skip = a.check(0.46, 0.44, &checks).unwrap();
        assert!(
            matches!(skip, Skip::Alignment { max_residual_mm, .. } if (max_residual_mm - 0.18).abs() < 1e-12)
        );
        assert!(
            skip.to_string().starts_with("ICP failed: inlier ratio 0.46"),
            "{skip}"
        );
        assert_eq!(a.check(0.88, 0.095, &checks), None);
    }
}
