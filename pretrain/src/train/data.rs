//! What the trainer consumes, independent of where clips come from (shard clip loader or the
//! procedural source): plain buffers plus a serialisable stream position.
use crate::error::Result;

/// B clips of T frames at H × W.
#[derive(Debug, Clone, PartialEq)]
pub struct Clips {
    pub b: usize,
    pub t: usize,
    pub h: usize,
    pub w: usize,
    /// RGB frames [B, T, 3, H, W] as the backbone expects them (in [0, 1] or ImageNet-normalised); empty
    /// when the run trains from a feature cache (the loader then reads no pixels).
    pub frames: Vec<f32>,
    /// Ground-truth instance ids [B, T, H, W] (0 = background), when the source has them.
    pub masks: Option<Vec<u8>>,
    /// Where each clip's frames come from (shard sources; empty for the procedural source): the key a
    /// feature cache is read with.
    pub refs: Vec<ClipRef>,
}

/// One clip's (dataset, camera, episode, frame indices).
#[derive(Debug, Clone, PartialEq)]
pub struct ClipRef {
    pub dataset: String,
    pub camera: String,
    pub episode: u64,
    pub frames: Vec<i64>,
}

impl Clips {
    pub fn frames_tensor(&self) -> tch::Tensor {
        tch::Tensor::from_slice(&self.frames).view([self.b as i64, self.t as i64, 3, self.h as i64, self.w as i64])
    }
}

/// A stream of batches whose position can be saved and restored exactly.
pub trait ClipSource {
    fn next_clips(&mut self) -> Result<Clips>;
    fn state(&self) -> serde_json::Value;
    fn restore(&mut self, state: &serde_json::Value) -> Result<()>;
}
