//! The frozen feature extractor in front of the slot model, chosen by `[backbone]`.
use super::config::{DataSource, PretrainConfig};
use super::error::{Result, TrainError};
use crate::backbone::{Dinov2, Interpolation, Layer, LoadOptions, preprocess};
use crate::model::color_patches::ColorPatches;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackboneKind {
    /// Mean patch colour through a fixed random Fourier map (CPU learning tests; see `model::color_patches`).
    ColorPatches,
    /// Frozen DINOv2 (last-block patch tokens; keys of the last block for the similarity loss).
    Dinov2,
}

/// `[backbone]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BackboneConfig {
    /// `color_patches` or `dinov2`.
    pub kind: BackboneKind,
    /// Patch size in pixels (`color_patches`; DINOv2 takes it from the weights).
    pub patch: i64,
    /// Feature dim of `color_patches`.
    pub dim: i64,
    /// Frequency scale of the `color_patches` Fourier map (on [0, 1] colour).
    pub sigma: f64,
    /// Seed of the `color_patches` map.
    pub seed: u64,
    /// DINOv2 weights (`dinov2`, required): a checkpoint file (safetensors / torch zip), a `save_pretrained`
    /// directory, or an HF hub id (`facebook/dinov2-base[@rev]`) read from the local HF cache.
    pub weights: Option<String>,
    /// DINOv2 position-embedding rule off the native grid: `official` | `antialias` | `bicubic`;
    /// unset = the checkpoint kind's official rule (model-spec.md §1.3).
    pub interpolation: Option<Interpolation>,
    /// DINOv2 tokens the decoder reconstructs: `prenorm` (DINOSAUR / VideoSAUR) or `normed`.
    pub layer: Layer,
}

impl Default for BackboneConfig {
    fn default() -> Self {
        Self { kind: BackboneKind::ColorPatches, patch: 8, dim: 64, sigma: 4.0, seed: 0, weights: None, interpolation: None, layer: Layer::Prenorm }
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
    Dinov2 {
        model: Box<Dinov2>,
        layer: Layer,
        /// Frames arrive in [0, 1] (synthetic source, `loader.normalize = false`) and are ImageNet-normalised
        /// here; otherwise they are already normalised by the clip loader.
        normalize: bool,
    },
}

impl std::fmt::Debug for Dinov2 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dinov2").field("config", self.config()).field("kind", &self.kind()).finish()
    }
}

impl Backbone {
    /// The backbone of `cfg` in fp32, expecting inputs as DINOv2 does (ImageNet-normalised).
    pub fn new(cfg: &BackboneConfig, device: Device) -> Result<Self> {
        Self::with_options(cfg, device, Kind::Float, false)
    }

    /// The backbone a run trains against: DINOv2 weights in `kind`, normalising the frames the
    /// config's data source delivers in [0, 1].
    pub fn for_run(cfg: &PretrainConfig, device: Device, kind: Kind) -> Result<Self> {
        let unit_range = match cfg.data.source {
            DataSource::Synthetic => true,
            // Shard-backed sources go through the clip loader.
            _ => !cfg.data.loader.normalize,
        };
        Self::with_options(&cfg.backbone, device, kind, unit_range)
    }

    fn with_options(cfg: &BackboneConfig, device: Device, kind: Kind, normalize: bool) -> Result<Self> {
        match cfg.kind {
            BackboneKind::ColorPatches => {
                if cfg.patch <= 0 || cfg.dim <= 0 {
                    return Err(TrainError::Other(format!("backbone: patch {} and dim {} must be positive", cfg.patch, cfg.dim)));
                }
                Ok(Backbone::ColorPatches(ColorPatches::new(cfg.patch, cfg.dim, cfg.sigma, cfg.seed, device)))
            }
            BackboneKind::Dinov2 => {
                let spec = cfg.weights.as_deref().filter(|w| !w.is_empty()).ok_or_else(|| {
                    TrainError::Other("backbone.kind = \"dinov2\" needs backbone.weights (a checkpoint path or HF hub id)".into())
                })?;
                let opts = LoadOptions { device, kind, config: None, interpolation: cfg.interpolation };
                let model = Dinov2::load_with(spec, &opts).map_err(|e| TrainError::Other(format!("backbone.weights `{spec}`: {e}")))?;
                if cfg.layer == Layer::Normed && !model.config().final_norm {
                    return Err(TrainError::Other(format!("backbone.layer = \"normed\" but `{spec}` has no final norm (`norm.*`)")));
                }
                Ok(Backbone::Dinov2 { model: Box::new(model), layer: cfg.layer, normalize })
            }
        }
    }

