//! Scenes on disk: a folder with `points.ply`, `trajectory.txt` (TUM) and `scene.toml`, and scene
//! sets (a folder of scenes plus `manifest.toml`). Format: `scenes/README.md`.

mod error;
mod manifest;
mod meta;
mod ply;

use std::path::{Path, PathBuf};

pub use error::SceneError;
pub use manifest::{FORMAT as SCENE_SET_FORMAT, MANIFEST_FILE, Manifest, SceneSet};
pub use meta::{Provenance, SceneMeta};
pub use ply::{PlyPoints, read_ply, write_ply};

use crate::points::PointCloud;
use crate::trajectory::Trajectory;

/// File names inside a scene folder.
pub const POINTS_FILE: &str = "points.ply";
/// TUM trajectory file.
pub const TRAJECTORY_FILE: &str = "trajectory.txt";
/// Metadata file.
pub const META_FILE: &str = "scene.toml";

/// One scene, loaded into memory.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Folder name (the scene id in manifests and on the wire).
    pub name: String,
    /// Where it was loaded from.
    pub dir: PathBuf,
    /// `scene.toml`.
    pub meta: SceneMeta,
    /// The coloured points, spatially ordered.
    pub cloud: PointCloud,
    /// The raw expert trajectory.
    pub trajectory: Trajectory,
}

impl Scene {
    /// Loads and validates a scene folder.
    pub fn load(dir: &Path) -> Result<Scene, SceneError> {
        let meta = SceneMeta::read(&dir.join(META_FILE))?;
        let trajectory = Trajectory::read_tum(&dir.join(TRAJECTORY_FILE))?;
        let points = read_ply(&dir.join(POINTS_FILE))?;
        let cloud = PointCloud::new(&points.positions, &points.colors);
        Ok(Scene {
            name: dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            dir: dir.to_owned(),
            meta,
            cloud,
            trajectory,
        })
    }

    /// Writes a scene folder (created if missing).
    pub fn write(
        dir: &Path,
        meta: &SceneMeta,
        points: &PlyPoints,
        trajectory: &Trajectory,
    ) -> Result<(), SceneError> {
        std::fs::create_dir_all(dir).map_err(|e| SceneError::io(dir, e))?;
        let p = dir.join(POINTS_FILE);
        write_ply(&p, &points.positions, &points.colors).map_err(|e| SceneError::io(&p, e))?;
        let t = dir.join(TRAJECTORY_FILE);
        trajectory.write_tum(&t).map_err(|e| SceneError::io(&t, e))?;
        let m = dir.join(META_FILE);
        meta.write(&m).map_err(|e| SceneError::io(&m, e))
    }
}
