//! The frozen feature extractor in front of the slot model, chosen by `[backbone]`.
use super::config::{DataSource, PretrainConfig};
use super::data::Clips;
use crate::error::{Error, Result};
use crate::backbone::{Dinov2, Interpolation, Layer, LoadOptions, preprocess};
use crate::features::FeatureCache;
use crate::model::color_patches::ColorPatches;
use spotlight_shards::loader::CropMode;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackboneKind {
    /// Mean patch colour through a fixed random Fourier map (CPU learning tests; see `model::color_patches`).
    ColorPatches,
    /// Frozen DINOv2 (last-block patch tokens; keys of the last block for the similarity loss).
    Dinov2,
    /// DINOv2 features precomputed by `spotlight features` (`cache`): no backbone forward per step, the
    /// loader reads no pixels. Centre crop, no flips, resolution = the cache's.
    FeatureCache,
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
    /// `color_patches` on the patch colour minus its grey level (hue/saturation only; see `model::color_patches`).
    pub chroma: bool,
    /// DINOv2 weights (`dinov2`, required): a checkpoint file (safetensors / torch zip), a `save_pretrained`
    /// directory, or an HF hub id (`facebook/dinov2-base[@rev]`) read from the local HF cache.
    pub weights: Option<String>,
    /// DINOv2 position-embedding rule off the native grid: `official` | `antialias` | `bicubic`;
    /// unset = the checkpoint kind's official rule (model-spec.md §1.3).
    pub interpolation: Option<Interpolation>,
    /// DINOv2 tokens the decoder reconstructs: `prenorm` (DINOSAUR / VideoSAUR) or `normed`.
    pub layer: Layer,
    /// Feature-cache root written by `spotlight features` (`feature_cache`, required; `--keys` for the
    /// similarity loss). Relative paths are relative to the working directory.
    pub cache: Option<String>,
}

impl Default for BackboneConfig {
    fn default() -> Self {
        Self { kind: BackboneKind::ColorPatches, patch: 8, dim: 64, sigma: 4.0, seed: 0, chroma: false, weights: None, interpolation: None, layer: Layer::Prenorm, cache: None }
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
    /// Precomputed features, read by the clips' (dataset, camera, episode, frames).
    Cache(Box<FeatureCache>),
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
        if cfg.backbone.kind == BackboneKind::FeatureCache {
            return Self::open_cache(cfg);
        }
        let unit_range = match cfg.data.source {
            DataSource::Synthetic => true,
            // Shard-backed sources go through the clip loader.
            _ => !cfg.data.loader.normalize,
        };
        Self::with_options(&cfg.backbone, device, kind, unit_range)
    }

    /// The feature cache of a run, checked against what the loader and the losses will ask of it.
    fn open_cache(run: &PretrainConfig) -> Result<Self> {
        let root = run.backbone.cache.as_deref().filter(|c| !c.is_empty()).ok_or_else(|| {
            Error::Other("backbone.kind = \"feature_cache\" needs backbone.cache (a `spotlight features --out` directory)".into())
        })?;
        let bad = |reason: String| Error::Config { path: format!("backbone.cache `{root}`").into(), reason };
        let cache = FeatureCache::open(std::path::Path::new(root)).map_err(|e| bad(e.to_string()))?;
        let m = cache.manifest();
        let l = &run.data.loader;
        if run.data.source == DataSource::Synthetic {
            return Err(bad("the cache holds features of shard frames; set data.source = \"shards\" (or \"embedded\")".into()));
        }
        if l.resolution as i64 != m.config.resolution || l.crop != CropMode::Center || l.hflip_prob != 0.0 || l.resize_short_side.is_some_and(|s| s != l.resolution) {
            return Err(bad(format!(
                "the cache holds centre crops at {0}² without flips; set data.loader.resolution = {0}, crop = \"center\", hflip_prob = 0 (and no resize_short_side)",
                m.config.resolution
            )));
        }
        if m.config.crop != preprocess::Crop::Center {
            return Err(bad(format!("the cache was built with crop {:?}; the clip loader's masks match only `center`", m.config.crop)));
        }
        if run.loss.similarity_weight > 0.0 && !m.config.keys {
            return Err(bad("loss.similarity_weight > 0 needs the block keys: rebuild the cache with `spotlight features --keys`".into()));
        }
        Ok(Backbone::Cache(Box::new(cache)))
    }

