//! [`Parts`]: the architecture spec and every tensor of an encoder, read from a training run or an export.
use super::format::*;
use super::{Error, Result};
use crate::backbone::{Dinov2, Layer, st_io};
use crate::train::backbone::{Backbone, BackboneKind as TrainBackbone};
use crate::train::{PretrainConfig, checkpoint};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor};

/// An encoder before it is built: spec + tensors (keys = `encoder.safetensors` keys) + provenance.
pub struct Parts {
    pub spec: ExportModel,
    pub tensors: BTreeMap<String, Tensor>,
    pub training: serde_json::Value,
    /// The run / checkpoint / export directory this came from (relative backbone references resolve here).
    pub source: PathBuf,
}

/// Whether `path` is an export directory (its `config.json` names the export format).
pub fn is_export(path: &Path) -> bool {
    std::fs::read(path.join(CONFIG_FILE))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .is_some_and(|v| v.get("format").and_then(|f| f.as_str()) == Some(FORMAT))
}

pub fn sha256_file(path: &Path) -> Result<String> {
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 22];
    loop {
        let n = f.read(&mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex::encode(h.finalize()))
}

impl Parts {
    /// A run directory, a checkpoint directory, or an export directory.
    pub fn open(path: &Path) -> Result<Self> {
        if is_export(path) { Self::from_export(path) } else { Self::from_run(path) }
    }

    /// Reads and checks an export: format + version, checksums, then the tensors.
    pub fn from_export(dir: &Path) -> Result<Self> {
        let doc = read_doc(dir)?;
        for (name, info) in &doc.files {
            let path = dir.join(name);
            let len = std::fs::metadata(&path).map_err(|e| Error::io(&path, e))?.len();
            if len != info.bytes {
                return Err(Error::format(&path, format!("{len} bytes, config.json says {} (truncated or replaced)", info.bytes)));
            }
            if sha256_file(&path)? != info.sha256 {
                return Err(Error::format(&path, "sha256 mismatch with config.json (file corrupted or replaced)"));
            }
        }
        let path = dir.join(WEIGHTS_FILE);
        let loaded = st_io::read(&path)?;
        if let Some(v) = loaded.metadata.get("format_version")
            && v != &FORMAT_VERSION.to_string()
        {
            return Err(Error::format(&path, format!("header format_version {v} != {FORMAT_VERSION}")));
        }
        Ok(Self { spec: doc.model, tensors: loaded.tensors.into_iter().collect(), training: doc.training, source: dir.to_path_buf() })
    }

