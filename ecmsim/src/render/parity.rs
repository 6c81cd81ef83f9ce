//! Parity of two renders of the same views: the bounds the CPU and wgpu backends are held to
//! (`tests/gpu_parity.rs` on lavapipe, `ecmsim bench render --check-parity` on a real GPU), and
//! the looser ones a level-of-detail render is held to against the exact one ([`quality`]).

use serde::Serialize;

use super::RgbdBatch;

/// Per frame, the covered-pixel counts may differ by this many pixels…
pub const MAX_COVERAGE_DIFF_PX: usize = 3;
/// …or by this fraction of the frame, whichever is larger (float rounding at splat edges).
pub const MAX_COVERAGE_DIFF_FRACTION: f64 = 1e-3;
/// Of the pixels both cover, at most this fraction may differ in colour (depth ties).
pub const MAX_RGB_MISMATCH_FRACTION: f64 = 1e-3;
/// The largest relative depth difference at a pixel both cover.
pub const MAX_REL_DEPTH: f32 = 1e-4;

/// How far one batch is from the reference, frame by frame.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Parity {
    /// Frames compared.
    pub frames: usize,
    /// Frames that cover no pixel in the reference (the comparison says nothing there).
    pub empty_frames: usize,
    /// Largest difference in covered pixels over the frames.
    pub worst_coverage_diff: usize,
    /// Pixels covered in both, over all frames.
    pub shared: usize,
    /// Shared pixels whose colour differs.
    pub rgb_mismatch: usize,
    /// Largest relative depth difference at a shared pixel.
    pub worst_rel_depth: f32,
    /// Each bound the comparison broke, with its frame (empty: within every bound).
    pub failures: Vec<String>,
}

impl Parity {
    /// Whether every bound holds and something was compared.
    pub fn ok(&self) -> bool {
        self.failures.is_empty() && self.shared > 0
    }
}

/// Compares `other` with `reference` (same views, same size) against the bounds above.
pub fn compare(reference: &RgbdBatch, other: &RgbdBatch) -> Parity {
    let mut p = Parity {
        frames: reference.frames,
        ..Default::default()
    };
    let shape = |b: &RgbdBatch| (b.width, b.height, b.frames);
    if shape(reference) != shape(other) {
        p.failures.push(format!(
            "shapes differ: {:?} and {:?}",
            shape(reference),
            shape(other)
        ));
        return p;
    }
    for f in 0..reference.frames {
        let (rd, od) = (reference.depth_frame(f), other.depth_frame(f));
        let (rc, oc) = (reference.rgb_frame(f), other.rgb_frame(f));
        let covered = |d: &[f32]| d.iter().filter(|&&v| v > 0.0).count();
        let (nr, no) = (covered(rd), covered(od));
        if nr == 0 {
            p.empty_frames += 1;
        }
        let diff = nr.abs_diff(no);
        p.worst_coverage_diff = p.worst_coverage_diff.max(diff);
        if diff > MAX_COVERAGE_DIFF_PX && diff as f64 > MAX_COVERAGE_DIFF_FRACTION * rd.len() as f64 {
            p.failures
                .push(format!("frame {f}: coverage {nr} against {no} pixels"));
        }
        let (mut shared, mut mismatch, mut worst) = (0usize, 0usize, 0f32);
        for i in 0..rd.len() {
            if rd[i] > 0.0 && od[i] > 0.0 {
                shared += 1;
                mismatch += usize::from(rc[3 * i..3 * i + 3] != oc[3 * i..3 * i + 3]);
                worst = worst.max((rd[i] - od[i]).abs() / rd[i]);
            }
        }
        if worst > MAX_REL_DEPTH {
            p.failures
                .push(format!("frame {f}: relative depth difference {worst:.2e}"));
        }
        if mismatch as f64 > MAX_RGB_MISMATCH_FRACTION * shared as f64 {
            p.failures.push(format!(
                "frame {f}: {mismatch} of {shared} shared pixels differ in colour"
            ));
        }
        p.worst_rel_depth = p.worst_rel_depth.max(worst);
        p.shared += shared;
        p.rgb_mismatch += mismatch;
    }
    p
}

/// A level-of-detail render's median absolute depth error at pixels both renders cover (mm)…
pub const LOD_MAX_MEDIAN_DEPTH_MM: f64 = 0.2;
/// …the fraction of pixels that are covered in both or empty in both…
pub const LOD_MIN_VALID_AGREEMENT: f64 = 0.995;
/// …and its RGB PSNR against the exact render (dB), over every pixel of every frame.
pub const LOD_MIN_PSNR_DB: f64 = 35.0;

/// How close an approximate render (level of detail) is to the exact one.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Quality {
    /// Frames compared.
    pub frames: usize,
    /// Median |depth − exact depth| over the pixels both cover (mm).
    pub median_abs_depth_mm: f64,
    /// 99th percentile of the same (mm).
    pub p99_abs_depth_mm: f64,
    /// Fraction of pixels covered in both or in neither.
    pub valid_agreement: f64,
    /// RGB peak signal-to-noise ratio (dB; infinite for identical images).
    pub psnr_db: f64,
    /// Each bound broken (empty: within all of them).
    pub failures: Vec<String>,
}

impl Quality {
    /// Whether every bound holds.
    pub fn ok(&self) -> bool {
        self.failures.is_empty()
    }
}

