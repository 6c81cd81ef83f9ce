//! Multi-view consistency of a fused cloud. A stereo matcher's wrong disparities survive its own
//! checks in a few places (a repeated texture, an instrument's border, the padded band), and
//! fusion would keep them as points floating before or behind the surface. Each of them comes
//! from one frame's mistake, which the other frames do not repeat: projected into the depth maps
//! of the other kept frames, a true point lands on their measured surface, and a wrong one lands
//! off it, often in front of a surface that frame saw through it. The check keeps a point only
//! when at least a fraction `min_agreement` of the depth maps held agree with it.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::camera::Intrinsics;
use crate::pose::Pose;

/// `ViewCheck::min_agreement` for stereo clips: of the fractions put to `val` (0.35 to 0.8), the
/// one under which the image-only servo succeeds most often on the scenes reconstructed
/// (docs/experiments/2026-12-24-stereo-view-check.md).
pub const STEREO_MIN_AGREEMENT: f64 = 0.65;

/// Settings of the check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewCheck {
    /// Fraction of the depth maps held that must agree with a point (the frames it came from
    /// among them, and at least one) for it to stay; 0 turns the check off and keeps no depth
    /// maps. A fraction rather than a count, so that a long clip asks as much as a short one.
    pub min_agreement: f64,
    /// A depth map agrees with a point within `max(tolerance_mm, tolerance_rel · depth)`.
    pub tolerance_mm: f64,
    /// See `tolerance_mm`.
    pub tolerance_rel: f64,
    /// Depth maps kept for the check at most, spread evenly over the kept frames, so that a long
    /// clip's memory stays bounded (64 maps of 640×480 are 79 MB).
    pub max_views: usize,
}

impl Default for ViewCheck {
    fn default() -> Self {
        ViewCheck {
            min_agreement: 0.0,
            tolerance_mm: 0.3,
            tolerance_rel: 0.02,
            max_views: 64,
        }
    }
}

/// One kept frame's depth map and pose.
struct View {
    camera_from_world: Pose,
    depth_mm: Vec<f32>,
}

/// The depth maps of the kept frames, thinned to at most `max_views`: every `stride`-th kept
/// frame, the stride doubling (and every other map dropped) whenever the set would overflow.
pub struct ViewSet {
    views: Vec<View>,
    stride: usize,
    offered: usize,
    max: usize,
}

impl ViewSet {
    /// An empty set that keeps at most `max_views` maps (at least 2).
    pub fn new(max_views: usize) -> ViewSet {
        ViewSet {
            views: Vec::new(),
            stride: 1,
            offered: 0,
            max: max_views.max(2),
        }
    }

    /// Offers the next kept frame's depth (mm, 0 = none) and `world_from_camera` pose.
    pub fn offer(&mut self, world_from_camera: &Pose, depth_mm: &[f32]) {
        let i = self.offered;
        self.offered += 1;
        if !i.is_multiple_of(self.stride) {
            return;
        }
        if self.views.len() == self.max {
            // Keep the maps of frames 0, 2·stride, 4·stride, …: the same spacing as from now on.
            let mut k = 0usize;
            self.views.retain(|_| {
                k += 1;
                (k - 1).is_multiple_of(2)
            });
            self.stride *= 2;
            if !i.is_multiple_of(self.stride) {
                return;
            }
        }
        self.views.push(View {
            camera_from_world: world_from_camera.inverse(),
            depth_mm: depth_mm.to_vec(),
        });
    }

    /// Maps that must agree with a point for it to stay: `fraction` of those held, rounded up,
    /// and at least one.
    pub fn needed(&self, fraction: f64) -> usize {
        ((fraction * self.views.len() as f64 - 1e-9).ceil() as usize).max(1)
    }

    /// Maps held.
    pub fn len(&self) -> usize {
        self.views.len()
    }

    /// True when no map is held.
    pub fn is_empty(&self) -> bool {
        self.views.is_empty()
    }

