//! Typed errors for everything read from a scene folder; each names the file and the field/line.

use std::path::PathBuf;

/// Why a scene or scene set could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The PLY header or payload is malformed.
    #[error("{path}: malformed PLY{}: {message}", line.map(|l| format!(" at line {l}")).unwrap_or_default())]
    Ply {
        /// The file.
        path: PathBuf,
        /// 1-based line, when the parser knows it.
        line: Option<usize>,
        /// What the parser said.
        message: String,
    },
    /// A required vertex property is missing (e.g. no colour).
    #[error(
        "{path}: the vertex element has no `{property}` property (need x, y, z as float/double and red, green, blue (or diffuse_red, diffuse_green, diffuse_blue) as uchar)"
    )]
    MissingProperty {
        /// The file.
        path: PathBuf,
        /// The property name.
        property: &'static str,
    },
    /// A required property has an unsupported type.
    #[error("{path}: vertex property `{property}` is {found}, expected {expected}")]
    PropertyType {
        /// The file.
        path: PathBuf,
        /// The property name.
        property: String,
        /// The declared type.
        found: String,
        /// What is accepted.
        expected: &'static str,
    },
    /// A coordinate is NaN or infinite.
    #[error("{path}: vertex {index} has a non-finite `{property}` ({value})")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// 0-based vertex index in file order.
        index: usize,
        /// x, y or z.
        property: &'static str,
        /// The value read.
        value: f64,
    },
    /// The file holds no vertices.
    #[error("{path}: the point cloud has no vertices")]
    NoPoints {
        /// The file.
        path: PathBuf,
    },
    /// `trajectory.txt` cannot be read or parsed.
    #[error(transparent)]
    Trajectory(#[from] crate::trajectory::TrajectoryError),
    /// `scene.toml` or `manifest.toml` is not valid TOML of the expected shape.
    #[error("{path}: {message}")]
    Toml {
        /// The file.
        path: PathBuf,
        /// The parser's message (it names the field and line).
        message: String,
    },
    /// The intrinsics in `scene.toml` are impossible.
    #[error("{path}: [intrinsics] {source}")]
    Intrinsics {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        source: crate::camera::IntrinsicsError,
    },
    /// Some other field of `scene.toml` is out of range.
    #[error("{path}: field `{field}`: {message}")]
    Field {
        /// The file.
        path: PathBuf,
        /// The field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The manifest lists no scenes.
    #[error("{path}: the manifest lists no scenes")]
    EmptyManifest {
        /// The file.
        path: PathBuf,
    },
    /// The set was written in another format version (an older generator's benchmark).
    #[error(
        "{path}: scene-set format {found}, this ecmsim reads format {expected} (benchmark v2: the goal is fixed by what the view shows); regenerate it with `ecmsim scenes generate --count 195 --test 15 --test-large 100 --seed 0 --out DIR`"
    )]
    Format {
        /// The file.
        path: PathBuf,
        /// The version found.
        found: u32,
        /// The version read.
        expected: u32,
    },
    /// The manifest is inconsistent (unknown scene in a split, unsafe name, duplicate, ...).
    #[error("{path}: {message}")]
    Manifest {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl SceneError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SceneError::Io {
            path: path.into(),
            source,
        }
    }
}