    /// The newest checkpoint of a run (or one checkpoint directory), mapped onto the export key tree.
    pub fn from_run(path: &Path) -> Result<Self> {
        let dir = checkpoint::resolve(path)?;
        let ck = checkpoint::load(&dir)?;
        let cfg: PretrainConfig = serde_json::from_value(ck.state["config"].clone())
            .map_err(|e| Error::format(dir.join(checkpoint::STATE_FILE), format!("config: {e}")))?;
        let mut tensors = ck.model;
        let (res_h, res_w) = crate::train::frame_size(&cfg);
        let (backbone, input, io) = match cfg.backbone.kind {
            TrainBackbone::ColorPatches => {
                let bb = Backbone::new(&cfg.backbone, Device::Cpu)?;
                let (io, _) = crate::train::io_dims(&cfg, &bb)?;
                let Backbone::ColorPatches(c) = &bb else {
                    return Err(Error::format(&dir, "backbone.kind = color_patches built another backbone"));
                };
                let (proj, phase) = c.tensors();
                tensors.insert(format!("{BACKBONE_PREFIX}proj"), proj.shallow_clone());
                tensors.insert(format!("{BACKBONE_PREFIX}phase"), phase.shallow_clone());
                let spec = BackboneSpec {
                    kind: BackboneKind::ColorPatches,
                    embed_dim: c.dim(),
                    depth: 0,
                    num_heads: 0,
                    patch_size: c.patch(),
                    pos_grid: 0,
                    num_register_tokens: 0,
                    layerscale: false,
                    interpolation: crate::backbone::Interpolation::Antialias,
                    weights: "embedded".into(),
                    weights_sha256: None,
                    color_sigma: cfg.backbone.sigma,
                    color_seed: cfg.backbone.seed,
                    color_chroma: cfg.backbone.chroma,
                };
                // The synthetic source feeds [0, 1] RGB straight to this backbone.
                (spec, InputSpec { resolution: [res_h, res_w], mean: [0.0; 3], std: [1.0; 3] }, io)
            }
            TrainBackbone::Dinov2 | TrainBackbone::FeatureCache => {
                // A cache-trained run exports the DINOv2 the cache was computed with.
                let (bb_cfg, cache_sha) = match cfg.backbone.kind {
                    TrainBackbone::FeatureCache => cache_backbone(&cfg, &dir)?,
                    _ => (cfg.backbone.clone(), None),
                };
                // The exported encoder reconstructs pre-norm tokens (it drops the final norm).
                if bb_cfg.layer != Layer::Prenorm {
                    return Err(Error::format(&dir, "backbone.layer = \"normed\": export supports prenorm-trained runs only"));
                }
                // Same weights and interpolation rule as in training (backbone.weights / backbone.interpolation).
                let bb = Backbone::new(&bb_cfg, Device::Cpu)?;
                let (io, _) = crate::train::io_dims(&cfg, &bb)?;
                let Backbone::Dinov2 { model, .. } = &bb else {
                    return Err(Error::format(&dir, "backbone.kind = dinov2 built another backbone"));
                };
                if let Some(want) = cache_sha {
                    let sha = crate::features::weights_sha256(model)?;
                    if sha != want {
                        let (root, weights) = (cfg.backbone.cache.as_deref().unwrap_or_default(), bb_cfg.weights.as_deref().unwrap_or_default());
                        return Err(Error::format(&dir, format!("`{weights}` is not the model the cache `{root}` was computed with (weights sha256 {sha} ≠ the cache's {want})")));
                    }
                }
                let spec = dinov2_spec(model);
                tensors.extend(dinov2_tensors(model));
                let mean = crate::backbone::preprocess::IMAGENET_MEAN;
                let std = crate::backbone::preprocess::IMAGENET_STD;
                // Encode inputs are [0, 1] RGB; the encoder applies the ImageNet normalisation the trainer saw.
                (spec, InputSpec { resolution: [res_h, res_w], mean, std }, io)
            }
        };
        let spec = ExportModel::from_trainer(&cfg.model, io, backbone, input);
        let step = ck.state["step"].as_u64().unwrap_or(0);
        let training = serde_json::json!({
            "name": path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
            "source": "spotlight pretrain",
            "checkpoint": dir.display().to_string(),
            "steps": step,
            "mixture": describe_data(&cfg),
            "metrics": last_metrics(path, step),
        });
        Ok(Self { spec, tensors, training, source: dir })
    }
}

impl Parts {
    /// Random weights for `spec` (the trainer's initialisation, seeded): tests, benchmarks, smoke runs.
    pub fn random(spec: ExportModel, seed: i64) -> Result<Self> {
        let (cfg, io) = spec.to_trainer().map_err(Error::Input)?;
        let vs = tch::nn::VarStore::new(Device::Cpu);
        crate::seeded(seed, || crate::model::SlotModel::new(&vs.root(), &cfg, io));
        let mut tensors: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
        let b = &spec.backbone;
        match b.kind {
            BackboneKind::ColorPatches => {
                let c = crate::model::color_patches::ColorPatches::new(b.patch_size, b.embed_dim, b.color_sigma, b.color_seed, b.color_chroma, Device::Cpu);
                let (proj, phase) = c.tensors();
                tensors.insert(format!("{BACKBONE_PREFIX}proj"), proj.shallow_clone());
                tensors.insert(format!("{BACKBONE_PREFIX}phase"), phase.shallow_clone());
            }
            BackboneKind::Dinov2 => {
                let model = Dinov2::from_config_random(dinov2_config(b, 4 * b.embed_dim), seed, Device::Cpu)?;
                tensors.extend(dinov2_tensors(&model));
            }
        }
        let training = serde_json::json!({"name": "random", "source": format!("random weights, seed {seed}")});
        Ok(Self { spec, tensors, training, source: PathBuf::from("(random)") })
    }
}

/// The tch backbone's architecture for an export's DINOv2 section (no final norm: features are pre-norm).
pub(crate) fn dinov2_config(spec: &BackboneSpec, mlp_hidden: i64) -> crate::backbone::Dinov2Config {
    crate::backbone::Dinov2Config {
        embed_dim: spec.embed_dim,
        depth: spec.depth,
        num_heads: spec.num_heads,
        mlp_hidden,
        ffn: crate::backbone::Ffn::Mlp,
        patch_size: spec.patch_size,
        native_grid: spec.pos_grid,
        num_register_tokens: spec.num_register_tokens,
        layer_norm_eps: 1e-6,
        interpolation: spec.interpolation,
        final_norm: false,
    }
}