    /// Which of `positions` (world, mm) at least `check.min_agreement` of the maps held agree
    /// with: projected to the nearest pixel, a point agrees with a map whose depth there is
    /// within the tolerance of the point's own. A pixel without depth, or outside the image, is no
    /// evidence either way.
    pub fn agreed(&self, positions: &[Vector3<f64>], k: &Intrinsics, check: &ViewCheck) -> Vec<bool> {
        let (w, h) = (k.width as usize, k.height as usize);
        let need = self.needed(check.min_agreement);
        positions
            .par_iter()
            .map(|p| {
                let mut agree = 0;
                for v in &self.views {
                    let c = v.camera_from_world * nalgebra::Point3::from(*p);
                    if c.z <= 0.0 {
                        continue;
                    }
                    let u = (k.fx * c.x / c.z + k.cx).round();
                    let r = (k.fy * c.y / c.z + k.cy).round();
                    if u < 0.0 || r < 0.0 || u >= w as f64 || r >= h as f64 {
                        continue;
                    }
                    let d = f64::from(v.depth_mm[r as usize * w + u as usize]);
                    if d > 0.0 && (c.z - d).abs() <= check.tolerance_mm.max(check.tolerance_rel * d) {
                        agree += 1;
                        if agree >= need {
                            return true;
                        }
                    }
                }
                agree >= need
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn camera() -> Intrinsics {
        Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 31.5,
            cy: 23.5,
            width: 64,
            height: 48,
        }
    }

    /// A camera `x` mm along the world's x axis looking down +z at a plane 50 mm away.
    fn view_of_plane(x: f64) -> (Pose, Vec<f32>) {
        let pose = Pose::from_parts(Translation3::new(x, 0.0, 0.0), UnitQuaternion::identity());
        (pose, vec![50.0; 64 * 48])
    }

    #[test]
    fn points_on_the_surface_agree_and_floating_ones_do_not() {
        let mut set = ViewSet::new(8);
        for x in [0.0, 1.0, 2.0] {
            let (pose, depth) = view_of_plane(x);
            set.offer(&pose, &depth);
        }
        let check = ViewCheck {
            min_agreement: 0.5, // two of the three maps
            ..ViewCheck::default()
        };
        let points = [
            Vector3::new(0.5, 0.2, 50.2),  // on the plane, within 0.3 mm
            Vector3::new(0.5, 0.2, 45.0),  // 5 mm in front of it
            Vector3::new(0.5, 0.2, 56.0),  // behind it
            Vector3::new(80.0, 0.0, 50.0), // outside every view
        ];
        assert_eq!(
            set.agreed(&points, &camera(), &check),
            [true, false, false, false]
        );
        // Maps without depth where the point projects are no evidence: of eight, three measure it.
        let mut holes = ViewSet::new(8);
        for i in 0..8 {
            let (pose, mut depth) = view_of_plane(f64::from(i) * 0.25);
            if i >= 3 {
                depth.fill(0.0);
            }
            holes.offer(&pose, &depth);
        }
        let three = ViewCheck {
            min_agreement: 3.0 / 8.0,
            ..check
        };
        assert_eq!(holes.agreed(&points[..1], &camera(), &three), [true]);
        let four = ViewCheck {
            min_agreement: 0.5,
            ..check
        };
        assert_eq!(holes.agreed(&points[..1], &camera(), &four), [false]);
    }

    #[test]
    fn the_fraction_asks_as_much_of_a_short_clip_as_of_a_long_one() {
        let mut set = ViewSet::new(8);
        assert_eq!(set.needed(0.5), 1, "at least one map, even of none");
        for x in [0.0, 1.0, 2.0, 3.0] {
            let (pose, mut depth) = view_of_plane(x);
            if x > 1.5 {
                depth.fill(40.0); // two maps that disagree
            }
            set.offer(&pose, &depth);
        }
        assert_eq!(
            [0.01, 0.25, 0.5, 0.6, 1.0].map(|f| set.needed(f)),
            [1, 1, 2, 3, 4]
        );
        let half = ViewCheck {
            min_agreement: 0.5,
            ..ViewCheck::default()
        };
        let most = ViewCheck {
            min_agreement: 0.75,
            ..half
        };
        // Two of four maps measure each surface.
        let on_plane = [Vector3::new(1.5, 0.0, 50.0)];
        let on_the_other_surface = [Vector3::new(1.5, 0.0, 40.0)];
        assert_eq!(set.agreed(&on_plane, &camera(), &half), [true]);
        assert_eq!(set.agreed(&on_the_other_surface, &camera(), &half), [true]);
        assert_eq!(set.agreed(&on_plane, &camera(), &most), [false]);
    }

    #[test]
    fn the_tolerance_grows_with_depth() {
        let mut set = ViewSet::new(4);
        let (pose, depth) = view_of_plane(0.0);
        set.offer(&pose, &depth);
        let check = ViewCheck {
            min_agreement: 1.0,
            tolerance_mm: 0.3,
            tolerance_rel: 0.02,
            max_views: 4,
        };
        // 2 % of 50 mm is 1 mm.
        let near = [Vector3::new(0.0, 0.0, 50.9), Vector3::new(0.0, 0.0, 51.2)];
        assert_eq!(set.agreed(&near, &camera(), &check), [true, false]);
    }

    #[test]
    fn a_long_clip_keeps_evenly_spaced_maps_within_the_bound() {
        let mut set = ViewSet::new(4);
        let mut kept = Vec::new();
        for i in 0..11 {
            let (pose, depth) = view_of_plane(i as f64);
            set.offer(&pose, &depth);
            kept = set
                .views
                .iter()
                .map(|v| -v.camera_from_world.translation.x)
                .collect::<Vec<_>>();
            assert!(set.len() <= 4);
        }
        // Strides 1 → 2 → 4: frames 0, 4 and 8 remain.
        assert_eq!(kept, [0.0, 4.0, 8.0]);
    }
}
