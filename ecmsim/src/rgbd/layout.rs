//! Reading and writing the folder layout (module docs of `rgbd`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::png16;
use crate::camera::{Intrinsics, IntrinsicsError};
use crate::trajectory::{Trajectory, TrajectoryError};

/// TUM's depth scale: 5000 per metre.
pub const TUM_DEPTH_UNITS_PER_MM: f64 = 5.0;

/// Pairs an RGB and a depth frame, or a frame and a ground-truth pose, at most this far apart in
/// time (s) (associate.py's default `--max_difference`).
pub const MAX_ASSOCIATION_GAP_S: f64 = 0.02;

/// Millimetres (the project's unit) per metre (`groundtruth.txt`'s unit, as TUM defines it).
pub const MM_PER_M: f64 = 1000.0;

/// A `groundtruth.txt` with a position farther than this from the world origin, or a path whose
/// bounding box is longer than this on a side (m), is refused: every TUM RGB-D sequence stays
/// within a few metres of its motion-capture origin, and a file in millimetres (what ecmsim
/// wrote before it followed TUM) read as metres puts a laparoscope 50 mm from the tissue 50 m away.
pub const MAX_GROUNDTRUTH_EXTENT_M: f64 = 10.0;

/// Why a clip cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum RgbdError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A line of a list file (`rgb.txt`, `depth.txt`, `associations.txt`) is malformed.
    #[error("{path}:{line}: {message}")]
    List {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// `intrinsics.toml` is missing, malformed or invalid.
    #[error("{path}: {message}")]
    Intrinsics {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An image is not a PNG of the expected kind or size.
    #[error("{path}: {message}")]
    Image {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// No RGB frame pairs with any depth frame, or the clip is empty.
    #[error("{dir}: {message}")]
    Empty {
        /// The clip folder.
        dir: PathBuf,
        /// What was found.
        message: String,
    },
    /// The first frame with measurements has most of its depths outside `[near, far]`: the
    /// clip's depth scale (`depth_units_per_mm`) is likely wrong.
    #[error("{path} (frame {frame}): {message}")]
    DepthScale {
        /// The depth image.
        path: PathBuf,
        /// Its frame index.
        frame: usize,
        /// What was measured and what to check.
        message: String,
    },
    /// Too many frames were skipped for the reconstruction to be trusted; no scene is written.
    #[error("{dir}: {message}")]
    Frames {
        /// The clip folder.
        dir: PathBuf,
        /// How many were skipped, and the first few with their depth files and reasons.
        message: String,
    },
    /// The ground-truth trajectory is malformed.
    #[error(transparent)]
    Trajectory(#[from] TrajectoryError),
    /// `groundtruth.txt` parses, but not as metres: its positions are implausibly far apart.
    #[error("{path}: {message}")]
    GroundtruthUnits {
        /// The file.
        path: PathBuf,
        /// What was found, and what to check.
        message: String,
    },
}

impl RgbdError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> RgbdError {
        RgbdError::Io {
            path: path.to_owned(),
            source,
        }
    }

    /// The file an image or I/O error is about, and what is wrong with it: what a skipped
    /// frame's report names. `None` for the errors that are about the clip, not a frame's file.
    pub fn frame_file_problem(&self) -> Option<(&Path, String)> {
        match self {
            RgbdError::Io { path, source } => Some((path, source.to_string())),
            RgbdError::Image { path, message } => Some((path, message.clone())),
            _ => None,
        }
    }
}

/// Contents of `intrinsics.toml`: the camera of the clip's images and the depth PNGs' scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RgbdIntrinsics {
    /// PNG value of one millimetre of depth (TUM: 5, i.e. 5000 per metre).
    pub depth_units_per_mm: f64,
    /// Pinhole intrinsics of the images, at their size.
    pub intrinsics: Intrinsics,
}

impl RgbdIntrinsics {
    /// Reads and validates an `intrinsics.toml`.
    pub fn read(path: &Path) -> Result<RgbdIntrinsics, RgbdError> {
        let bad = |message: String| RgbdError::Intrinsics {
            path: path.to_owned(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| RgbdError::io(path, e))?;
        let k: RgbdIntrinsics = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
        k.intrinsics
            .validate()
            .map_err(|e: IntrinsicsError| bad(e.to_string()))?;
        if !(k.depth_units_per_mm.is_finite() && k.depth_units_per_mm > 0.0) {
            return Err(bad(format!(
                "depth_units_per_mm = {} must be positive (TUM's is 5: 5000 per metre)",
                k.depth_units_per_mm
            )));
        }
        Ok(k)
    }

    /// Writes it, with a comment saying how depth is read.
    pub fn write(&self, path: &Path) -> Result<(), RgbdError> {
        let body = toml::to_string(self).expect("intrinsics serialize");
        let text = format!("# depth_mm = depth PNG value / depth_units_per_mm; 0 = no measurement\n{body}");
        std::fs::write(path, text).map_err(|e| RgbdError::io(path, e))
    }
}

/// One frame of a clip: its RGB and depth images (and mask), with their timestamps.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipFrame {
    /// RGB timestamp (s).
    pub rgb_time: f64,
    /// RGB image.
    pub rgb: PathBuf,
    /// Depth timestamp (s).
    pub depth_time: f64,
    /// Depth image.
    pub depth: PathBuf,
    /// Mask image, if the clip has one for this frame.
    pub mask: Option<PathBuf>,
}

/// The images of one frame, all of the intrinsics' size.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameImages {
    /// RGB, H×W×3.
    pub rgb: Vec<u8>,
    /// Depth (mm, 0 = none), H×W.
    pub depth_mm: Vec<f32>,
    /// `true` = ignore the pixel, when the frame has a mask.
    pub mask: Option<Vec<bool>>,
}

