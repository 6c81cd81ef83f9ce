//! Rectified stereo clips in the layout of the SCARED dataset (the MICCAI 2019 endoscopic stereo
//! challenge: da Vinci Xi clips, rectified frames in `data/left_finalpass` and
//! `data/right_finalpass`, calibration in OpenCV's `endoscope_calibration.yaml`), so that
//! `ecmsim reconstruct --stereo` is tested on the data it is meant for without a download
//! (docs/rgbd.md, "Stereo clips"):
//!
//! ```text
//! DIR/endoscope_calibration.yaml   OpenCV FileStorage: M1 D1 M2 D2 R T (mm), image_width/height
//! DIR/data/left_finalpass/<k>.png  rectified left image of frame k (6 digits, from 000000)
//! DIR/data/right_finalpass/<k>.png rectified right image
//! DIR/stereo.txt                   "timestamp data/left_finalpass/<k>.png data/right_finalpass/<k>.png"
//! DIR/groundtruth.txt              the left camera's path, TUM (world_from_camera, metres)
//! ```
//!
//! A rectified pair's calibration is M1 = M2 = K, no distortion, R = I and T = (−B, 0, 0):
//! OpenCV's `T` takes left-camera points to right-camera ones, and the right camera sits B mm
//! along the left one's x axis.
//!
//! Optional image noise (`ImageNoise`) makes the pair fail the way a laparoscope's does: sensor
//! noise independent in the two cameras, and specular highlights. The light sits between the two
//! lenses, so a highlight lies on a different surface point in each view, and its disparity is
//! not the surface's: a matcher must reject it, not fuse it.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Translation3, Vector3};
use rand::SeedableRng;
use rand_pcg::Pcg64;

use super::noise::normal;
use super::{RgbdError, write_groundtruth};
use crate::camera::Intrinsics;
use crate::episode::mix;
use crate::pose::Pose;
use crate::render::{Renderer, RgbdBatch};
use crate::scene::Scene;

/// Folder of the left images, under the clip.
pub const LEFT_DIR: &str = "data/left_finalpass";
/// Folder of the right images.
pub const RIGHT_DIR: &str = "data/right_finalpass";
/// The calibration file's name (SCARED's).
pub const CALIBRATION_FILE: &str = "endoscope_calibration.yaml";

/// Image noise of a stereo laparoscope (defaults: an 8-bit sensor in the dim light of an
/// abdomen, wet tissue).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageNoise {
    /// Sensor noise, standard deviation in 8-bit levels, per channel and camera.
    pub sensor_sigma: f64,
    /// Peak brightness a highlight adds (8-bit levels; saturates at 255).
    pub specular_gain: f64,
    /// Blinn–Phong exponent: the larger, the smaller the highlights.
    pub shininess: f64,
    /// Seed (frame k of camera c draws from `(seed, k, c)`).
    pub seed: u64,
}

impl Default for ImageNoise {
    fn default() -> Self {
        ImageNoise {
            sensor_sigma: 2.0,
            specular_gain: 300.0,
            shininess: 1500.0,
            seed: 0,
        }
    }
}

impl ImageNoise {
    /// Adds highlights and sensor noise to one camera's image. `depth` (mm, 0 = none) is that
    /// camera's; `light` is the light's position in its frame (mm).
    pub fn apply(
        &self,
        rgb: &mut [u8],
        depth: &[f32],
        k: &Intrinsics,
        light: Vector3<f64>,
        frame: u64,
        camera: u64,
    ) {
        let (w, h) = (k.width as usize, k.height as usize);
        assert_eq!(depth.len(), w * h, "depth must be of the intrinsics' size");
        assert_eq!(rgb.len(), 3 * w * h, "rgb must be of the intrinsics' size");
        let point = |x: usize, y: usize| {
            let z = f64::from(depth[y * w + x]);
            Vector3::new((x as f64 - k.cx) * z / k.fx, (y as f64 - k.cy) * z / k.fy, z)
        };
        // Normals from differences three pixels apart: a splat render's depth is rough at one.
        const R: usize = 3;
        let mut rng = Pcg64::seed_from_u64(mix(mix(self.seed, frame), camera));
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let mut spec = 0.0;
                let inside = x >= R && y >= R && x + R < w && y + R < h;
                if inside && depth[i] > 0.0 {
                    let (l, r, u, d) = (point(x - R, y), point(x + R, y), point(x, y - R), point(x, y + R));
                    if [l.z, r.z, u.z, d.z].iter().all(|&z| z > 0.0) {
                        let p = point(x, y);
                        let mut n = (r - l).cross(&(d - u));
                        let to_camera = -p;
                        if n.dot(&to_camera) < 0.0 {
                            n = -n;
                        }
                        if let (Some(n), Some(v), Some(l)) = (
                            n.try_normalize(1e-12),
                            to_camera.try_normalize(1e-12),
                            (light - p).try_normalize(1e-12),
                        ) && let Some(half) = (v + l).try_normalize(1e-12)
                        {
                            spec = self.specular_gain * n.dot(&half).max(0.0).powf(self.shininess);
                        }
                    }
                }
                for c in 0..3 {
                    let v = f64::from(rgb[3 * i + c]) + spec + self.sensor_sigma * normal(&mut rng);
                    rgb[3 * i + c] = v.round().clamp(0.0, 255.0) as u8;
                }
            }
        }
    }
}

