//! The frozen feature extractor in front of the slot model, chosen by `[backbone]`.
use super::error::{Result, TrainError};
use crate::model::color_patches::ColorPatches;
use serde::{Deserialize, Serialize};
use tch::{Device, Tensor};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackboneKind {
    /// Mean patch colour through a fixed random Fourier map (CPU learning tests; see `model::color_patches`).
    ColorPatches,
    /// Frozen DINOv2 (block-12 pre-norm patch tokens; keys of block 12 for the similarity loss).
    Dinov2,
}

/// `[backbone]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BackboneConfig {
    /// `color_patches` or `dinov2`.
    pub kind: BackboneKind,
    /// Patch size in pixels (`color_patches`; DINOv2 is always 14).
    pub patch: i64,
    /// Feature dim of `color_patches`.
    pub dim: i64,
    /// Frequency scale of the `color_patches` Fourier map (on [0, 1] colour).
    pub sigma: f64,
    /// Seed of the `color_patches` map.
    pub seed: u64,
    /// DINOv2 weights: a safetensors path or HF hub id (`dinov2`).
    pub weights: Option<String>,
}

impl Default for BackboneConfig {
    fn default() -> Self {
        Self { kind: BackboneKind::ColorPatches, patch: 8, dim: 64, sigma: 4.0, seed: 0, weights: None }
    }
}

/// Frozen features for B·T frames.
#[derive(Debug)]
pub struct Features {
    /// (N, P, D) tokens the decoder reconstructs.
    pub tokens: Tensor,
    /// (N, P, Dk) keys for the temporal-similarity target.
    pub keys: Tensor,
}

#[derive(Debug)]
pub enum Backbone {
    ColorPatches(ColorPatches),
}

impl Backbone {
    pub fn new(cfg: &BackboneConfig, device: Device) -> Result<Self> {
        match cfg.kind {
            BackboneKind::ColorPatches => {
                if cfg.patch <= 0 || cfg.dim <= 0 {
                    return Err(TrainError::Other(format!("backbone: patch {} and dim {} must be positive", cfg.patch, cfg.dim)));
                }
                Ok(Backbone::ColorPatches(ColorPatches::new(cfg.patch, cfg.dim, cfg.sigma, cfg.seed, device)))
            }
            BackboneKind::Dinov2 => Err(TrainError::Other(
                "backbone.kind = \"dinov2\": the DINOv2 backbone is not wired into the trainer yet (pretrain::backbone)".into(),
            )),
        }
    }

    /// (feature dim, patch size).
    pub fn dims(&self) -> (i64, i64) {
        match self {
            Backbone::ColorPatches(c) => (c.dim(), c.patch()),
        }
    }

    /// `frames` (N, 3, H, W) → frozen features (no gradient).
    pub fn forward(&self, frames: &Tensor) -> Features {
        tch::no_grad(|| match self {
            Backbone::ColorPatches(c) => {
                let tokens = c.forward(frames);
                Features { keys: tokens.shallow_clone(), tokens }
            }
        })
    }
}