/// An opened clip: its frames in time order, intrinsics and, if present, ground truth.
#[derive(Debug, Clone)]
pub struct RgbdClip {
    /// The clip folder.
    pub dir: PathBuf,
    /// Camera and depth scale.
    pub camera: RgbdIntrinsics,
    /// Associated frames, by time.
    pub frames: Vec<ClipFrame>,
    /// `groundtruth.txt`, when the clip has one, converted to mm (the file is in metres).
    pub groundtruth: Option<Trajectory>,
}

/// The `(timestamp, relative path)` rows of a TUM list file.
fn read_list(path: &Path, columns: usize) -> Result<Vec<Vec<String>>, RgbdError> {
    let text = std::fs::read_to_string(path).map_err(|e| RgbdError::io(path, e))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<String> = line.split_whitespace().map(String::from).collect();
        if fields.len() != columns {
            return Err(RgbdError::List {
                path: path.to_owned(),
                line: i + 1,
                message: format!("expected {columns} fields, found {}", fields.len()),
            });
        }
        for t in fields.iter().step_by(2) {
            if !t.parse::<f64>().is_ok_and(f64::is_finite) {
                return Err(RgbdError::List {
                    path: path.to_owned(),
                    line: i + 1,
                    message: format!("`{t}` is not a timestamp"),
                });
            }
        }
        rows.push(fields);
    }
    Ok(rows)
}

fn time(s: &str) -> f64 {
    s.parse().expect("checked by read_list")
}