    /// (feature dim, patch size).
    pub fn dims(&self) -> (i64, i64) {
        match self {
            Backbone::ColorPatches(c) => (c.dim(), c.patch()),
            Backbone::Dinov2 { model, .. } => (model.embed_dim(), model.patch_size()),
        }
    }

    /// `frames` (N, 3, H, W) → frozen features (no gradient), in fp32.
    pub fn forward(&self, frames: &Tensor) -> Result<Features> {
        tch::no_grad(|| match self {
            Backbone::ColorPatches(c) => {
                let tokens = c.forward(frames);
                Ok(Features { keys: tokens.shallow_clone(), tokens })
            }
            Backbone::Dinov2 { model, layer, normalize } => {
                let x = if *normalize { preprocess::normalize_imagenet(frames) } else { frames.shallow_clone() };
                let out = model.forward(&x).map_err(|e| TrainError::Other(format!("DINOv2 backbone: {e}")))?;
                let tokens = out.layer(*layer).map_err(|e| TrainError::Other(e.to_string()))?.to_kind(Kind::Float);
                Ok(Features { tokens, keys: out.keys.to_kind(Kind::Float) })
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dinov2_config_errors_name_the_key_and_file() {
        let cfg = BackboneConfig { kind: BackboneKind::Dinov2, ..Default::default() };
        let err = Backbone::new(&cfg, Device::Cpu).unwrap_err().to_string();
        assert!(err.contains("needs backbone.weights"), "{err}");
        let cfg = BackboneConfig { weights: Some("/nonexistent/dino.safetensors".into()), ..cfg };
        let err = Backbone::new(&cfg, Device::Cpu).unwrap_err().to_string();
        assert!(err.contains("/nonexistent/dino.safetensors"), "{err}");
    }

    #[test]
    fn dinov2_normalises_unit_range_frames_for_synthetic_runs() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.safetensors");
        let arch = crate::backbone::Dinov2Config { embed_dim: 64, depth: 1, num_heads: 1, mlp_hidden: 64, native_grid: 2, ..Default::default() };
        let m = Dinov2::from_config_random(arch, 3, Device::Cpu).unwrap();
        let vars = m.var_store().variables();
        let named: Vec<(&str, &Tensor)> = vars.iter().map(|(k, v)| (k.as_str(), v)).collect();
        crate::backbone::st_io::write(&path, &named, Default::default()).unwrap();
        let backbone = BackboneConfig { kind: BackboneKind::Dinov2, weights: Some(path.display().to_string()), ..Default::default() };
        let mut run = PretrainConfig { backbone, ..Default::default() };
        let x = Tensor::rand([2, 3, 28, 28], tch::kind::FLOAT_CPU);
        let synthetic = Backbone::for_run(&run, Device::Cpu, Kind::Float).unwrap().forward(&x).unwrap();
        let direct = m.forward(&preprocess::normalize_imagenet(&x)).unwrap();
        assert_eq!(synthetic.tokens.size(), [2, 4, 64]);
        assert!(synthetic.tokens.equal(&direct.prenorm) && synthetic.keys.equal(&direct.keys));
        // Shard frames are normalised by the clip loader already: passed through unchanged.
        run.data.source = DataSource::Shards;
        let shards = Backbone::for_run(&run, Device::Cpu, Kind::Float).unwrap().forward(&x).unwrap();
        assert!(shards.tokens.equal(&m.forward(&x).unwrap().prenorm));
        assert_eq!(Backbone::for_run(&run, Device::Cpu, Kind::Float).unwrap().dims(), (64, 14));
    }
}