/// `endoscope_calibration.yaml` of a rectified pair with camera `k` and baseline `baseline_mm`,
/// in OpenCV's FileStorage YAML (what `cv2.FileStorage` reads).
pub fn calibration_yaml(k: &Intrinsics, baseline_mm: f64) -> String {
    let matrix = |rows: usize, cols: usize, data: &[f64]| {
        let values: Vec<String> = data.iter().map(|v| format!("{v:.9e}")).collect();
        format!(
            "!!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {} ]\n",
            values.join(", ")
        )
    };
    let m = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0];
    let mut s = String::from("%YAML:1.0\n---\n");
    let _ = writeln!(s, "image_width: {}", k.width);
    let _ = writeln!(s, "image_height: {}", k.height);
    for (name, rows, cols, data) in [
        ("M1", 3, 3, &m[..]),
        ("D1", 1, 5, &[0.0; 5][..]),
        ("M2", 3, 3, &m[..]),
        ("D2", 1, 5, &[0.0; 5][..]),
        ("R", 3, 3, &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0][..]),
        ("T", 3, 1, &[-baseline_mm, 0.0, 0.0][..]),
    ] {
        let _ = write!(s, "{name}: {}", matrix(rows, cols, data));
    }
    s
}

/// The right camera of a rectified pair whose left camera is `left`: `baseline_mm` along its x.
pub fn right_camera(left: &Pose, baseline_mm: f64) -> Pose {
    left * Translation3::new(baseline_mm, 0.0, 0.0)
}