/// Pairs timestamps of `first` with timestamps of `second` as TUM's associate.py does: the
/// candidate pairs at most `max_difference` (s) apart, closest first, each stamp used once.
/// Returns `(index in first, index in second)`, by `first`'s time. Neither list needs to be sorted.
pub fn associate(first: &[f64], second: &[f64], max_difference: f64) -> Vec<(usize, usize)> {
    let mut order: Vec<usize> = (0..second.len()).collect();
    order.sort_by(|&a, &b| second[a].total_cmp(&second[b]));
    let sorted: Vec<f64> = order.iter().map(|&j| second[j]).collect();
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (i, &t) in first.iter().enumerate() {
        let from = sorted.partition_point(|&s| s < t - max_difference);
        for (k, &s) in sorted.iter().enumerate().skip(from) {
            if s > t + max_difference {
                break;
            }
            candidates.push(((t - s).abs(), i, order[k]));
        }
    }
    // Closest pairs first, each stamp used once; ties by position, so the result is deterministic.
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut used_a, mut used_b) = (vec![false; first.len()], vec![false; second.len()]);
    let mut pairs = Vec::new();
    for (_, a, b) in candidates {
        if !used_a[a] && !used_b[b] {
            used_a[a] = true;
            used_b[b] = true;
            pairs.push((a, b));
        }
    }
    pairs.sort_by(|x, y| first[x.0].total_cmp(&first[y.0]).then(x.0.cmp(&y.0)));
    pairs
}

/// Reads a `groundtruth.txt` as TUM defines it (`timestamp tx ty tz qx qy qz qw`,
/// world_from_camera, translation in metres) into mm. A file whose positions are implausible in
/// metres (`MAX_GROUNDTRUTH_EXTENT_M`) is refused: it is likely in mm, as ecmsim once wrote it.
pub fn read_groundtruth(path: &Path) -> Result<Trajectory, RgbdError> {
    let mut t = Trajectory::read_tum(path)?;
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    let mut farthest: f64 = 0.0;
    for p in &t.poses {
        let v = p.translation.vector;
        farthest = farthest.max(v.norm());
        for k in 0..3 {
            lo[k] = lo[k].min(v[k]);
            hi[k] = hi[k].max(v[k]);
        }
    }
    let span = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
    if farthest > MAX_GROUNDTRUTH_EXTENT_M || span > MAX_GROUNDTRUTH_EXTENT_M {
        return Err(RgbdError::GroundtruthUnits {
            path: path.to_owned(),
            message: format!(
                "read in metres, as TUM defines groundtruth.txt, the camera is up to {farthest:.1} m from the \
                 origin and its path spans {span:.1} m (more than {MAX_GROUNDTRUTH_EXTENT_M} m): the file is \
                 likely in millimetres (ecmsim's `render --format tum-rgbd` wrote mm before it followed TUM); \
                 divide its tx ty tz by 1000, or render the clip again"
            ),
        });
    }
    for p in &mut t.poses {
        p.translation.vector *= MM_PER_M;
    }
    Ok(t)
}

/// Writes `trajectory` (mm) as a `groundtruth.txt` as TUM defines it: translation in metres.
pub fn write_groundtruth(path: &Path, trajectory: &Trajectory) -> Result<(), RgbdError> {
    use std::fmt::Write as _;
    let mut text = String::from(
        "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw (world_from_camera; tx ty tz in metres, as TUM \
         defines it)\n",
    );
    for (ts, p) in trajectory.timestamps.iter().zip(&trajectory.poses) {
        let (t, q) = crate::pose::pose_to_tum(p);
        let m = t.map(|c| c / MM_PER_M);
        // 12 decimals of a metre: a picometre, below the 9 decimals of a millimetre of a scene.
        writeln!(
            text,
            "{ts:.6} {:.12} {:.12} {:.12} {:.9} {:.9} {:.9} {:.9}",
            m[0], m[1], m[2], q[0], q[1], q[2], q[3]
        )
        .expect("writing to a String");
    }
    std::fs::write(path, text).map_err(|e| RgbdError::io(path, e))
}

