//! Shape-preserving trajectory augmentation (SPTA, paper §III-B, eqs. 2–3).
//!
//! An augmented demonstration starts at a pose `S` sampled near the expert's first waypoint and
//! follows the expert's waypoints from the one nearest to `S` onwards, displaced by an offset
//! that decays exponentially from `S − W_{j*}` to a small random tolerance ε at the end.
//!
//! Decisions on what the paper leaves open (DESIGN.md §5):
//!
//! - **Workspace** `WS = Cube{W_{1:k}}`: `k` is real, uniform in [1, `k_max`) (the paper's 1-based
//!   index; `W_1` is our `W_0`). The cube is centred on the world-axis bounding box of the
//!   waypoint positions along the path from `W_1` to the fractional index `k` (whole waypoints
//!   and the point interpolated at `k`); its half-size is the box's largest half-extent, at
//!   least `min_half_size_mm`, so that a straight first step still leaves room in every axis.
//! - **Start** `S`: position uniform in the cube, orientation `R(W_1)·exp(v)` with `v` uniform in
//!   the ball of radius `start_rotation_rad`.
//! - **Reference** `j* = argmin_j ‖p_S − p_{W_j}‖` (positions only, first of ties) over all
//!   waypoints but the last, so the reference segment has at least one step.
//! - **Offsets per dimension**: position in world x, y, z (`e_0 = p_S − p_{W_j*}`); orientation as
//!   the rotation vector `e_0 = log(R_{W_j*}⁻¹·R_S)`, applied on the right of the reference
//!   rotation (camera frame). With `N = end − j*`, `Δe_{j'} = k₁·e^{γ j'} + k₂` and the boundary
//!   conditions `Δe_0 = e_0`, `Δe_N = ε` give `k₁ = (e_0 − ε)/(1 − e^{γN})`, `k₂ = e_0 − k₁`.
//! - **ε**: one random vector per augmented path for position (uniform in the ball of radius
//!   `epsilon_position_mm`) and one for orientation (ball of radius `epsilon_rotation_rad`).
//!   The paper's factor `(1 − ε)` in `W' = W + (1 − ε)·Δe` is dropped: with `Δe_0 = e_0` it
//!   would move the start off `S` (by ε·e_0), and the tolerance is already carried by the end
//!   condition. So `W'_0 = S` exactly and `W'_N` is within |ε| of `W_end`.
//! - **Spacing**: the augmented waypoints keep the reference's indexing (`W'_{j'}` ↔
//!   `W_{j*+j'}`); steps over an action limit (near the start, where the offset shrinks fastest)
//!   are split by [`expert_actions`](super::expert_actions), not re-spaced.

use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::AugmentError;
use super::actions::Demonstration;
use super::so3::{exp_rotation, log_rotation};
use crate::pose::{ActionLimits, Pose};

/// SPTA parameters. Defaults: the paper's best rate (SPTA@32x); the rest are this crate's
/// choices, as the paper gives no values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SptaConfig {
    /// Augmentation rate `R`: augmented demonstrations per scene (0 = the expert's only).
    /// Default 32.
    pub rate: usize,
    /// Upper bound of the workspace index `k` ∈ [1, k_max) (1-based waypoints). Default 3.0
    /// (the cube spans up to the first two waypoint steps, ≈ 2 mm).
    pub k_max: f64,
    /// Smallest half-size of the workspace cube (mm). Default 1.0.
    pub min_half_size_mm: f64,
    /// Largest rotation of the start away from the first waypoint's orientation (rad).
    /// Default 5°.
    pub start_rotation_rad: f64,
    /// Radius of the random end tolerance ε in position (mm). Default 0.1.
    pub epsilon_position_mm: f64,
    /// Radius of the random end tolerance ε in orientation (rad). Default 0.2°.
    pub epsilon_rotation_rad: f64,
    /// Decay rate γ < 0 of the offset per waypoint (more negative: joins the expert path
    /// sooner). Default −0.5.
    pub gamma: f64,
}

