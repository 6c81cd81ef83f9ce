//! Point-to-plane ICP of a frame against the model, coarse to fine, with Huber weights.
//!
//! With `s = T·p` a source point in the world and `(q, n)` its nearest model point and normal,
//! the residual is `r = n·(s − q)`. A small motion `(ω, t)` applied in the world changes it to
//! `r + (s × n)·ω + n·t`, so each iteration solves the 6×6 normal equations
//! `Σ w·J·Jᵀ ξ = −Σ w·J·r` with `J = (s × n, n)` and composes `T ← exp(ξ)·T`.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;

use super::frame::FramePoints;
use crate::pose::Pose;

/// The model ICP aligns to: world points with normals, in a k-d tree.
pub struct Model {
    positions: Vec<Vector3<f64>>,
    normals: Vec<Vector3<f64>>,
    tree: ImmutableKdTree<f64, 3>,
}

impl Model {
    /// A model of points with (unit) normals.
    pub fn new(positions: Vec<Vector3<f64>>, normals: Vec<Vector3<f64>>) -> Model {
        let coords: Vec<[f64; 3]> = positions.iter().map(|p| [p.x, p.y, p.z]).collect();
        Model {
            tree: ImmutableKdTree::new_from_slice(&coords),
            positions,
            normals,
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True without points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// The nearest model point to `p`: its index and squared distance.
    pub fn nearest(&self, p: &Vector3<f64>) -> (usize, f64) {
        let n = self.tree.nearest_one::<SquaredEuclidean>(&[p.x, p.y, p.z]);
        (n.item as usize, n.distance)
    }
}

/// Source points per parallel chunk of the normal equations.
const CHUNK: usize = 2048;

/// The sums of one ICP iteration: `Σ w·J·Jᵀ`, `−Σ w·J·r`, the inliers and `Σ r²`.
#[derive(Default)]
struct NormalEquations {
    a: Matrix6<f64>,
    b: Vector6<f64>,
    inliers: usize,
    sq: f64,
}

impl NormalEquations {
    fn add(&mut self, jac: &Vector6<f64>, w: f64, r: f64) {
        self.a += w * jac * jac.transpose();
        self.b -= w * r * jac;
        self.inliers += 1;
        self.sq += r * r;
    }

    fn merge(mut self, other: NormalEquations) -> NormalEquations {
        self.a += other.a;
        self.b += other.b;
        self.inliers += other.inliers;
        self.sq += other.sq;
        self
    }
}

/// One level of the pyramid: which pixels, how far a correspondence may be, how many iterations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpLevel {
    /// Pixel stride of the source points.
    pub stride: u32,
    /// Largest correspondence distance (mm).
    pub max_distance_mm: f64,
    /// Iterations at most (fewer once the update is below 1e-3 mm / 1e-5 rad).
    pub iterations: usize,
}

/// Settings of the alignment.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpConfig {
    /// Levels, coarse to fine.
    pub levels: Vec<IcpLevel>,
    /// Huber threshold of the point-to-plane residual (mm).
    pub huber_mm: f64,
    /// A correspondence whose normals differ by more than this (°) is rejected.
    pub max_normal_deg: f64,
}

impl Default for IcpConfig {
    fn default() -> Self {
        IcpConfig {
            levels: vec![
                IcpLevel {
                    stride: 8,
                    max_distance_mm: 6.0,
                    iterations: 12,
                },
                IcpLevel {
                    stride: 4,
                    max_distance_mm: 2.0,
                    iterations: 8,
                },
                IcpLevel {
                    stride: 2,
                    max_distance_mm: 1.0,
                    iterations: 6,
                },
            ],
            huber_mm: 0.3,
            max_normal_deg: 45.0,
        }
    }
}

/// What the alignment of one frame found at its finest level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpReport {
    /// `world_from_camera` of the frame.
    pub pose: Pose,
    /// RMS point-to-plane residual of the inliers (mm).
    pub residual_mm: f64,
    /// Inliers over the source points tried.
    pub inlier_ratio: f64,
    /// Iterations run, all levels.
    pub iterations: usize,
}

/// No correspondence for this source point (too far from the model).
const NONE: u32 = u32::MAX;

/// Correspondences are searched again once some source point may have moved by this much since
/// the last search (mm): a tenth of the 0.5 mm model voxel, so a nearest neighbour rarely changes
/// before it. In between, the pairs are kept and only the normal equations are summed again;
/// point-to-plane residuals do not care where on the plane the pair lies.
pub const REASSOCIATE_MM: f64 = 0.05;

