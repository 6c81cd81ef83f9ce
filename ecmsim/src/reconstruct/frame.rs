//! One RGB-D frame as camera-frame points: back-projection with validity masks, normals from the
//! depth map, and the image pyramid ICP runs coarse to fine on.

use nalgebra::Vector3;

use crate::camera::Intrinsics;

/// A frame's valid pixels as points in its camera frame (mm), with colours and normals.
#[derive(Debug, Clone, Default)]
pub struct FramePoints {
    /// Camera-frame positions.
    pub positions: Vec<Vector3<f64>>,
    /// Unit normals facing the camera (zero where none could be estimated).
    pub normals: Vec<Vector3<f64>>,
    /// Colours.
    pub colors: Vec<[u8; 3]>,
    /// Pixel (x, y) of each point.
    pub pixels: Vec<(u32, u32)>,
}

impl FramePoints {
    /// No points, room for `n` (a frame's pushes would otherwise copy its vectors as they grow).
    pub fn with_capacity(n: usize) -> FramePoints {
        FramePoints {
            positions: Vec::with_capacity(n),
            normals: Vec::with_capacity(n),
            colors: Vec::with_capacity(n),
            pixels: Vec::with_capacity(n),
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

    /// The points on pixels whose coordinates are multiples of `stride` (a coarse level).
    pub fn every(&self, stride: u32) -> FramePoints {
        let mut out = FramePoints::with_capacity(self.len() / (stride * stride) as usize + 1);
        for i in 0..self.len() {
            let (x, y) = self.pixels[i];
            if x % stride == 0 && y % stride == 0 && self.normals[i] != Vector3::zeros() {
                out.positions.push(self.positions[i]);
                out.normals.push(self.normals[i]);
                out.colors.push(self.colors[i]);
                out.pixels.push(self.pixels[i]);
            }
        }
        out
    }
}

/// Whether pixel `i` has a measurement: depth in `[near, far]` (mm) that the mask does not
/// exclude. Back-projection and the view check's depth maps share this rule.
#[inline]
pub fn measured(depth: &[f32], mask: Option<&[bool]>, near: f64, far: f64, i: usize) -> bool {
    let z = f64::from(depth[i]);
    z >= near && z <= far && !mask.is_some_and(|m| m[i])
}

/// Back-projects the pixels with depth in `[near, far]` (mm) that the mask does not exclude.
/// A normal is the cross product of central differences, where all four neighbours are valid and
/// within `edge_mm` of the pixel in depth (no normal across occlusion edges).
pub fn back_project(
    k: &Intrinsics,
    rgb: &[u8],
    depth: &[f32],
    mask: Option<&[bool]>,
    near: f64,
    far: f64,
    edge_mm: f64,
) -> FramePoints {
    let (w, h) = (k.width as usize, k.height as usize);
    let valid = |i: usize| measured(depth, mask, near, far, i);
    // Each pixel's ray, once: a point is then three multiplications, and a normal needs four.
    let rx: Vec<f64> = (0..w).map(|x| (x as f64 - k.cx) / k.fx).collect();
    let ry: Vec<f64> = (0..h).map(|y| (y as f64 - k.cy) / k.fy).collect();
    let point = |x: usize, y: usize| {
        let z = f64::from(depth[y * w + x]);
        Vector3::new(rx[x] * z, ry[y] * z, z)
    };
    let mut out = FramePoints::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !valid(i) {
                continue;
            }
            let p = point(x, y);
            let mut normal = Vector3::zeros();
            if x > 0 && y > 0 && x + 1 < w && y + 1 < h {
                let near_enough = [i - 1, i + 1, i - w, i + w]
                    .iter()
                    .all(|&j| valid(j) && (f64::from(depth[j]) - p.z).abs() <= edge_mm);
                if near_enough {
                    let n = (point(x + 1, y) - point(x - 1, y)).cross(&(point(x, y + 1) - point(x, y - 1)));
                    if let Some(n) = n.try_normalize(1e-12) {
                        // Facing the camera (towards −p).
                        normal = if n.dot(&p) > 0.0 { -n } else { n };
                    }
                }
            }
            out.positions.push(p);
            out.normals.push(normal);
            out.colors.push([rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]]);
            out.pixels.push((x as u32, y as u32));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plane_back_projects_with_its_normal_and_masks_and_ranges_apply() {
        let k = Intrinsics {
            fx: 10.0,
            fy: 10.0,
            cx: 4.5,
            cy: 3.5,
            width: 10,
            height: 8,
        };
        let mut depth = vec![50.0f32; 80];
        depth[0] = 0.0;
        depth[1] = 300.0;
        let mut mask = vec![false; 80];
        mask[2] = true;
        let f = back_project(&k, &[7; 240], &depth, Some(&mask), 1.0, 250.0, 2.0);
        assert_eq!(f.len(), 77);
        let centre = f.pixels.iter().position(|&p| p == (4, 4)).unwrap();
        assert!((f.positions[centre] - Vector3::new(-0.5 * 5.0, 0.5 * 5.0, 50.0)).norm() < 1e-9);
        assert!((f.normals[centre] - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        // The border has no normal and so is not on any ICP level.
        assert_eq!(f.every(1).len(), (10 - 2) * (8 - 2) - 2);
    }
}