impl Default for SptaConfig {
    fn default() -> Self {
        Self {
            rate: 32,
            k_max: 3.0,
            min_half_size_mm: 1.0,
            start_rotation_rad: 5f64.to_radians(),
            epsilon_position_mm: 0.1,
            epsilon_rotation_rad: 0.2f64.to_radians(),
            gamma: -0.5,
        }
    }
}

impl SptaConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), AugmentError> {
        let pi = std::f64::consts::PI;
        let checks: [(&'static str, f64, bool, &'static str); 6] = [
            ("k_max", self.k_max, self.k_max >= 1.0, "finite and ≥ 1"),
            (
                "min_half_size_mm",
                self.min_half_size_mm,
                self.min_half_size_mm >= 0.0,
                "finite and ≥ 0",
            ),
            (
                "start_rotation_rad",
                self.start_rotation_rad,
                (0.0..pi).contains(&self.start_rotation_rad),
                "in [0, π)",
            ),
            (
                "epsilon_position_mm",
                self.epsilon_position_mm,
                self.epsilon_position_mm >= 0.0,
                "finite and ≥ 0",
            ),
            (
                "epsilon_rotation_rad",
                self.epsilon_rotation_rad,
                (0.0..pi).contains(&self.epsilon_rotation_rad),
                "in [0, π)",
            ),
            ("gamma", self.gamma, self.gamma < 0.0, "finite and < 0"),
        ];
        for (name, value, ok, expected) in checks {
            if !(ok && value.is_finite()) {
                return Err(AugmentError::BadParameter {
                    name,
                    value,
                    expected,
                });
            }
        }
        Ok(())
    }
}

/// The cubic workspace a start was sampled from (world axes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    /// The sampled `k` (1-based, fractional).
    pub k: f64,
    /// Centre of the cube (mm, world).
    pub centre: Vector3<f64>,
    /// Half the cube's side (mm).
    pub half_size_mm: f64,
}

impl Workspace {
    /// True when `p` lies in the cube (with `tol` mm slack).
    pub fn contains(&self, p: &Vector3<f64>, tol: f64) -> bool {
        (p - self.centre).amax() <= self.half_size_mm + tol
    }
}

/// One augmented demonstration and how it was drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct Augmented {
    /// The sampled start `S` (the first waypoint of the demonstration).
    pub start: Pose,
    /// The workspace `S` was sampled in.
    pub workspace: Workspace,
    /// `j*`: index of the expert waypoint nearest to `S`; augmented waypoint `j'` follows expert
    /// waypoint `j* + j'`.
    pub reference_start: usize,
    /// `e_0` in position: `p_S − p_{W_j*}` (mm, world).
    pub initial_offset_position: Vector3<f64>,
    /// `e_0` in orientation: `log(R_{W_j*}⁻¹·R_S)` (rad, reference camera frame).
    pub initial_offset_rotation: Vector3<f64>,
    /// ε in position: the last waypoint is `p_{W_end} + ε` (mm, world).
    pub epsilon_position: Vector3<f64>,
    /// ε in orientation: the last waypoint is `R_{W_end}·exp(ε)` (rad).
    pub epsilon_rotation: Vector3<f64>,
    /// The augmented waypoints `W'_0 = S, …, W'_N` and their actions.
    pub demonstration: Demonstration,
}

/// Uniform in the ball of `radius` (rejection from the enclosing cube).
fn in_ball(rng: &mut impl Rng, radius: f64) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
        );
        if v.norm_squared() <= 1.0 {
            return v * radius;
        }
    }
}

