//! Scene-set statistics in the shape of the paper's Table I.

use serde::Serialize;

use crate::augment::{PreprocessConfig, table_steps};
use crate::scene::SceneSet;

/// Mean and (population) standard deviation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
}

impl MeanStd {
    /// Of a list of values (0 ± 0 when empty).
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        Self {
            mean,
            std: var.sqrt(),
        }
    }
}

impl std::fmt::Display for MeanStd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.2}±{:.2}", self.mean, self.std)
    }
}

/// One row of Table I.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SplitStats {
    /// Split name (`train`, `test`, `total`).
    pub split: String,
    /// Number of scenes.
    pub num: usize,
    /// Trajectory duration (s).
    pub duration_s: MeanStd,
    /// Point count (×1e5).
    pub points_1e5: MeanStd,
    /// Camera path length of the raw trajectory (mm).
    pub distance_mm: MeanStd,
    /// Expert steps after smoothing and resampling (`augment::table_steps`, default config).
    pub steps: MeanStd,
}

/// Table I rows: each split of the manifest, then `total`.
pub fn table(set: &SceneSet) -> Vec<SplitStats> {
    let cfg = PreprocessConfig::default();
    // A trajectory that cannot be preprocessed counts as NaN, which shows in the table.
    let steps: Vec<f64> = set
        .scenes
        .iter()
        .map(|s| table_steps(&s.trajectory, &cfg).map_or(f64::NAN, |n| n as f64))
        .collect();
    let row = |split: &str, ids: &[usize]| {
        let f = |g: &dyn Fn(usize) -> f64| MeanStd::of(&ids.iter().map(|&i| g(i)).collect::<Vec<_>>());
        SplitStats {
            split: split.to_owned(),
            num: ids.len(),
            duration_s: f(&|i| set.scenes[i].trajectory.duration()),
            points_1e5: f(&|i| set.scenes[i].cloud.len() as f64 / 1e5),
            distance_mm: f(&|i| set.scenes[i].trajectory.path_length()),
            steps: f(&|i| steps[i]),
        }
    };
    let mut rows: Vec<SplitStats> = set
        .manifest
        .splits
        .iter()
        .rev() // train before test
        .map(|(name, _)| row(name, &set.split(name).unwrap_or_default()))
        .collect();
    rows.push(row("total", &(0..set.scenes.len()).collect::<Vec<_>>()));
    rows
}

/// Renders the rows as a markdown table.
pub fn markdown(rows: &[SplitStats]) -> String {
    let mut s = String::from(
        "| split | num | duration / s | points / 1e5 | distance / mm | steps |\n|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            r.split, r.num, r.duration_s, r.points_1e5, r.distance_mm, r.steps
        );
    }
    s
}