/// `config.json` → [`ExportDoc`], refusing other formats and versions before parsing the rest.
pub fn read_doc(dir: &Path) -> Result<ExportDoc> {
    let path = dir.join(CONFIG_FILE);
    let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
    let value: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| Error::format(&path, format!("not valid JSON: {e}")))?;
    let format = value.get("format").and_then(|v| v.as_str());
    if format != Some(FORMAT) {
        return Err(Error::format(&path, format!("format is {format:?}, expected \"{FORMAT}\"")));
    }
    let version = value.get("format_version").and_then(|v| v.as_u64());
    if version != Some(FORMAT_VERSION as u64) {
        return Err(Error::format(&path, format!("unknown format_version {version:?}; this spotlight reads version {FORMAT_VERSION}")));
    }
    serde_json::from_value(value).map_err(|e| Error::format(&path, e.to_string()))
}

pub(crate) fn dinov2_spec(model: &Dinov2) -> BackboneSpec {
    let c = model.config();
    BackboneSpec {
        kind: BackboneKind::Dinov2,
        embed_dim: c.embed_dim,
        depth: c.depth,
        num_heads: c.num_heads,
        patch_size: c.patch_size,
        pos_grid: c.native_grid,
        num_register_tokens: c.num_register_tokens,
        layerscale: true,
        interpolation: c.interpolation,
        weights: "embedded".into(),
        weights_sha256: None,
        color_sigma: 0.0,
        color_seed: 0,
        color_chroma: false,
    }
}

/// Backbone tensors under [`BACKBONE_PREFIX`]; the final norm is dropped (the feature path never uses it,
/// as in videosaur checkpoints).
pub(crate) fn dinov2_tensors(model: &Dinov2) -> Vec<(String, Tensor)> {
    let mut out: Vec<(String, Tensor)> = model
        .var_store()
        .variables()
        .into_iter()
        .filter(|(k, _)| !k.starts_with("norm.") && k != "mask_token")
        .map(|(k, v)| (format!("{BACKBONE_PREFIX}{k}"), v.to_kind(Kind::Float)))
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

fn describe_data(cfg: &PretrainConfig) -> String {
    match cfg.data.source {
        crate::train::config::DataSource::Synthetic => {
            let s = &cfg.data.synthetic;
            format!("synthetic moving shapes ({}×{} px, {} frames per clip, seed {})", s.resolution, s.resolution, s.clip_len, s.seed)
        }
        crate::train::config::DataSource::Shards => format!("shards: {}", cfg.data.shards.join(", ")),
        crate::train::config::DataSource::Embedded => {
            let e = &cfg.data.embedded;
            let names: Vec<&str> = e.schemas.iter().map(|s| s.name()).collect();
            format!("embedded sample ({} × {} episodes, {}×{} px, seed {})", names.join(", "), e.episodes, e.size, e.size, e.seed)
        }
    }
}

/// The `metrics.jsonl` line of `step` (or the last one), for the model card.
fn last_metrics(run_dir: &Path, step: u64) -> serde_json::Value {
    let text = std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap_or_default();
    let lines: Vec<serde_json::Value> = text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    lines
        .iter()
        .find(|v| v.get("step").and_then(|s| s.as_u64()) == Some(step))
        .or(lines.last())
        .cloned()
        .unwrap_or(serde_json::Value::Null)
}

/// The DINOv2 behind a feature-cache run: the weights, interpolation rule and layer recorded in the cache's
/// features.json, and the sha256 of the weights the features were computed with (from a chunk's fingerprint;
/// only for fp32 caches, as the hash covers the dtype the model was loaded in).
fn cache_backbone(cfg: &PretrainConfig, dir: &Path) -> Result<(crate::train::backbone::BackboneConfig, Option<String>)> {
    let root = cfg.backbone.cache.clone().unwrap_or_default();
    let cache = crate::features::FeatureCache::open(Path::new(&root)).map_err(|e| Error::format(dir, format!("backbone.cache `{root}`: {e}")))?;
    let m = cache.manifest();
    let bb = crate::train::backbone::BackboneConfig {
        kind: TrainBackbone::Dinov2,
        weights: Some(m.config.backbone.clone()),
        interpolation: Some(m.interpolation),
        layer: m.config.layer,
        ..Default::default()
    };
    let Some(chunk) = m.chunks.first() else { return Ok((bb, None)) };
    let meta = st_io::read_metadata(&Path::new(&root).join(&chunk.path))?;
    let fp: serde_json::Value = meta.get("fingerprint").and_then(|f| serde_json::from_str(f).ok()).unwrap_or_default();
    let sha = (fp["precision"] == "Float").then(|| fp["weights_sha256"].as_str().map(str::to_string)).flatten();
    Ok((bb, sha))
}
