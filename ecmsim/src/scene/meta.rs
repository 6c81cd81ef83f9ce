//! `scene.toml`: the source camera, clipping planes, frame rate and provenance of a scene.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::error::SceneError;
use crate::camera::Intrinsics;

/// Contents of `scene.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneMeta {
    /// Camera of the source video (full resolution); renders scale it to their own size.
    pub intrinsics: Intrinsics,
    /// Near clipping distance along the optical axis (mm).
    pub near: f64,
    /// Far clipping distance along the optical axis (mm).
    pub far: f64,
    /// Frame rate of the source video (frames per second).
    pub frame_rate: f64,
    /// Where the scene came from.
    pub provenance: Provenance,
}

/// Origin of a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// `synthetic`, or the name of the source dataset/video.
    pub source: String,
    /// Tool and version that produced the files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator: Option<String>,
    /// Seed of a synthetic scene.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Free text (licence, clip id, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub notes: Option<String>,
}

impl SceneMeta {
    /// Reads and validates `scene.toml`.
    pub fn read(path: &Path) -> Result<SceneMeta, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|e| SceneError::io(path, e))?;
        let meta: SceneMeta = toml::from_str(&text).map_err(|e| SceneError::Toml {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        meta.validate(path)?;
        Ok(meta)
    }

    /// Checks ranges that TOML typing cannot.
    pub fn validate(&self, path: &Path) -> Result<(), SceneError> {
        self.intrinsics
            .validate()
            .map_err(|source| SceneError::Intrinsics {
                path: path.to_owned(),
                source,
            })?;
        let field = |field: &'static str, message: String| SceneError::Field {
            path: path.to_owned(),
            field,
            message,
        };
        if !(self.near.is_finite() && self.near > 0.0) {
            return Err(field("near", format!("{} must be positive", self.near)));
        }
        if !(self.far.is_finite() && self.far > self.near) {
            return Err(field(
                "far",
                format!("{} must exceed near ({})", self.far, self.near),
            ));
        }
        if !(self.frame_rate.is_finite() && self.frame_rate > 0.0) {
            return Err(field(
                "frame_rate",
                format!("{} must be positive", self.frame_rate),
            ));
        }
        Ok(())
    }

    /// Writes `scene.toml`.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let text = toml::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(path, text)
    }
}