    fn with_options(cfg: &BackboneConfig, device: Device, kind: Kind, normalize: bool) -> Result<Self> {
        match cfg.kind {
            BackboneKind::ColorPatches => {
                if cfg.patch <= 0 || cfg.dim <= 0 {
                    return Err(Error::Other(format!("backbone: patch {} and dim {} must be positive", cfg.patch, cfg.dim)));
                }
                Ok(Backbone::ColorPatches(ColorPatches::new(cfg.patch, cfg.dim, cfg.sigma, cfg.seed, cfg.chroma, device)))
            }
            BackboneKind::FeatureCache => Err(Error::Other("backbone.kind = \"feature_cache\" is opened per run (`Backbone::for_run`)".into())),
            BackboneKind::Dinov2 => {
                let spec = cfg.weights.as_deref().filter(|w| !w.is_empty()).ok_or_else(|| {
                    Error::Other("backbone.kind = \"dinov2\" needs backbone.weights (a checkpoint path or HF hub id)".into())
                })?;
                let opts = LoadOptions { device, kind, config: None, interpolation: cfg.interpolation };
                let model = Dinov2::load_with(spec, &opts).map_err(|e| Error::Other(format!("backbone.weights `{spec}`: {e}")))?;
                if cfg.layer == Layer::Normed && !model.config().final_norm {
                    return Err(Error::Other(format!("backbone.layer = \"normed\" but `{spec}` has no final norm (`norm.*`)")));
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
            Backbone::Cache(c) => {
                let m = c.manifest();
                (m.embed_dim, m.config.resolution / m.grid[0].max(1))
            }
        }
    }

    /// Patch grid for frames of `size` (H, W).
    pub fn grid(&self, size: (i64, i64)) -> Result<(i64, i64)> {
        if let Backbone::Cache(c) = self {
            let g = c.manifest().grid;
            return Ok((g[0], g[1]));
        }
        let ((h, w), (_, patch)) = (size, self.dims());
        if h % patch != 0 || w % patch != 0 {
            return Err(Error::Other(format!("frames {h}×{w} are not a multiple of the backbone patch {patch}")));
        }
        Ok((h / patch, w / patch))
    }

    /// Frozen features of every frame of `clips` (B·T, P, D) on `device`: the backbone run on the frames,
    /// or the cached features of the clips' frames.
    pub fn features(&self, clips: &Clips, device: Device) -> Result<Features> {
        let Backbone::Cache(cache) = self else {
            let frames = clips.frames_tensor().to_device(device);
            let s = frames.size();
            return self.forward(&frames.view([s[0] * s[1], 3, s[3], s[4]]));
        };
        if clips.refs.len() != clips.b {
            return Err(Error::Data(format!("{} clips but {} clip references: the feature cache needs shard clips", clips.b, clips.refs.len())));
        }
        let (mut tokens, mut keys) = (Vec::with_capacity(clips.b), Vec::new());
        for r in &clips.refs {
            let f = cache.frames(&r.dataset, &r.camera, r.episode, &r.frames).map_err(|e| Error::Data(e.to_string()))?;
            tokens.push(f.features);
            keys.extend(f.keys);
        }
        let tokens = Tensor::cat(&tokens, 0).to_device(device);
        let keys = if keys.is_empty() { tokens.shallow_clone() } else { Tensor::cat(&keys, 0).to_device(device) };
        Ok(Features { tokens, keys })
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
                let out = model.forward(&x).map_err(|e| Error::Other(format!("DINOv2 backbone: {e}")))?;
                let tokens = out.layer(*layer).map_err(|e| Error::Other(e.to_string()))?.to_kind(Kind::Float);
                Ok(Features { tokens, keys: out.keys.to_kind(Kind::Float) })
            }
            Backbone::Cache(_) => Err(Error::Other("a feature-cache backbone has no pixel path: use `Backbone::features` with shard clips".into())),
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
        let x = crate::seeded(0, || Tensor::rand([2, 3, 28, 28], tch::kind::FLOAT_CPU));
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
