//! What an episode in one scene is scored against: the expert's preprocessed path and its end.

use std::sync::Arc;

use crate::augment::{Demonstration, expert_demonstration};
use crate::camera::Intrinsics;
use crate::pose::Pose;
use crate::scene::Scene;

use super::{EpisodeConfig, EpisodeError};

/// One scene's task: the expert demonstration (smoothed, resampled) whose last waypoint is the
/// goal, and the camera model renders use.
#[derive(Debug, Clone)]
pub struct Task {
    /// Scene name.
    pub name: String,
    /// The expert's demonstration; `waypoints.last()` is the goal view.
    pub expert: Arc<Demonstration>,
    /// Source intrinsics (scaled to the render size by the batch).
    pub intrinsics: Intrinsics,
    /// Near clipping plane (mm).
    pub near: f32,
    /// Far clipping plane (mm).
    pub far: f32,
}

impl Task {
    /// Preprocesses a scene's raw expert trajectory into its task.
    pub fn new(scene: &Scene, cfg: &EpisodeConfig) -> Result<Task, EpisodeError> {
        let expert = expert_demonstration(&scene.trajectory, &cfg.preprocess).map_err(|source| {
            EpisodeError::Augment {
                scene: scene.name.clone(),
                source,
            }
        })?;
        Ok(Task {
            name: scene.name.clone(),
            expert: Arc::new(expert),
            intrinsics: scene.meta.intrinsics,
            near: scene.meta.near as f32,
            far: scene.meta.far as f32,
        })
    }

    /// The expert's final view.
    pub fn goal(&self) -> &Pose {
        self.expert.endpoint()
    }
}