/// Compares an approximate render with the `exact` one of the same views, against the `LOD_*`
/// bounds.
pub fn quality(exact: &RgbdBatch, other: &RgbdBatch) -> Quality {
    let mut q = Quality {
        frames: exact.frames,
        ..Default::default()
    };
    let shape = |b: &RgbdBatch| (b.width, b.height, b.frames);
    if shape(exact) != shape(other) {
        q.failures.push(format!(
            "shapes differ: {:?} and {:?}",
            shape(exact),
            shape(other)
        ));
        return q;
    }
    let mut errors: Vec<f32> = exact
        .depth
        .iter()
        .zip(&other.depth)
        .filter(|(a, b)| **a > 0.0 && **b > 0.0)
        .map(|(a, b)| (a - b).abs())
        .collect();
    let agree = exact
        .depth
        .iter()
        .zip(&other.depth)
        .filter(|(a, b)| (**a > 0.0) == (**b > 0.0))
        .count();
    q.valid_agreement = agree as f64 / exact.depth.len().max(1) as f64;
    errors.sort_by(f32::total_cmp);
    let at = |f: f64| errors.get(((errors.len() as f64 * f) as usize).min(errors.len().saturating_sub(1)));
    q.median_abs_depth_mm = at(0.5).map_or(0.0, |&e| e as f64);
    q.p99_abs_depth_mm = at(0.99).map_or(0.0, |&e| e as f64);
    let sse: f64 = exact
        .rgb
        .iter()
        .zip(&other.rgb)
        .map(|(&a, &b)| (a as f64 - b as f64).powi(2))
        .sum();
    let mse = sse / exact.rgb.len().max(1) as f64;
    q.psnr_db = if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    };
    if q.median_abs_depth_mm > LOD_MAX_MEDIAN_DEPTH_MM {
        q.failures.push(format!(
            "median depth error {:.3} mm > {LOD_MAX_MEDIAN_DEPTH_MM} mm",
            q.median_abs_depth_mm
        ));
    }
    if q.valid_agreement < LOD_MIN_VALID_AGREEMENT {
        q.failures.push(format!(
            "valid-pixel agreement {:.4} < {LOD_MIN_VALID_AGREEMENT}",
            q.valid_agreement
        ));
    }
    if q.psnr_db < LOD_MIN_PSNR_DB {
        q.failures
            .push(format!("RGB PSNR {:.2} dB < {LOD_MIN_PSNR_DB} dB", q.psnr_db));
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(depth: &[f32], rgb: &[[u8; 3]]) -> RgbdBatch {
        let mut b = RgbdBatch::default();
        b.reset(depth.len() as u32, 1, 1);
        b.depth.copy_from_slice(depth);
        b.rgb.copy_from_slice(rgb.concat().as_slice());
        b
    }

    #[test]
    fn quality_by_hand() {
        // Four pixels: one depth off by 0.5 mm, one covered only in the other render, one colour
        // channel off by 51 (= 255 / 5): MSE = 51² / 12, PSNR = 10 log10(12 · 25) = 24.77 dB.
        let exact = batch(&[50.0, 60.0, 0.0, 70.0], &[[10; 3], [20; 3], [0; 3], [30; 3]]);
        let other = batch(
            &[50.0, 60.5, 40.0, 70.0],
            &[[10; 3], [20; 3], [0; 3], [81, 30, 30]],
        );
        let q = quality(&exact, &other);
        assert_eq!(q.valid_agreement, 0.75);
        // Errors over the 3 shared pixels: 0, 0, 0.5 → median 0, p99 0.5.
        assert_eq!((q.median_abs_depth_mm, q.p99_abs_depth_mm), (0.0, 0.5));
        assert!((q.psnr_db - 10.0 * 300f64.log10()).abs() < 1e-9, "{q:?}");
        assert_eq!(q.failures.len(), 2, "{q:?}");
        let same = quality(&exact, &exact.clone());
        assert!(same.ok() && same.psnr_db.is_infinite() && same.valid_agreement == 1.0);
    }

    #[test]
    fn identical_renders_are_in_parity() {
        let a = batch(&[0.0, 50.0, 60.0], &[[0; 3], [1, 2, 3], [4, 5, 6]]);
        let p = compare(&a, &a.clone());
        assert!(p.ok(), "{p:?}");
        assert_eq!((p.shared, p.rgb_mismatch, p.worst_rel_depth), (2, 0, 0.0));
    }

    #[test]
    fn each_bound_is_reported_with_its_frame() {
        let n = 2000;
        let reference = batch(&vec![50.0; n], &vec![[9; 3]; n]);
        // Depth off by 1e-3 relative at one pixel, and 3 colours changed (> 1e-3 of 2000).
        let mut depth = vec![50.0; n];
        depth[7] = 50.05;
        let mut rgb = vec![[9; 3]; n];
        rgb[1] = [0; 3];
        rgb[2] = [0; 3];
        rgb[3] = [0; 3];
        let p = compare(&reference, &batch(&depth, &rgb));
        assert!(!p.ok());
        assert_eq!(p.rgb_mismatch, 3);
        assert!(
            p.failures
                .iter()
                .any(|f| f.starts_with("frame 0: relative depth")),
            "{p:?}"
        );
        assert!(
            p.failures.iter().any(|f| f.contains("3 of 2000 shared pixels")),
            "{p:?}"
        );
        // Coverage: 10 pixels fewer is more than 3 and more than 1e-3 of the frame.
        let mut holes = vec![50.0; n];
        holes[..10].fill(0.0);
        let p = compare(&reference, &batch(&holes, &vec![[9; 3]; n]));
        assert_eq!(p.worst_coverage_diff, 10);
        assert!(
            p.failures
                .iter()
                .any(|f| f.contains("coverage 2000 against 1990")),
            "{p:?}"
        );
        // Different shapes say so and compare nothing.
        let p = compare(&reference, &batch(&[50.0], &[[9; 3]]));
        assert!(!p.ok() && p.failures[0].starts_with("shapes differ"));
    }
}
