//! Laparoscopic instruments: a dark shaft, a metal wrist and two jaws, sampled as surface points.

use nalgebra::Vector3;
use rand::Rng;

use super::shading::{Sampler, Surfel};

/// One instrument, described from its tip (the midpoint of the jaw ends) back to its port.
#[derive(Debug, Clone)]
pub struct Instrument {
    /// Joint where the jaws meet the wrist (mm, world).
    pub joint: Vector3<f32>,
    /// Unit vector from the jaws towards the port (up and outwards).
    pub axis: Vector3<f32>,
    /// Shaft radius (mm).
    pub radius: f32,
    /// Jaw length (mm).
    pub jaw_length: f32,
    /// Half opening angle of the jaws (rad).
    pub opening: f32,
    /// Unit vector along which the jaws open (perpendicular to `axis`).
    pub open_dir: Vector3<f32>,
}

/// Length of the metal wrist behind the jaws (mm).
const WRIST_MM: f32 = 6.0;
/// Length of shaft generated behind the wrist (mm): enough to leave any view near the tips.
const SHAFT_MM: f32 = 55.0;

impl Instrument {
    /// An instrument whose tip is at `tip` and whose shaft rises towards its port along the
    /// horizontal unit direction `horizontal`.
    pub fn random(rng: &mut impl Rng, tip: Vector3<f32>, horizontal: Vector3<f32>) -> Self {
        let elevation: f32 = rng.random_range(30f32..55.0).to_radians();
        let axis = (horizontal * elevation.cos() + Vector3::z() * elevation.sin()).normalize();
        let jaw_length = rng.random_range(7.0..11.0);
        let opening = rng.random_range(4f32..28.0).to_radians();
        let roll: f32 = rng.random_range(0.0..std::f32::consts::TAU);
        let (u, v) = perpendiculars(&axis);
        let open_dir = u * roll.cos() + v * roll.sin();
        let radius = rng.random_range(2.5..4.0);
        // Place the joint so the midpoint of the jaw ends lands on `tip`.
        let joint = tip + axis * (jaw_length * opening.cos());
        Self {
            joint,
            axis,
            radius,
            jaw_length,
            opening,
            open_dir,
        }
    }

    /// Midpoint of the two jaw ends: the point an expert keeps in view.
    pub fn tip(&self) -> Vector3<f32> {
        self.joint - self.axis * (self.jaw_length * self.opening.cos())
    }

    /// Samples the instrument's surfaces at `density` points/mm².
    pub fn sample(&self, rng: &mut impl Rng, density: f32, out: &mut Sampler) {
        let (u, v) = perpendiculars(&self.axis);
        let metal = [178.0, 178.0, 184.0];
        let dark = [42.0, 42.0, 48.0];
        let wrist_end = self.joint + self.axis * WRIST_MM;
        self.cylinder(rng, self.joint, WRIST_MM, (u, v), density, metal, out);
        self.cylinder(rng, wrist_end, SHAFT_MM, (u, v), density, dark, out);
        for side in [-1.0f32, 1.0] {
            let dir =
                (-self.axis * self.opening.cos() + self.open_dir * side * self.opening.sin()).normalize();
            self.jaw(rng, dir, density, out);
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn cylinder(
        &self,
        rng: &mut impl Rng,
        start: Vector3<f32>,
        length: f32,
        (u, v): (Vector3<f32>, Vector3<f32>),
        density: f32,
        albedo: [f32; 3],
        out: &mut Sampler,
    ) {
        let circumference = std::f32::consts::TAU * self.radius;
        out.jittered_grid(rng, length, circumference, density, |t, s| {
            let angle = s / self.radius;
            let n = u * angle.cos() + v * angle.sin();
            Surfel {
                position: start + self.axis * t + n * self.radius,
                normal: n,
                albedo,
                shininess: 30.0,
            }
        });
    }

    fn jaw(&self, rng: &mut impl Rng, dir: Vector3<f32>, density: f32, out: &mut Sampler) {
        // A slim box along `dir`: `width` across the opening plane, `thickness` within it.
        let across = dir.cross(&self.open_dir).normalize();
        let within = across.cross(&dir).normalize();
        let width = self.radius * 1.1;
        let thickness = 1.2f32;
        let albedo = [150.0, 150.0, 156.0];
        let faces = [
            (across, within, width * 0.5, thickness),
            (-across, within, width * 0.5, thickness),
            (within, across, thickness * 0.5, width),
            (-within, across, thickness * 0.5, width),
        ];
        for (n, tangent, offset, extent) in faces {
            out.jittered_grid(rng, self.jaw_length, extent, density, |t, s| {
                // Taper towards the jaw end, like a real grasper.
                let taper = 1.0 - 0.45 * t / self.jaw_length;
                let p = self.joint + dir * t + n * (offset * taper) + tangent * ((s - extent * 0.5) * taper);
                Surfel {
                    position: p,
                    normal: n,
                    albedo,
                    shininess: 40.0,
                }
            });
        }
    }
}

/// Two unit vectors completing `a` to an orthonormal frame.
pub fn perpendiculars(a: &Vector3<f32>) -> (Vector3<f32>, Vector3<f32>) {
    let helper = if a.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = a.cross(&helper).normalize();
    (u, a.cross(&u))
}
