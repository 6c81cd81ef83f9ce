//! Expert camera trajectories: timestamped `world_from_camera` poses, read from and written to
//! TUM files (`timestamp tx ty tz qx qy qz qw`, mm).

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::pose::{Pose, pose_from_tum, pose_to_tum};

/// A quaternion whose norm is further than this from 1 is taken for a corrupt row rather than
/// rounding (TUM files carry 4–7 significant digits).
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// Why a TUM file cannot be read; `scene` and `rgbd` wrap it in their own errors, so this
/// module depends on neither.
#[derive(Debug, thiserror::Error)]
pub enum TrajectoryError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A line cannot be parsed.
    #[error("{path}:{line}: {message}")]
    Line {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A trajectory needs at least two poses.
    #[error("{path}: a trajectory needs at least 2 poses, found {count}")]
    TooFewPoses {
        /// The file.
        path: PathBuf,
        /// Poses found.
        count: usize,
    },
}

/// A timestamped camera path.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Seconds, strictly increasing.
    pub timestamps: Vec<f64>,
    /// `world_from_camera` at each timestamp.
    pub poses: Vec<Pose>,
}

impl Trajectory {
    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// True when there are no poses.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Seconds from the first pose to the last.
    pub fn duration(&self) -> f64 {
        match (self.timestamps.first(), self.timestamps.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// Length of the camera centre's path (mm).
    pub fn path_length(&self) -> f64 {
        self.poses
            .windows(2)
            .map(|w| (w[1].translation.vector - w[0].translation.vector).norm())
            .sum()
    }

    /// The last pose: the expert's final view.
    pub fn endpoint(&self) -> &Pose {
        self.poses
            .last()
            .expect("a loaded trajectory has at least 2 poses")
    }

    /// Parses TUM text; `path` only names the source in errors.
    pub fn parse_tum(text: &str, path: &Path) -> Result<Trajectory, TrajectoryError> {
        let mut t = Trajectory {
            timestamps: Vec::new(),
            poses: Vec::new(),
        };
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let err = |message: String| TrajectoryError::Line {
                path: path.to_owned(),
                line: i + 1,
                message,
            };
            let fields: Vec<&str> = line.split_whitespace().collect();
            if fields.len() != 8 {
                return Err(err(format!(
                    "expected 8 fields `timestamp tx ty tz qx qy qz qw`, found {}",
                    fields.len()
                )));
            }
            let mut v = [0f64; 8];
            for (k, f) in fields.iter().enumerate() {
                v[k] = f
                    .parse()
                    .map_err(|_| err(format!("field {} `{f}` is not a number", k + 1)))?;
                if !v[k].is_finite() {
                    return Err(err(format!("field {} `{f}` is not finite", k + 1)));
                }
            }
            if let Some(&prev) = t.timestamps.last()
                && v[0] <= prev
            {
                return Err(err(format!(
                    "timestamp {} does not increase (previous {prev})",
                    v[0]
                )));
            }
            let q = [v[4], v[5], v[6], v[7]];
            let pose = pose_from_tum([v[1], v[2], v[3]], q, QUATERNION_NORM_TOLERANCE).ok_or_else(|| {
                let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
                err(format!("quaternion (qx qy qz qw) has norm {norm:.6}, not 1"))
            })?;
            t.timestamps.push(v[0]);
            t.poses.push(pose);
        }
        if t.len() < 2 {
            return Err(TrajectoryError::TooFewPoses {
                path: path.to_owned(),
                count: t.len(),
            });
        }
        Ok(t)
    }

    /// Reads a TUM file.
    pub fn read_tum(path: &Path) -> Result<Trajectory, TrajectoryError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrajectoryError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::parse_tum(&text, path)
    }

    /// Writes a TUM file (9 significant decimals: sub-nanometre positions).
    pub fn write_tum(&self, path: &Path) -> std::io::Result<()> {
        let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(w, "# timestamp tx ty tz qx qy qz qw (world_from_camera, mm)")?;
        for (ts, p) in self.timestamps.iter().zip(&self.poses) {
            let (t, q) = pose_to_tum(p);
            writeln!(
                w,
                "{ts:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
                t[0], t[1], t[2], q[0], q[1], q[2], q[3]
            )?;
        }
        w.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_comments_and_names_bad_lines() {
        let p = Path::new("t.txt");
        let ok = "# hi\n0.0 0 0 0 0 0 0 1\n\n0.1 1 0 0 0 0 0 1\n";
        let t = Trajectory::parse_tum(ok, p).unwrap();
        assert_eq!(t.len(), 2);
        assert!((t.path_length() - 1.0).abs() < 1e-12);
        assert!((t.duration() - 0.1).abs() < 1e-12);

        let e = Trajectory::parse_tum("0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1.5\n", p).unwrap_err();
        assert!(matches!(e, TrajectoryError::Line { line: 2, .. }), "{e}");
        assert!(e.to_string().contains("norm"), "{e}");
        let e = Trajectory::parse_tum("0 0 0 0 0 0 0 1\n", p).unwrap_err();
        assert!(matches!(e, TrajectoryError::TooFewPoses { count: 1, .. }));
        let e = Trajectory::parse_tum("0 0 0 0 0 0 0 1\n0.1 0 x 0 0 0 0 1\n", p).unwrap_err();
        assert!(e.to_string().contains("t.txt:2"), "{e}");
        let e = Trajectory::parse_tum("0 0 0 0 0 0 0 1\n0 0 0 0 0 0 0 1\n", p).unwrap_err();
        assert!(e.to_string().contains("does not increase"), "{e}");
        let e = Trajectory::parse_tum("0 0 0 0 0 0 1\n", p).unwrap_err();
        assert!(e.to_string().contains("expected 8 fields"), "{e}");
    }
}
