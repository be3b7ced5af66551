//! The pretrain config file (`configs/pretrain/*.toml`; every key documented in docs/configs.md).
use super::backbone::BackboneConfig;
use super::embedded::EmbeddedConfig;
use crate::error::{Error, Result};
use super::synthetic::SyntheticConfig;
use crate::losses::LossConfig;
use crate::model::ModelConfig;
use crate::optim::OptimConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Top level of a pretrain config.
#[derive(Default, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PretrainConfig {
    /// Seed of the model initialisation and the slot-noise stream (data seeds live under `[data]`).
    pub seed: u64,
    /// Where clips come from.
    pub data: DataConfig,
    /// Frozen feature extractor.
    pub backbone: BackboneConfig,
    /// Slot model architecture and numerics.
    pub model: ModelConfig,
    /// Loss weights.
    pub loss: LossConfig,
    /// Optimizer and schedule.
    pub optim: OptimConfig,
    /// Loop length, logging, checkpoints, precision.
    pub train: LoopConfig,
}


#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DataSource {
    /// Procedural moving shapes with masks (no files needed).
    Synthetic,
    /// Spotlight shard roots through the clip loader.
    Shards,
    /// The embedded sample (`[data.embedded]`), generated on first use into a cache dir, read as `shards`.
    Embedded,
}

/// `[data]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// `synthetic`, `shards` or `embedded`.
    pub source: DataSource,
    /// Shard roots (local paths or URLs) for `source = "shards"`; `--shards` overrides.
    pub shards: Vec<String>,
    /// Procedural source settings.
    pub synthetic: SyntheticConfig,
    /// Embedded-sample settings for `source = "embedded"` (read through `[data.loader]`).
    pub embedded: EmbeddedConfig,
    /// Clip-loader settings for `source = "shards"` (clip length, resolution, batch size, holdout, …;
    /// see shards/src/loader/config.rs). `normalize = false` gives [0, 1] frames for `color_patches`.
    pub loader: spotlight_shards::loader::LoaderConfig,
}

impl Default for DataConfig {
    fn default() -> Self {
        Self { source: DataSource::Synthetic, shards: Vec::new(), synthetic: SyntheticConfig::default(), embedded: EmbeddedConfig::default(), loader: Default::default() }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// fp32 everywhere.
    Fp32,
    /// bf16 activations and matmuls, fp32 master weights, optimizer and LayerNorm (meant for CUDA; on the
    /// CPU it runs the same path, slowly, for checks).
    Bf16,
}

/// `[train]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// Optimizer steps to train (`--steps` overrides).
    pub steps: u64,
    /// Write a metrics.jsonl line / TensorBoard scalars every this many steps.
    pub log_every: u64,
    /// Save a checkpoint every this many steps (and always at the end / on SIGINT/SIGTERM).
    pub checkpoint_every: u64,
    /// Complete checkpoints kept (older ones are deleted after a new one is durable).
    pub keep_checkpoints: usize,
    /// Write mask pictures every this many steps; 0 = never.
    pub viz_every: u64,
    /// `fp32` or `bf16`.
    pub precision: Precision,
    /// libtorch intra-op threads; 0 = libtorch's default. Results depend on it on CPU, so it is recorded.
    pub threads: usize,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self { steps: 1000, log_every: 10, checkpoint_every: 250, keep_checkpoints: 2, viz_every: 0, precision: Precision::Fp32, threads: 0 }
    }
}

impl PretrainConfig {
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self> {
        let cfg: Self = toml::from_str(text).map_err(|e| Error::Config { path: path.into(), reason: e.to_string() })?;
        cfg.validate().map_err(|reason| Error::Config { path: path.into(), reason })?;
        Ok(cfg)
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml_str(&text, path)
    }

    /// Cross-field checks serde cannot express.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let m = &self.model;
        if m.num_slots < 1 || m.slot_dim < 1 || m.iters_first < 1 || m.iters < 1 {
            return Err("model: num_slots, slot_dim, iters_first and iters must be ≥ 1".into());
        }
        if m.slot_dim % m.heads != 0 {
            return Err(format!("model: slot_dim {} is not divisible by heads {}", m.slot_dim, m.heads));
        }
        if self.optim.grad_accum == 0 {
            return Err("optim.grad_accum must be ≥ 1".into());
        }
        if self.loss.similarity_weight > 0.0 && self.loss.similarity_temperature <= 0.0 {
            return Err("loss.similarity_temperature must be > 0".into());
        }
        if self.train.log_every == 0 || self.train.checkpoint_every == 0 || self.train.keep_checkpoints == 0 {
            return Err("train: log_every, checkpoint_every and keep_checkpoints must be ≥ 1".into());
        }
        Ok(())
    }
}
