//! What the loader hands to the trainer: plain buffers (no libtorch here; `pretrain` wraps them in tensors).

/// Where one clip came from and what goes with its frames.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClipMeta {
    /// Position of this clip in the rank's stream (0, 1, 2, …); the key of its random draws.
    pub clip_id: u64,
    /// Dataset name (`bridge_dataset`, `r2d2_faceblur`, …).
    pub dataset: String,
    /// `episode_index` of the episode (as in the shards).
    pub episode_index: u64,
    /// Camera the frames come from (`image_0`, `exterior_image_1_left`, …).
    pub camera: String,
    /// `frame_index` of each of the T frames: consecutive at the dataset's stride.
    pub frame_indices: Vec<u64>,
    /// Frame stride used for this dataset (1 = native rate).
    pub stride: usize,
    /// Effective frame rate of the clip (`native_fps / stride`).
    pub fps: f32,
    /// Standardized actions of the T sampled steps, row-major T × 7 (the action at each sampled frame; actions of
    /// skipped in-between steps are not summed).
    pub actions: Vec<f32>,
    /// Proprio states of the T sampled steps, row-major T × `state_dim`.
    pub states: Vec<f32>,
    pub state_dim: usize,
    /// Language instruction (of the first sampled step).
    pub instruction: String,
    /// Whether the clip (and its masks) was flipped horizontally.
    pub flipped: bool,
    /// Crop window in the resized frame: (left, top); its size is `resolution` × `resolution`.
    pub crop_offset: (u32, u32),
}

/// One batch of B clips of T frames at H × W.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    pub b: usize,
    pub t: usize,
    pub h: usize,
    pub w: usize,
    /// RGB frames, layout [B, T, 3, H, W], when `output` is `u8` or `both`.
    pub frames_u8: Option<Vec<u8>>,
    /// RGB frames as f32, layout [B, T, 3, H, W]: ImageNet-normalised when `normalize`, else in [0, 1].
    pub frames_f32: Option<Vec<f32>>,
    /// Ground-truth instance ids, layout [B, T, H, W], nearest-neighbour resized, when `with_masks`.
    pub masks: Option<Vec<u8>>,
    /// One entry per clip, in batch order.
    pub meta: Vec<ClipMeta>,
}

impl Batch {
    /// Values per frame plane (H × W).
    pub fn plane(&self) -> usize {
        self.h * self.w
    }
}