/// Aligns `frame` (camera-frame points) to `model`, starting from `guess` (`world_from_camera`).
pub fn align(frame: &FramePoints, model: &Model, guess: Pose, cfg: &IcpConfig) -> IcpReport {
    let mut pose = guess;
    let cos_max = cfg.max_normal_deg.to_radians().cos();
    let mut report = IcpReport {
        pose,
        residual_mm: f64::NAN,
        inlier_ratio: 0.0,
        iterations: 0,
    };
    for level in &cfg.levels {
        let source = frame.every(level.stride);
        if source.is_empty() || model.is_empty() {
            continue;
        }
        let max_d2 = level.max_distance_mm * level.max_distance_mm;
        // How far a source point can be from the camera: bounds the motion a rotation gives it.
        let reach = source.positions.iter().map(|p| p.norm()).fold(0.0, f64::max);
        let mut pairs = vec![NONE; source.len()];
        let mut moved = f64::INFINITY; // since the last search
        for _ in 0..level.iterations {
            // A rotation matrix costs less per point than rotating by the quaternion.
            let rot = pose.rotation.to_rotation_matrix();
            let shift = pose.translation.vector;
            let search = moved > REASSOCIATE_MM;
            // Chunks of a fixed size are summed in parallel and their sums added in order, so
            // the result does not depend on the number of threads or their scheduling.
            let total = source
                .positions
                .par_chunks(CHUNK)
                .zip(source.normals.par_chunks(CHUNK))
                .zip(pairs.par_chunks_mut(CHUNK))
                .map(|((ps, ns), js)| {
                    let mut sums = NormalEquations::default();
                    for ((p, np), j) in ps.iter().zip(ns).zip(js) {
                        let s = rot * p + shift;
                        if search {
                            let (k, d2) = model.nearest(&s);
                            *j = if d2 > max_d2 { NONE } else { k as u32 };
                        }
                        if *j == NONE {
                            continue;
                        }
                        let (q, n) = (model.positions[*j as usize], model.normals[*j as usize]);
                        if !search && (s - q).norm_squared() > max_d2 {
                            continue;
                        }
                        if n.dot(&(rot * np)) < cos_max {
                            continue;
                        }
                        let r = n.dot(&(s - q));
                        let w = if r.abs() <= cfg.huber_mm {
                            1.0
                        } else {
                            cfg.huber_mm / r.abs()
                        };
                        sums.add(
                            &Vector6::from_iterator(s.cross(&n).iter().chain(n.iter()).copied()),
                            w,
                            r,
                        );
                    }
                    sums
                })
                .collect::<Vec<_>>()
                .into_iter()
                .fold(NormalEquations::default(), NormalEquations::merge);
            if search {
                moved = 0.0;
            }
            let NormalEquations { a, b, inliers, sq } = total;
            report.iterations += 1;
            report.inlier_ratio = inliers as f64 / source.len() as f64;
            report.residual_mm = if inliers > 0 {
                (sq / inliers as f64).sqrt()
            } else {
                f64::NAN
            };
            // Six unknowns need many more than six constraints to be trusted.
            if inliers < 32 {
                break;
            }
            let Some(xi) = a.cholesky().map(|c| c.solve(&b)) else {
                break;
            };
            let omega = Vector3::new(xi[0], xi[1], xi[2]);
            let t = Vector3::new(xi[3], xi[4], xi[5]);
            let step = Pose::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(omega));
            pose = step * pose;
            pose.rotation.renormalize();
            // The step moves a world point s by ω × s + t: at most |t| + |ω|·|s|, and |s| is
            // at most the camera's distance from the origin plus the frame's reach.
            moved += t.norm() + omega.norm() * (pose.translation.vector.norm() + reach);
            if t.norm() < 1e-3 && omega.norm() < 1e-5 {
                break;
            }
        }
    }
    report.pose = pose;
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bumpy surface sampled as a frame would see it, and its normals.
    fn surface(step: f64) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
        let height = |x: f64, y: f64| 3.0 * (x / 7.0).sin() * (y / 5.0).cos() + 0.02 * x * y;
        let (mut p, mut n) = (Vec::new(), Vec::new());
        let mut x = -20.0;
        while x <= 20.0 {
            let mut y = -16.0;
            while y <= 16.0 {
                let z = 50.0 + height(x, y);
                let dx = (height(x + 1e-4, y) - height(x - 1e-4, y)) / 2e-4;
                let dy = (height(x, y + 1e-4) - height(x, y - 1e-4)) / 2e-4;
                p.push(Vector3::new(x, y, z));
                n.push(Vector3::new(dx, dy, -1.0).normalize());
                y += step;
            }
            x += step;
        }
        (p, n)
    }

    #[test]
    fn recovers_a_known_motion() {
        let (p, n) = surface(0.25);
        let model = Model::new(p.clone(), n.clone());
        // The "frame": the surface seen from a camera moved by `truth`.
        let truth = Pose::from_parts(
            Translation3::new(0.8, -0.5, 0.6),
            UnitQuaternion::from_euler_angles(0.02, -0.015, 0.03),
        );
        let inv = truth.inverse();
        let mut frame = FramePoints::default();
        for (i, (q, m)) in p.iter().zip(&n).enumerate().filter(|(i, _)| i % 3 == 0) {
            frame.positions.push((inv * nalgebra::Point3::from(*q)).coords);
            frame.normals.push(inv.rotation * m);
            frame.colors.push([0; 3]);
            frame.pixels.push(((i % 200) as u32 * 8, (i / 200) as u32 * 8));
        }
        let cfg = IcpConfig {
            levels: vec![IcpLevel {
                stride: 1,
                max_distance_mm: 3.0,
                iterations: 30,
            }],
            ..IcpConfig::default()
        };
        let r = align(&frame, &model, Pose::identity(), &cfg);
        let err = r.pose.inverse() * truth;
        assert!(err.translation.vector.norm() < 0.02, "{:?}", err.translation);
        assert!(err.rotation.angle() < 1e-3, "{}", err.rotation.angle());
        assert!(r.inlier_ratio > 0.9 && r.residual_mm < 0.05, "{r:?}");
    }
}
