//! The episode model that crosses from `ingest` into `shards`: one robot episode, every step kept.
//!
//! Adapters (ingest) fill it from RLDS; the shard writer turns it into one Parquet row per frame
//! (see docs/shards.md for the column each field becomes).

/// Encoded image format, sniffed from magic bytes (never trusted from metadata).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageFormat {
    Jpeg,
    Png,
}

impl ImageFormat {
    /// `FF D8 FF` = JPEG, `89 50 4E 47` = PNG; anything else is not an image we pass through.
    pub fn sniff(bytes: &[u8]) -> Option<Self> {
        if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
            Some(Self::Jpeg)
        } else if bytes.starts_with(&[0x89, b'P', b'N', b'G']) {
            Some(Self::Png)
        } else {
            None
        }
    }
}

/// One camera stream: T encoded frames. Column `observation.images.<name>`.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Short camera name as in the source (`image_0`, `exterior_image_1_left`, `image`).
    pub name: String,
    /// Encoded frames (JPEG/PNG bytes), one per step.
    pub frames: Vec<bytes::Bytes>,
}

/// Values of one extra source feature, flattened row-major: T × prod(shape) for per-step features,
/// prod(shape) for episode-level ones.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    F32(Vec<f32>),
    I64(Vec<i64>),
    Bool(Vec<bool>),
    /// UTF-8 text (TFDS `Text` / string tensors that decode as UTF-8).
    Str(Vec<String>),
    /// Raw bytes (non-UTF-8 strings, encoded images that are not camera frames).
    Bytes(Vec<bytes::Bytes>),
}

impl Values {
    pub fn len(&self) -> usize {
        match self {
            Values::F32(v) => v.len(),
            Values::I64(v) => v.len(),
            Values::Bool(v) => v.len(),
            Values::Str(v) => v.len(),
            Values::Bytes(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Whether a feature has one value block per step or one per episode (broadcast to every row).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scope {
    Step,
    Episode,
}

/// A source feature kept verbatim under its RLDS name with `/` → `.` and the `steps/` prefix dropped
/// (`steps/observation/joint_position` → `observation.joint_position`,
/// `episode_metadata/file_path` → `episode_metadata.file_path`).
#[derive(Debug, Clone, PartialEq)]
pub struct Feature {
    pub name: String,
    /// Per-row shape (empty = scalar). `[3,3]` → a FixedSizeList of 9 in Parquet, shape in metadata.
    pub shape: Vec<usize>,
    pub scope: Scope,
    pub values: Values,
}

impl Feature {
    /// The RLDS key this feature came from, by reversing the naming rule of docs/shards.md: `.` → `/`,
    /// `steps/` prepended for per-step features, a collision suffix `.original` dropped
    /// (`observation.joint_position` → `steps/observation/joint_position`).
    pub fn source_key(&self) -> String {
        let base = self.name.strip_suffix(".original").unwrap_or(&self.name).replace('.', "/");
        match self.scope {
            Scope::Step => format!("steps/{base}"),
            Scope::Episode => base,
        }
    }
}

/// One episode, every step kept (step-dropping transforms are loader options, never ingest-time).
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Dataset name as in dataset_info.json (`bridge_dataset`, `r2d2_faceblur`, `fractal20220817_data`).
    pub dataset: String,
    /// Index of the episode within its dataset split, stable across reruns (global order of the source).
    pub episode_index: u64,
    /// Native control rate (DROID 15, Bridge 5, Fractal 3).
    pub fps: f32,
    /// Language instruction per step (usually one string repeated; empty when absent).
    pub task: Vec<String>,
    /// Standardized 7-D action per step (see rlds-formats.md §4), row-major T × 7.
    pub action: Vec<f32>,
    /// Standardized proprio state per step, row-major T × state_dim.
    pub state: Vec<f32>,
    pub state_dim: usize,
    pub cameras: Vec<Camera>,
    /// Ground-truth instance masks (PNG, one per step) per camera, when the source has them (fixtures).
    /// Column `observation.masks.<camera>`.
    pub masks: Vec<Camera>,
    /// Every other source feature.
    pub extra: Vec<Feature>,
}

impl Episode {
    /// Number of steps (= rows this episode becomes).
    pub fn len(&self) -> usize {
        self.task.len()
    }
    pub fn is_empty(&self) -> bool {
        self.task.is_empty()
    }
}
