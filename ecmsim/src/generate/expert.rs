//! How a surgeon's hand brings the camera to the final view (curved path, uneven speed, tremor
//! that settles at the end). The final view itself is the view rule's fixed point (`goal`).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;

use super::normal;
use crate::pose::{Pose, interpolate};
use crate::trajectory::Trajectory;

/// The camera never starts closer than this to the tissue below it (mm).
pub const MIN_START_CLEARANCE_MM: f64 = 30.0;
/// Start poses drawn before a scene's motion counts as impossible (and the scene is redrawn).
const MAX_START_DRAWS: usize = 2000;

/// Parameters of one raw expert trajectory.
#[derive(Debug, Clone, Copy)]
pub struct MotionStyle {
    /// Straight-line distance from start to end (mm).
    pub distance_mm: f64,
    /// Duration (s).
    pub duration_s: f64,
    /// Frame rate (Hz).
    pub frame_rate: f64,
    /// Positional tremor per frame (mm, 1 σ per axis).
    pub tremor_mm: f64,
    /// Angular tremor per frame (rad, 1 σ per axis).
    pub tremor_rad: f64,
}

/// A raw trajectory ending at `end`: it starts `distance_mm` away (mostly sideways in the end
/// view's image plane, the rest in depth) with a few degrees of orientation offset, follows a
/// curved path with a minimum-jerk speed profile warped to be uneven, and carries tremor that
/// fades out as the camera settles (the final frame is the goal itself). `accept_start` says
/// whether a start pose is usable (clear of the tissue, goal content in view); others are redrawn.
pub fn raw_trajectory(
    rng: &mut impl Rng,
    end: &Pose,
    style: &MotionStyle,
    mut accept_start: impl FnMut(&Pose) -> bool,
) -> Option<Trajectory> {
    let mut tries = 0;
    let start = loop {
        tries += 1;
        if tries > MAX_START_DRAWS {
            return None;
        }
        let d = Vector3::new(normal(rng) as f64, normal(rng) as f64, 0.6 * normal(rng) as f64);
        if d.norm() < 1e-6 {
            continue;
        }
        let offset_cam = d.normalize() * style.distance_mm;
        let centre = end * nalgebra::Point3::from(offset_cam);
        let axis = Vector3::new(normal(rng) as f64, normal(rng) as f64, normal(rng) as f64);
        let angle = rng.random_range(3f64..10.0).to_radians();
        let rot = UnitQuaternion::from_scaled_axis(axis.normalize() * angle);
        let start = Isometry3::from_parts(Translation3::from(centre.coords), end.rotation * rot);
        if accept_start(&start) {
            break start;
        }
    };

    let frames = ((style.duration_s * style.frame_rate).round() as usize).max(4) + 1;
    // A bowed path: quadratic Bézier through a control point pushed sideways.
    let (p0, p2) = (start.translation.vector, end.translation.vector);
    let chord = p2 - p0;
    let side = chord
        .cross(&Vector3::new(
            normal(rng) as f64,
            normal(rng) as f64,
            normal(rng) as f64,
        ))
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::zeros);
    let p1 = (p0 + p2) * 0.5 + side * chord.norm() * rng.random_range(0.0..0.25);
    // Uneven speed: warp the time with a monotone wiggle before the min-jerk profile.
    let (wiggle, cycles) = (rng.random_range(0.0..0.6), rng.random_range(1.0..2.5f64));
    let mut t = Trajectory {
        timestamps: Vec::with_capacity(frames),
        poses: Vec::with_capacity(frames),
    };
    let t0 = rng.random_range(0.0..100.0f64);
    for f in 0..frames {
        let tau = f as f64 / (frames - 1) as f64;
        let k = std::f64::consts::TAU * cycles;
        let warped = (tau + wiggle * (k * tau).sin() / k).clamp(0.0, 1.0);
        let s = warped.powi(3) * (10.0 - 15.0 * warped + 6.0 * warped * warped);
        let pos = p0 * (1.0 - s).powi(2) + p1 * (2.0 * s * (1.0 - s)) + p2 * (s * s);
        let base = interpolate(&start, end, s);
        let settle = 1.0 - s;
        let tremor_t = Vector3::new(normal(rng) as f64, normal(rng) as f64, normal(rng) as f64)
            * (style.tremor_mm * settle);
        let tremor_r = Vector3::new(normal(rng) as f64, normal(rng) as f64, normal(rng) as f64)
            * (style.tremor_rad * settle);
        t.timestamps.push(t0 + f as f64 / style.frame_rate);
        t.poses.push(Isometry3::from_parts(
            Translation3::from(pos + tremor_t),
            base.rotation * UnitQuaternion::from_scaled_axis(tremor_r),
        ));
    }
    Some(t)
}
