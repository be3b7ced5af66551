//! `LoaderConfig`: everything that decides which clips the loader produces and how they are preprocessed.
//! The trainer embeds it in its own config (TOML/JSON); every field has a default.

use std::collections::BTreeMap;

/// How the crop window is placed after the short-side resize.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CropMode {
    /// Centre crop (evaluation, HF/DINOv2 processors).
    Center,
    /// Uniformly random crop offset, one per clip (the same window on all T frames).
    Random,
}

/// Which pixel buffers a batch carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputKind {
    /// `frames_u8` only (4× smaller; normalise on the GPU).
    U8,
    /// `frames_f32` only.
    F32,
    /// Both buffers.
    Both,
    /// No pixels: image columns are neither read nor decoded (metadata and masks only), e.g. for training from
    /// a feature cache keyed by the clips' (dataset, camera, episode, frames).
    None,
}

impl OutputKind {
    pub fn wants_u8(self) -> bool {
        matches!(self, OutputKind::U8 | OutputKind::Both)
    }
    pub fn wants_f32(self) -> bool {
        matches!(self, OutputKind::F32 | OutputKind::Both)
    }
    pub fn wants_frames(self) -> bool {
        self != OutputKind::None
    }
}

/// Resampling filter of the short-side resize (fast_image_resize convolution filters).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ResizeFilter {
    /// Catmull-Rom cubic (a = -0.5, what PIL's BICUBIC and the HF DINOv2 processor use).
    Bicubic,
    /// Bilinear (triangle) filter: ~1.5× faster than bicubic.
    Bilinear,
    /// Lanczos3.
    Lanczos3,
}

/// Which side of the deterministic episode-hash split a loader reads (see `holdout_fraction`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Subset {
    /// Episodes not held out (training).
    Train,
    /// Only held-out episodes (`spotlight eval slots`).
    Holdout,
    /// Every episode, ignoring `holdout_fraction`.
    All,
}

/// Configuration of a [`ClipLoader`](super::ClipLoader).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoaderConfig {
    /// Frames per clip (T). videosaur trains on 4-frame chunks.
    pub clip_len: usize,
    /// Target frame rate in Hz. Each dataset is resampled by the integer frame stride
    /// `round(native_fps / fps)`; a dataset slower than the target is used at its native rate (stride 1) and the
    /// loader says so (warning + `DatasetPlan::note`). `None` = every dataset at its native rate.
    pub fps: Option<f32>,
    /// Output height = width in pixels (224; 518 for DINOv2-native resolution).
    pub resolution: u32,
    /// Short side after resizing, before the crop; `None` = `resolution` (crop only along the long side).
    pub resize_short_side: Option<u32>,
    /// Crop placement after the resize.
    pub crop: CropMode,
    /// Resampling filter of the resize (masks always use nearest neighbour).
    pub filter: ResizeFilter,
    /// Probability of flipping a clip horizontally (all T frames and its masks together).
    pub hflip_prob: f64,
    /// Apply ImageNet mean/std to `frames_f32` (otherwise `frames_f32` is in [0, 1]).
    pub normalize: bool,
    /// Which pixel buffers each batch carries.
    pub output: OutputKind,
    /// Clips per batch (B).
    pub batch_size: usize,
    /// Episodes per dataset held in the shuffle buffer; each draw takes one clip from a random buffered episode and
    /// replaces it with the next episode of the (per-epoch shard-shuffled) stream. 1 = stream order.
    pub shuffle_buffer: usize,
    /// Batches decoded ahead of the consumer (bounded queue: memory ≈ (prefetch + 1) batches).
    pub prefetch: usize,
    /// Decode/preprocess threads; 0 = one per core. Never changes the output.
    pub threads: usize,
    /// Seed of every random choice (dataset, episode, clip start, camera, crop, flip).
    pub seed: u64,
    /// Shard split to read (`train`, `val`, … as in the manifest's shard entries).
    pub split: String,
    /// Camera(s) per dataset name; with several, one is drawn uniformly per clip (e.g. DROID
    /// `["exterior_image_1_left", "exterior_image_2_left"]`). Datasets not listed use their first manifest camera.
    pub cameras: BTreeMap<String, Vec<String>>,
    /// This data-parallel worker (0-based). Episodes are partitioned across ranks: disjoint and covering.
    pub rank: usize,
    /// Number of data-parallel workers.
    pub world_size: usize,
    /// Return ground-truth masks (`observation.masks.<camera>`); an error if a chosen camera has none.
    pub with_masks: bool,
    /// Steps ignored at the start of every episode (OpenVLA-style first-step drop) when placing clips.
    pub drop_first_steps: usize,
    /// Steps ignored at the end of every episode when placing clips.
    pub drop_last_steps: usize,
    /// Fraction of episodes held out by a hash of (dataset, episode_index, `holdout_salt`): independent of
    /// `seed`, rank and thread count, so training and `eval slots` see disjoint episodes.
    pub holdout_fraction: f64,
    /// Salt of the holdout hash (change it to draw a different held-out set).
    pub holdout_salt: u64,
    /// Which side of the holdout split to read.
    pub subset: Subset,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        Self {
            clip_len: 4,
            fps: None,
            resolution: 224,
            resize_short_side: None,
            crop: CropMode::Center,
            filter: ResizeFilter::Bicubic,
            hflip_prob: 0.0,
            normalize: true,
            output: OutputKind::F32,
            batch_size: 32,
            shuffle_buffer: 256,
            prefetch: 2,
            threads: 0,
            seed: 0,
            split: "train".to_string(),
            cameras: BTreeMap::new(),
            rank: 0,
            world_size: 1,
            with_masks: false,
            drop_first_steps: 0,
            drop_last_steps: 0,
            holdout_fraction: 0.0,
            holdout_salt: 0,
            subset: Subset::Train,
        }
    }
}

