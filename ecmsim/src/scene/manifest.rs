//! `manifest.toml`: the scenes of a set and their train/test split.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::Scene;
use super::error::SceneError;

/// The scene-set format version this build reads and writes. 2: the expert's final view is the
/// view rule's fixed point (`view_goal`); sets of format 1 are rejected by name.
pub const FORMAT: u32 = 2;

/// Manifest file name inside a scene set folder.
pub const MANIFEST_FILE: &str = "manifest.toml";

/// Contents of `manifest.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Format version ([`FORMAT`]).
    pub format: u32,
    /// Scene folder names, in id order.
    pub scenes: Vec<String>,
    /// Named subsets of `scenes` (`train`, `test`, ...).
    #[serde(default)]
    pub splits: BTreeMap<String, Vec<String>>,
}

impl Manifest {
    /// Reads and validates a manifest: non-empty, safe folder names, splits within the list.
    pub fn read(path: &Path) -> Result<Manifest, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|e| SceneError::io(path, e))?;
        let m: Manifest = toml::from_str(&text).map_err(|e| SceneError::Toml {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        m.validate(path)?;
        Ok(m)
    }

    fn validate(&self, path: &Path) -> Result<(), SceneError> {
        let bad = |message: String| SceneError::Manifest {
            path: path.to_owned(),
            message,
        };
        if self.format != FORMAT {
            return Err(SceneError::Format {
                path: path.to_owned(),
                found: self.format,
                expected: FORMAT,
            });
        }
        if self.scenes.is_empty() {
            return Err(SceneError::EmptyManifest {
                path: path.to_owned(),
            });
        }
        let mut seen = HashSet::new();
        for name in &self.scenes {
            // A scene id must stay inside the set's folder: plain names only.
            let safe = !name.is_empty()
                && name != "."
                && name != ".."
                && name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
            if !safe {
                return Err(bad(format!("scene name `{name}` is not a plain folder name")));
            }
            if !seen.insert(name.as_str()) {
                return Err(bad(format!("scene `{name}` is listed twice")));
            }
        }
        for (split, names) in &self.splits {
            if let Some(n) = names.iter().find(|n| !seen.contains(n.as_str())) {
                return Err(bad(format!("split `{split}` names unknown scene `{n}`")));
            }
        }
        Ok(())
    }

    /// Writes the manifest.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        std::fs::write(path, toml::to_string_pretty(self).map_err(std::io::Error::other)?)
    }
}

/// A loaded scene set: every scene of the manifest in memory, in manifest order.
#[derive(Debug)]
pub struct SceneSet {
    /// The folder.
    pub root: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// Scenes, in manifest order (index = scene id).
    pub scenes: Vec<Scene>,
}

impl SceneSet {
    /// Loads every scene of a set in parallel; the first error (in manifest order) is returned.
    pub fn load(root: &Path) -> Result<SceneSet, SceneError> {
        let manifest = Manifest::read(&root.join(MANIFEST_FILE))?;
        let scenes = manifest
            .scenes
            .par_iter()
            .map(|name| Scene::load(&root.join(name)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(SceneSet {
            root: root.to_owned(),
            manifest,
            scenes,
        })
    }

    /// Indices of the scenes in a split; `all` names every scene.
    pub fn split(&self, name: &str) -> Option<Vec<usize>> {
        if name == "all" {
            return Some((0..self.scenes.len()).collect());
        }
        let names = self.manifest.splits.get(name)?;
        Some(
            names
                .iter()
                .filter_map(|n| self.scenes.iter().position(|s| &s.name == n))
                .collect(),
        )
    }

    /// Resident bytes of all point clouds.
    pub fn resident_bytes(&self) -> usize {
        self.scenes.iter().map(|s| s.cloud.resident_bytes()).sum()
    }
}