impl RgbdClip {
    /// Opens a clip folder; `intrinsics` overrides `DIR/intrinsics.toml`.
    pub fn open(dir: &Path, intrinsics: Option<&Path>) -> Result<RgbdClip, RgbdError> {
        let k_path = intrinsics.map_or_else(|| dir.join("intrinsics.toml"), Path::to_owned);
        if intrinsics.is_none() && !k_path.exists() {
            // TUM's own sequences ship no intrinsics file: say where the camera goes.
            return Err(RgbdError::Intrinsics {
                path: k_path,
                message:
                    "not found: write the clip's camera there (docs/rgbd.md: [intrinsics] fx, fy, cx, cy, \
                          width, height and depth_units_per_mm), or name one with `--intrinsics FILE`"
                        .to_owned(),
            });
        }
        let camera = RgbdIntrinsics::read(&k_path)?;
        let assoc = dir.join("associations.txt");
        let pairs: Vec<(f64, String, f64, String)> = if assoc.exists() {
            read_list(&assoc, 4)?
                .into_iter()
                .map(|f| (time(&f[0]), f[1].clone(), time(&f[2]), f[3].clone()))
                .collect()
        } else {
            let as_pairs = |rows: Vec<Vec<String>>| -> Vec<(f64, String)> {
                rows.into_iter().map(|f| (time(&f[0]), f[1].clone())).collect()
            };
            let rgb = as_pairs(read_list(&dir.join("rgb.txt"), 2)?);
            let depth = as_pairs(read_list(&dir.join("depth.txt"), 2)?);
            let times = |v: &[(f64, String)]| v.iter().map(|(t, _)| *t).collect::<Vec<f64>>();
            associate(&times(&depth), &times(&rgb), MAX_ASSOCIATION_GAP_S)
                .into_iter()
                .map(|(d, r)| (r, d))
                .map(|(r, d)| (rgb[r].0, rgb[r].1.clone(), depth[d].0, depth[d].1.clone()))
                .collect()
        };
        if pairs.is_empty() {
            return Err(RgbdError::Empty {
                dir: dir.to_owned(),
                message: format!(
                    "no RGB frame within {:.0} ms of a depth frame (or no frames at all)",
                    MAX_ASSOCIATION_GAP_S * 1e3
                ),
            });
        }
        let mask_dir = dir.join("mask");
        let frames = pairs
            .into_iter()
            .map(|(rgb_time, rgb, depth_time, depth)| {
                let rgb = dir.join(rgb);
                let mask = rgb
                    .file_name()
                    .map(|name| mask_dir.join(name))
                    .filter(|m| m.exists());
                ClipFrame {
                    rgb_time,
                    rgb,
                    depth_time,
                    depth: dir.join(depth),
                    mask,
                }
            })
            .collect();
        let gt = dir.join("groundtruth.txt");
        let groundtruth = if gt.exists() {
            Some(read_groundtruth(&gt)?)
        } else {
            None
        };
        Ok(RgbdClip {
            dir: dir.to_owned(),
            camera,
            frames,
            groundtruth,
        })
    }

    /// The images of frame `i`, checked against the intrinsics' size.
    pub fn read_frame(&self, i: usize) -> Result<FrameImages, RgbdError> {
        let f = &self.frames[i];
        let k = &self.camera.intrinsics;
        let check = |path: &Path, w: u32, h: u32| {
            if (w, h) == (k.width, k.height) {
                Ok(())
            } else {
                Err(RgbdError::Image {
                    path: path.to_owned(),
                    message: format!("{w}x{h}, but intrinsics.toml says {}x{}", k.width, k.height),
                })
            }
        };
        let (w, h, rgb) = png16::read_rgb(&f.rgb)?;
        check(&f.rgb, w, h)?;
        let (w, h, raw) = png16::read_depth(&f.depth)?;
        check(&f.depth, w, h)?;
        let scale = 1.0 / self.camera.depth_units_per_mm;
        let depth = raw.iter().map(|&v| (f64::from(v) * scale) as f32).collect();
        let mask = match &f.mask {
            Some(path) => {
                let (w, h, m) = png16::read_mask(path)?;
                check(path, w, h)?;
                Some(m)
            }
            None => None,
        };
        Ok(FrameImages {
            rgb,
            depth_mm: depth,
            mask,
        })
    }
}