/// Renders `scene`'s expert trajectory as a rectified stereo pair (the trajectory's poses are
/// the left camera's) with `renderer` (its size), adds `noise` to the images if given, and
/// writes the clip to `dir`. Returns the number of frames.
pub fn write_stereo_clip(
    scene: &Scene,
    renderer: &mut dyn Renderer,
    baseline_mm: f64,
    noise: Option<&ImageNoise>,
    dir: &Path,
) -> Result<usize, RgbdError> {
    if !(baseline_mm.is_finite() && baseline_mm > 0.0) {
        return Err(RgbdError::Image {
            path: dir.to_owned(),
            message: format!("the baseline must be a positive number of mm, not {baseline_mm}"),
        });
    }
    let (w, h) = renderer.size();
    let (slot, k) = super::render::add_clip_scene(scene, renderer, dir)?;
    let render_err = super::render::render_error(dir);
    for sub in [LEFT_DIR, RIGHT_DIR] {
        let p = dir.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| RgbdError::io(&p, e))?;
    }
    let poses = &scene.trajectory.poses;
    let mut list = String::from("# rectified stereo pairs\n# timestamp left right\n");
    let mut batch = RgbdBatch::default();
    // The light between the lenses: +B/2 along x from the left camera, −B/2 from the right.
    let lights = [
        Vector3::new(0.5 * baseline_mm, 0.0, 0.0),
        Vector3::new(-0.5 * baseline_mm, 0.0, 0.0),
    ];
    for (c, chunk) in poses.chunks(16).enumerate() {
        // Left views then right views, one render call.
        let cameras: Vec<Pose> = chunk
            .iter()
            .copied()
            .chain(chunk.iter().map(|p| right_camera(p, baseline_mm)))
            .collect();
        let views = super::scene_views(scene, slot, &cameras, w, h);
        renderer.render(&views, &mut batch).map_err(render_err)?;
        for f in 0..chunk.len() {
            let frame = c * 16 + f;
            let name = format!("{frame:06}.png");
            for (side, sub) in [LEFT_DIR, RIGHT_DIR].iter().enumerate() {
                let v = f + side * chunk.len();
                let mut rgb = batch.rgb_frame(v).to_vec();
                if let Some(n) = noise {
                    n.apply(
                        &mut rgb,
                        batch.depth_frame(v),
                        &k,
                        lights[side],
                        frame as u64,
                        side as u64,
                    );
                }
                let path = dir.join(sub).join(&name);
                crate::picture::write_rgb_png(&path, w, h, &rgb).map_err(|e| RgbdError::io(&path, e))?;
            }
            let t = scene.trajectory.timestamps[frame];
            let _ = writeln!(list, "{t:.6} {LEFT_DIR}/{name} {RIGHT_DIR}/{name}");
        }
    }
    for (file, text) in [
        ("stereo.txt", list),
        (CALIBRATION_FILE, calibration_yaml(&k, baseline_mm)),
    ] {
        let p = dir.join(file);
        std::fs::write(&p, text).map_err(|e| RgbdError::io(&p, e))?;
    }
    write_groundtruth(&dir.join("groundtruth.txt"), &scene.trajectory)?;
    Ok(poses.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbd::test_camera as camera;

    #[test]
    fn the_right_camera_is_a_baseline_along_the_left_ones_x_axis() {
        let left = Pose::from_parts(
            Translation3::new(1.0, 2.0, 3.0),
            nalgebra::UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
        );
        let right = right_camera(&left, 5.0);
        assert_eq!(right.rotation, left.rotation);
        let offset = right.translation.vector - left.translation.vector;
        assert!((offset - left.rotation * Vector3::new(5.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn highlights_sit_where_the_surface_mirrors_the_light_into_each_camera() {
        // A plane facing the cameras at 50 mm: the highlight is where its normal bisects the
        // directions to the light and to the camera — under the light's midpoint with the
        // camera, a quarter baseline from each camera's optical axis, so not at the same pixel
        // column in the two views.
        let k = camera(81, 41);
        let depth = vec![50.0f32; 81 * 41];
        let noise = ImageNoise {
            sensor_sigma: 0.0,
            shininess: 2000.0,
            ..ImageNoise::default()
        };
        let shade = |noise: &ImageNoise, light: Vector3<f64>| {
            let mut rgb = vec![100u8; 3 * 81 * 41];
            noise.apply(&mut rgb, &depth, &k, light, 0, 0);
            rgb
        };
        // Below saturation, the peak is one pixel.
        let dim = ImageNoise {
            specular_gain: 100.0,
            ..noise
        };
        let brightest = |light: Vector3<f64>| {
            let rgb = shade(&dim, light);
            let (i, _) = rgb
                .iter()
                .enumerate()
                .step_by(3)
                .max_by_key(|&(_, v)| *v)
                .unwrap();
            (i / 3 % 81, i / 3 / 81)
        };
        let baseline = 20.0;
        let ((left_x, left_y), (right_x, _)) = (
            brightest(Vector3::new(0.5 * baseline, 0.0, 0.0)),
            brightest(Vector3::new(-0.5 * baseline, 0.0, 0.0)),
        );
        assert_eq!(left_y, 20);
        let peak = shade(&noise, Vector3::new(0.5 * baseline, 0.0, 0.0));
        assert_eq!(peak[3 * (20 * 81 + 50)], 255, "saturated at the default gain");
        // +B/4 mm at 50 mm with f = 100 px: 10 px right of centre (40) in the left view.
        assert_eq!((left_x, right_x), (50, 30));
        // Without highlights or noise, the image is untouched.
        let none = ImageNoise {
            sensor_sigma: 0.0,
            specular_gain: 0.0,
            ..noise
        };
        let mut rgb = vec![100u8; 3 * 81 * 41];
        none.apply(&mut rgb, &depth, &k, Vector3::zeros(), 0, 0);
        assert!(rgb.iter().all(|&v| v == 100));
    }

    #[test]
    fn sensor_noise_has_its_sigma_and_differs_between_the_cameras() {
        let k = camera(64, 64);
        let depth = vec![0.0f32; 64 * 64];
        let noise = ImageNoise {
            specular_gain: 0.0,
            ..ImageNoise::default()
        };
        let draw = |camera: u64| {
            let mut rgb = vec![128u8; 3 * 64 * 64];
            noise.apply(&mut rgb, &depth, &k, Vector3::zeros(), 7, camera);
            rgb
        };
        let (a, b) = (draw(0), draw(1));
        assert_ne!(a, b);
        assert_eq!(a, draw(0), "deterministic per frame and camera");
        let sd = (a.iter().map(|&v| (f64::from(v) - 128.0).powi(2)).sum::<f64>() / a.len() as f64).sqrt();
        // Rounding to levels adds 1/12 to the variance.
        assert!((sd - (4.0f64 + 1.0 / 12.0).sqrt()).abs() < 0.05, "{sd}");
    }

    #[test]
    fn the_calibration_is_opencv_filestorage_yaml_of_a_rectified_pair() {
        let y = calibration_yaml(&camera(320, 256), 5.0);
        assert!(y.starts_with("%YAML:1.0\n---\n"));
        assert!(y.contains("image_width: 320\nimage_height: 256\n"));
        assert!(y.contains("T: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ -5.000000000e0, 0.000000000e0, 0.000000000e0 ]"));
        for key in ["M1", "D1", "M2", "D2", "R"] {
            assert!(y.contains(&format!("\n{key}: !!opencv-matrix")), "{key}");
        }
    }
}