impl LoaderConfig {
    /// Reads a TOML file holding a `LoaderConfig` (unknown keys are errors).
    pub fn load(path: &std::path::Path) -> Result<Self, super::LoaderError> {
        let text = std::fs::read_to_string(path).map_err(|e| crate::Error::io(path.display(), e))?;
        toml::from_str(&text).map_err(|e| super::LoaderError::Config(format!("{}: {e}", path.display())))
    }

    /// Checks values that serde cannot (ranges, relations); returns the first problem as a message naming the field.
    pub fn validate(&self) -> Result<(), String> {
        let short = self.short_side();
        let checks: [(bool, String); 9] = [
            (self.clip_len == 0, "clip_len must be at least 1".into()),
            (self.batch_size == 0, "batch_size must be at least 1".into()),
            (self.shuffle_buffer == 0, "shuffle_buffer must be at least 1".into()),
            (self.resolution == 0, "resolution must be at least 1".into()),
            (short < self.resolution, format!("resize_short_side {short} is smaller than resolution {}", self.resolution)),
            (!(0.0..=1.0).contains(&self.hflip_prob), format!("hflip_prob {} is not in [0, 1]", self.hflip_prob)),
            (!(0.0..1.0).contains(&self.holdout_fraction), format!("holdout_fraction {} is not in [0, 1)", self.holdout_fraction)),
            (self.world_size == 0 || self.rank >= self.world_size, format!("rank {} is not below world_size {}", self.rank, self.world_size)),
            (self.fps.is_some_and(|f| !(f.is_finite() && f > 0.0)), format!("fps {:?} must be a positive number", self.fps)),
        ];
        match checks.into_iter().find(|(bad, _)| *bad) {
            Some((_, msg)) => Err(msg),
            None => Ok(()),
        }
    }

    /// The short side after resizing (defaults to `resolution`).
    pub fn short_side(&self) -> u32 {
        self.resize_short_side.unwrap_or(self.resolution)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_and_unknown_fields_fail() {
        let cfg = LoaderConfig::default();
        let text = toml::to_string(&cfg).unwrap();
        assert_eq!(toml::from_str::<LoaderConfig>(&text).unwrap(), cfg);
        let partial: LoaderConfig = toml::from_str("clip_len = 6\n[cameras]\nr2d2_faceblur = [\"wrist_image_left\"]").unwrap();
        assert_eq!(partial.clip_len, 6);
        assert_eq!(partial.resolution, 224);
        let err = toml::from_str::<LoaderConfig>("clip_length = 6").unwrap_err().to_string();
        assert!(err.contains("clip_length"), "{err}");
    }

    #[test]
    fn validate_names_the_field() {
        let bad = LoaderConfig { rank: 2, world_size: 2, ..Default::default() };
        assert!(bad.validate().unwrap_err().contains("rank 2"));
        let bad = LoaderConfig { resize_short_side: Some(200), ..Default::default() };
        assert!(bad.validate().unwrap_err().contains("resize_short_side 200"));
        assert!(LoaderConfig::default().validate().is_ok());
    }
}
