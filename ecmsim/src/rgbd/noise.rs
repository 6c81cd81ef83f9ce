//! A stereo-depth noise model for rendered depth, so that reconstruction is validated against
//! depth that fails the way a stereo laparoscope's does (docs/rgbd.md):
//!
//! - **Error growing with depth squared.** Stereo depth is `z = f·b / d`. A disparity error
//!   `σ_d` (px) gives `σ_z = z²·σ_d / (f·b)`, Gaussian, independent per pixel.
//! - **Holes at grazing angles.** Where the surface normal, estimated from the depth map, is more
//!   than `grazing_deg` from the viewing ray, matching fails: no measurement.
//! - **Holes at edges.** Pixels next to a depth jump larger than `edge_mm` (occlusion
//!   boundaries, where a stereo matcher smears foreground into background) are dropped.
//! - **Dropout.** Each remaining pixel is lost with probability `dropout` (specular glare,
//!   textureless patches).
//!
//! The noise of frame `k` depends only on `(seed, k)`.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use crate::camera::Intrinsics;
use crate::episode::mix;

/// Parameters of the noise model (defaults: a 5 mm-baseline stereo laparoscope with a
/// subpixel matcher).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthNoise {
    /// Stereo baseline (mm).
    pub baseline_mm: f64,
    /// Disparity error, standard deviation (px at the image's own size).
    pub disparity_sigma_px: f64,
    /// Largest angle between surface normal and viewing ray that still gives a measurement (°).
    pub grazing_deg: f64,
    /// A depth jump between neighbours larger than this (mm) drops both pixels.
    pub edge_mm: f64,
    /// Probability that any other pixel is lost.
    pub dropout: f64,
    /// Seed of the noise (frame k draws from `(seed, k)`).
    pub seed: u64,
}

impl Default for DepthNoise {
    fn default() -> Self {
        DepthNoise {
            baseline_mm: 5.0,
            disparity_sigma_px: 0.15,
            grazing_deg: 75.0,
            edge_mm: 2.0,
            dropout: 0.01,
            seed: 0,
        }
    }
}