/// The workspace cube for 1-based fractional index `k` over `waypoints`.
fn workspace(waypoints: &[Pose], k: f64, min_half_size_mm: f64) -> Workspace {
    let kappa = (k - 1.0).clamp(0.0, (waypoints.len() - 1) as f64);
    let whole = kappa.floor() as usize;
    let mut points: Vec<Vector3<f64>> = waypoints[..=whole].iter().map(|w| w.translation.vector).collect();
    if whole + 1 < waypoints.len() {
        let (a, b) = (
            &waypoints[whole].translation.vector,
            &waypoints[whole + 1].translation.vector,
        );
        points.push(a.lerp(b, kappa - whole as f64));
    }
    let (mut lo, mut hi) = (points[0], points[0]);
    for p in &points[1..] {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    Workspace {
        k,
        centre: (lo + hi) * 0.5,
        half_size_mm: ((hi - lo) * 0.5).max().max(min_half_size_mm),
    }
}

/// A well-mixed seed for augmented path `index` of a scene seeded with `seed` (SplitMix64), so
/// each path can be reproduced on its own.
pub fn path_seed(seed: u64, index: usize) -> u64 {
    let mix = |mut z: u64| {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    mix(seed ^ mix(index as u64))
}

/// One SPTA demonstration along the expert `waypoints`, deterministic in `seed` (see the module
/// documentation for every rule). Needs at least 2 waypoints.
pub fn spta(
    waypoints: &[Pose],
    limits: &ActionLimits,
    cfg: &SptaConfig,
    seed: u64,
) -> Result<Augmented, AugmentError> {
    cfg.validate()?;
    super::validate_limits(limits)?;
    if waypoints.len() < 2 {
        return Err(AugmentError::TooFewPoses {
            what: "SPTA",
            need: 2,
            got: waypoints.len(),
        });
    }
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let k = 1.0 + (cfg.k_max - 1.0) * rng.random::<f64>();
    let ws = workspace(waypoints, k, cfg.min_half_size_mm);
    let position = ws.centre
        + Vector3::new(
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
        ) * ws.half_size_mm;
    let rotation = waypoints[0].rotation * exp_rotation(&in_ball(&mut rng, cfg.start_rotation_rad));
    let start = Isometry3::from_parts(Translation3::from(position), rotation);
    let epsilon_position = in_ball(&mut rng, cfg.epsilon_position_mm);
    let epsilon_rotation = in_ball(&mut rng, cfg.epsilon_rotation_rad);

    let blend = blend_path(waypoints, &start, &epsilon_position, &epsilon_rotation, cfg.gamma);
    Ok(Augmented {
        start,
        workspace: ws,
        reference_start: blend.reference_start,
        initial_offset_position: blend.initial_offset_position,
        initial_offset_rotation: blend.initial_offset_rotation,
        epsilon_position,
        epsilon_rotation,
        demonstration: Demonstration::from_waypoints(blend.waypoints, *limits),
    })
}

/// The offset path SPTA builds from `start` onto `waypoints`.
#[derive(Debug, Clone, PartialEq)]
pub struct Blend {
    /// j*: the waypoint nearest to `start` by position (never the last one).
    pub reference_start: usize,
    /// e₀ in position: `start − W_{j*}` (mm, world axes).
    pub initial_offset_position: Vector3<f64>,
    /// e₀ in orientation: the rotation vector of `R_{j*}⁻¹ · R_start`.
    pub initial_offset_rotation: Vector3<f64>,
    /// `start`, then `W_{j*+j} ⊕ Δe_j` for j = 1..N; the last one is `W_end ⊕ ε`.
    pub waypoints: Vec<Pose>,
}

/// The shape-preserving path from `start` (≥ 2 waypoints): the reference segment `W_{j*..end}`
/// offset by `Δe_j = k₁·e^{γj} + k₂` per dimension, with `Δe_0 = e₀` (so it starts exactly at
/// `start`) and `Δe_N = ε`. SPTA samples `start` and ε; the expert policy calls this with ε = 0.
pub fn blend_path(
    waypoints: &[Pose],
    start: &Pose,
    epsilon_position: &Vector3<f64>,
    epsilon_rotation: &Vector3<f64>,
    gamma: f64,
) -> Blend {
    let position = start.translation.vector;
    let last = waypoints.len() - 1;
    let distance = |j: &usize| (waypoints[*j].translation.vector - position).norm();
    let j_star = (0..last)
        .min_by(|a, b| distance(a).total_cmp(&distance(b)))
        .expect("at least 2 waypoints");
    let reference = &waypoints[j_star..];
    let e0_position = position - reference[0].translation.vector;
    let e0_rotation = log_rotation(&(reference[0].rotation.inverse() * start.rotation));

    let n = (reference.len() - 1) as f64;
    let floor = (gamma * n).exp();
    let mut path = Vec::with_capacity(reference.len());
    path.push(*start);
    for (j, w) in reference.iter().enumerate().skip(1) {
        // (k₁·e^{γj} + k₂ − ε) / (e_0 − ε): 1 at j = 0, exactly 0 at j = N.
        let decay = ((gamma * j as f64).exp() - floor) / (1.0 - floor);
        let dp = epsilon_position + (e0_position - epsilon_position) * decay;
        let dr = epsilon_rotation + (e0_rotation - epsilon_rotation) * decay;
        path.push(Isometry3::from_parts(
            Translation3::from(w.translation.vector + dp),
            w.rotation * exp_rotation(&dr),
        ));
    }
    Blend {
        reference_start: j_star,
        initial_offset_position: e0_position,
        initial_offset_rotation: e0_rotation,
        waypoints: path,
    }
}

/// The `cfg.rate` augmented demonstrations of one expert demonstration; path `r` uses
/// [`path_seed`]`(seed, r)`.
pub fn augment(expert: &Demonstration, cfg: &SptaConfig, seed: u64) -> Result<Vec<Augmented>, AugmentError> {
    cfg.validate()?;
    (0..cfg.rate)
        .map(|r| spta(&expert.waypoints, &expert.limits, cfg, path_seed(seed, r)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::augment::rotation_angle;
    use nalgebra::UnitQuaternion;

    fn line(n: usize) -> Vec<Pose> {
        (0..n)
            .map(|i| {
                Isometry3::from_parts(
                    Translation3::new(i as f64, 0.0, 0.0),
                    UnitQuaternion::from_scaled_axis(Vector3::y() * 0.01 * i as f64),
                )
            })
            .collect()
    }

    #[test]
    fn offsets_meet_both_boundary_conditions() {
        let lim = ActionLimits::default();
        let w = line(9);
        for seed in 0..20 {
            let a = spta(&w, &lim, &SptaConfig::default(), seed).unwrap();
            let d = &a.demonstration.waypoints;
            assert_eq!(d.len(), w.len() - a.reference_start);
            assert_eq!(d[0], a.start);
            assert!(a.workspace.contains(&a.start.translation.vector, 1e-12));
            let end = d.last().unwrap();
            let wend = w.last().unwrap();
            assert!((end.translation.vector - wend.translation.vector - a.epsilon_position).norm() < 1e-12);
            let expected = wend.rotation * exp_rotation(&a.epsilon_rotation);
            assert!(rotation_angle(&end.rotation, &expected) < 1e-12);
        }
    }

    #[test]
    fn workspace_grows_with_k_and_has_a_floor() {
        let w = line(6);
        let small = workspace(&w, 1.0, 0.25);
        assert_eq!((small.centre, small.half_size_mm), (Vector3::zeros(), 0.25));
        let ws = workspace(&w, 3.5, 0.25);
        assert!((ws.centre.x - 1.25).abs() < 1e-12 && (ws.half_size_mm - 1.25).abs() < 1e-12);
        assert!((workspace(&w, 100.0, 0.0).half_size_mm - 2.5).abs() < 1e-12);
    }

    #[test]
    fn bad_parameters_are_named() {
        let lim = ActionLimits::default();
        for (cfg, name) in [
            (
                SptaConfig {
                    gamma: 0.0,
                    ..Default::default()
                },
                "gamma",
            ),
            (
                SptaConfig {
                    k_max: 0.5,
                    ..Default::default()
                },
                "k_max",
            ),
            (
                SptaConfig {
                    epsilon_position_mm: f64::NAN,
                    ..Default::default()
                },
                "epsilon_position_mm",
            ),
        ] {
            match spta(&line(4), &lim, &cfg, 0) {
                Err(AugmentError::BadParameter { name: n, .. }) => assert_eq!(n, name),
                other => panic!("{other:?}"),
            }
        }
        assert!(matches!(
            spta(&line(1), &lim, &SptaConfig::default(), 0),
            Err(AugmentError::TooFewPoses { got: 1, .. })
        ));
    }
}