/// Writes a clip: frame `i` at `trajectory.timestamps[i]` with `rgb[i]` and `depth_mm[i]`
/// (`intrinsics`' size), the trajectory as `groundtruth.txt` (in metres, as TUM defines it), and
/// `intrinsics.toml`. Depth is
/// rounded to `depth_units_per_mm`; depths beyond 16 bits are written as 0 (no measurement).
pub fn write_clip(
    dir: &Path,
    camera: &RgbdIntrinsics,
    trajectory: &Trajectory,
    rgb: &[Vec<u8>],
    depth_mm: &[Vec<f32>],
) -> Result<(), RgbdError> {
    let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
    for sub in ["rgb", "depth"] {
        let p = dir.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| RgbdError::io(&p, e))?;
    }
    let mut rgb_list = String::from("# color images\n# timestamp filename\n");
    let mut depth_list = String::from("# depth maps\n# timestamp filename\n");
    for (i, &t) in trajectory.timestamps.iter().enumerate() {
        let name = format!("{t:.6}.png");
        let rgb_path = dir.join("rgb").join(&name);
        crate::picture::write_rgb_png(&rgb_path, w, h, &rgb[i]).map_err(|e| RgbdError::io(&rgb_path, e))?;
        let values: Vec<u16> = depth_mm[i]
            .iter()
            .map(|&d| {
                let v = (f64::from(d) * camera.depth_units_per_mm).round();
                if d > 0.0 && v <= f64::from(u16::MAX) {
                    v as u16
                } else {
                    0
                }
            })
            .collect();
        let depth_path = dir.join("depth").join(&name);
        png16::write_depth(&depth_path, w, h, &values).map_err(|e| RgbdError::io(&depth_path, e))?;
        rgb_list.push_str(&format!("{t:.6} rgb/{name}\n"));
        depth_list.push_str(&format!("{t:.6} depth/{name}\n"));
    }
    for (file, text) in [("rgb.txt", rgb_list), ("depth.txt", depth_list)] {
        let p = dir.join(file);
        std::fs::write(&p, text).map_err(|e| RgbdError::io(&p, e))?;
    }
    let gt = dir.join("groundtruth.txt");
    write_groundtruth(&gt, trajectory)?;
    camera.write(&dir.join("intrinsics.toml"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn association_takes_the_nearest_frame_once_within_20_ms() {
        let rgb: Vec<(f64, String)> = [0.0, 0.033, 0.066, 0.5]
            .iter()
            .map(|&t| (t, String::new()))
            .collect();
        let depth: Vec<(f64, String)> = [0.001, 0.030, 0.040, 0.2]
            .iter()
            .map(|&t| (t, String::new()))
            .collect();
        // 0.030 and 0.040 both want rgb 0.033: the closer one (0.030) gets it; 0.040 has no other
        // frame within 20 ms, and neither has 0.2.
        let times = |v: &[(f64, String)]| v.iter().map(|(t, _)| *t).collect::<Vec<f64>>();
        assert_eq!(
            associate(&times(&depth), &times(&rgb), MAX_ASSOCIATION_GAP_S),
            vec![(0, 0), (1, 1)]
        );
        // Unsorted input, 100 Hz against 30 Hz: each frame gets its nearest stamp.
        let gt: Vec<f64> = (0..10).rev().map(|k| 0.004 + 0.01 * k as f64).collect();
        let frames = [0.0, 1.0 / 30.0, 2.0 / 30.0, 0.2];
        // 0.0 → 0.004 (index 9), 0.0333 → 0.034 (6), 0.0667 → 0.064 (3), 0.2: none within 20 ms.
        assert_eq!(associate(&frames, &gt, 0.02), vec![(0, 9), (1, 6), (2, 3)]);
    }
}