/// One standard normal draw (Box–Muller; `rand` alone has no normal distribution).
pub(crate) fn normal(rng: &mut Pcg64) -> f64 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl DepthNoise {
    /// Standard deviation of the depth error at depth `z_mm` for focal length `f_px`.
    pub fn sigma_mm(&self, z_mm: f64, f_px: f64) -> f64 {
        z_mm * z_mm * self.disparity_sigma_px / (f_px * self.baseline_mm)
    }

    /// Frame `frame`'s depth (mm, 0 = none; row-major `intrinsics.width × height`) with noise.
    pub fn apply(&self, depth: &[f32], k: &Intrinsics, frame: u64) -> Vec<f32> {
        let (w, h) = (k.width as usize, k.height as usize);
        assert_eq!(depth.len(), w * h, "depth must be of the intrinsics' size");
        let at = |x: usize, y: usize| f64::from(depth[y * w + x]);
        let point = |x: usize, y: usize| {
            let z = at(x, y);
            [(x as f64 - k.cx) * z / k.fx, (y as f64 - k.cy) * z / k.fy, z]
        };
        let cos_max = self.grazing_deg.to_radians().cos();
        let mut keep = vec![true; w * h];
        for y in 0..h {
            for x in 0..w {
                let z = at(x, y);
                if z <= 0.0 {
                    keep[y * w + x] = false;
                    continue;
                }
                // Edges: a jump to a neighbour (or a neighbour with no depth).
                let neighbours = [
                    (x.wrapping_sub(1), y),
                    (x + 1, y),
                    (x, y.wrapping_sub(1)),
                    (x, y + 1),
                ];
                let edge = neighbours.iter().any(|&(nx, ny)| {
                    nx < w && ny < h && {
                        let n = at(nx, ny);
                        n <= 0.0 || (n - z).abs() > self.edge_mm
                    }
                });
                if edge {
                    keep[y * w + x] = false;
                    continue;
                }
                // Grazing: the normal from central differences against the viewing ray.
                if x > 0 && y > 0 && x + 1 < w && y + 1 < h {
                    let (l, r, u, d) = (point(x - 1, y), point(x + 1, y), point(x, y - 1), point(x, y + 1));
                    let a = [r[0] - l[0], r[1] - l[1], r[2] - l[2]];
                    let b = [d[0] - u[0], d[1] - u[1], d[2] - u[2]];
                    let n = [
                        a[1] * b[2] - a[2] * b[1],
                        a[2] * b[0] - a[0] * b[2],
                        a[0] * b[1] - a[1] * b[0],
                    ];
                    let p = point(x, y);
                    let dot = (n[0] * p[0] + n[1] * p[1] + n[2] * p[2]).abs();
                    let norms =
                        (n.iter().map(|v| v * v).sum::<f64>() * p.iter().map(|v| v * v).sum::<f64>()).sqrt();
                    if norms > 0.0 && dot / norms < cos_max {
                        keep[y * w + x] = false;
                    }
                }
            }
        }
        let mut rng = Pcg64::seed_from_u64(mix(self.seed, frame));
        let f = 0.5 * (k.fx + k.fy);
        depth
            .iter()
            .zip(&keep)
            .map(|(&z, &kept)| {
                // Every pixel draws the same numbers whatever is kept, so the noise of a pixel
                // does not depend on its neighbours' fate.
                let (e, lost) = (normal(&mut rng), rng.random::<f64>() < self.dropout);
                if !kept || lost {
                    return 0.0;
                }
                let z = f64::from(z);
                (z + e * self.sigma_mm(z, f)).max(0.0) as f32
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbd::test_camera as camera;

    #[test]
    fn error_grows_with_depth_squared_and_is_unbiased() {
        let k = camera(64, 64);
        let noise = DepthNoise {
            dropout: 0.0,
            ..DepthNoise::default()
        };
        for z in [40.0f32, 80.0] {
            // A fronto-parallel plane: no edges, no grazing angles.
            let out = noise.apply(&vec![z; 64 * 64], &k, 3);
            let inner: Vec<f64> = out
                .iter()
                .filter(|&&d| d > 0.0)
                .map(|&d| f64::from(d - z))
                .collect();
            assert!(inner.len() > 60 * 60, "{}", inner.len());
            let mean = inner.iter().sum::<f64>() / inner.len() as f64;
            let sd = (inner.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / inner.len() as f64).sqrt();
            let want = noise.sigma_mm(f64::from(z), 100.0);
            assert!((sd / want - 1.0).abs() < 0.05, "z {z}: sd {sd} want {want}");
            assert!(
                mean.abs() < 3.0 * want / (inner.len() as f64).sqrt(),
                "mean {mean}"
            );
        }
        assert!((noise.sigma_mm(80.0, 100.0) / noise.sigma_mm(40.0, 100.0) - 4.0).abs() < 1e-12);
    }

    #[test]
    fn edges_grazing_surfaces_and_dropout_make_holes() {
        let k = camera(40, 40);
        // Left half at 50 mm, right half at 60 mm: an occlusion edge down the middle.
        let step: Vec<f32> = (0..40 * 40)
            .map(|i| if i % 40 < 20 { 50.0 } else { 60.0 })
            .collect();
        let none = DepthNoise {
            dropout: 0.0,
            disparity_sigma_px: 0.0,
            ..DepthNoise::default()
        };
        let out = none.apply(&step, &k, 0);
        for y in 0..40 {
            assert_eq!(
                (out[y * 40 + 19], out[y * 40 + 20]),
                (0.0, 0.0),
                "row {y}: the edge is a hole"
            );
            assert_eq!(out[y * 40 + 10], 50.0);
        }
        // A plane tilted 75° about the y axis (z = z0 + tan 75°·X): every interior pixel sees it
        // 64–86° from its normal, so a 55° limit drops all but the image border (where no
        // normal is estimated) and an 89° limit keeps it all.
        let tilt = 75f64.to_radians().tan();
        let slope: Vec<f32> = (0..40 * 40)
            .map(|i| {
                let x = ((i % 40) as f64 - k.cx) / k.fx;
                // On the ray through pixel column x: X = x·z, so z = z0 / (1 − tilt·x).
                (100.0 / (1.0 - tilt * x)) as f32
            })
            .collect();
        let graze = |deg: f64| DepthNoise {
            edge_mm: 1e9,
            grazing_deg: deg,
            ..none
        };
        let kept = |out: Vec<f32>| out.iter().filter(|&&d| d > 0.0).count();
        assert_eq!(
            kept(graze(55.0).apply(&slope, &k, 0)),
            40 * 4 - 4,
            "only the border is kept"
        );
        assert_eq!(kept(graze(89.0).apply(&slope, &k, 0)), 40 * 40);
        // Dropout: the fraction lost on a flat plane.
        let drop = DepthNoise { dropout: 0.2, ..none };
        let out = drop.apply(&vec![50.0; 40 * 40], &k, 9);
        let lost = out.iter().filter(|&&d| d == 0.0).count() as f64 / 1600.0;
        assert!((lost - 0.2).abs() < 0.04, "{lost}");
        assert_eq!(
            out,
            drop.apply(&vec![50.0; 40 * 40], &k, 9),
            "deterministic per frame"
        );
        assert_ne!(out, drop.apply(&vec![50.0; 40 * 40], &k, 10));
    }
}
