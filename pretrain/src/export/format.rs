//! `config.json` of an export (format version 1), field for field the dataclasses of
//! `python/spotlight_encoder/config.py`; docs/export.md is the contract. Unknown keys are errors on both sides.
use crate::backbone::Interpolation;
use crate::model::{AttnRenorm, DecoderKind, GruHidden, IoDims, ModelConfig, TransformerScale};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

pub const FORMAT: &str = "spotlight-slot-encoder";
pub const FORMAT_VERSION: u32 = 1;
pub const WEIGHTS_FILE: &str = "encoder.safetensors";
pub const CONFIG_FILE: &str = "config.json";
pub const CARD_FILE: &str = "README.md";
/// Where the backbone's tensors sit inside `encoder.safetensors` (videosaur's DINOSAUR key tree).
pub const BACKBONE_PREFIX: &str = "encoder.backbone.model.";

/// The whole `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExportDoc {
    /// Always [`FORMAT`].
    pub format: String,
    /// [`FORMAT_VERSION`]; readers refuse other versions.
    pub format_version: u32,
    /// Everything needed to rebuild the network.
    pub model: ExportModel,
    /// Checksums of the files next to `config.json`.
    #[serde(default)]
    pub files: BTreeMap<String, FileInfo>,
    /// Provenance for the model card (free-form: name, mixture, steps, metrics, source checkpoint).
    #[serde(default)]
    pub training: serde_json::Value,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileInfo {
    pub sha256: String,
    pub bytes: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExportModel {
    pub backbone: BackboneSpec,
    pub feature_mlp: FeatureMlpSpec,
    pub slots: SlotsSpec,
    pub corrector: CorrectorSpec,
    /// `None`: an image model (every frame starts from the initial slots).
    pub predictor: Option<PredictorSpec>,
    /// `None`: exported without decoder (Python only; `spotlight encode` needs the decoder masks).
    pub decoder: Option<DecoderSpec>,
    pub input: InputSpec,
    pub numerics: NumericsSpec,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackboneKind {
    Dinov2,
    /// The trainer's CPU stand-in (`model::color_patches`).
    ColorPatches,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackboneSpec {
    pub kind: BackboneKind,
    /// Token width D (= feature dim of `color_patches`).
    pub embed_dim: i64,
    pub depth: i64,
    pub num_heads: i64,
    pub patch_size: i64,
    /// Side of the stored position-embedding grid.
    pub pos_grid: i64,
    pub num_register_tokens: i64,
    pub layerscale: bool,
    pub interpolation: Interpolation,
    /// `"embedded"` or a reference: a safetensors path relative to the export (Python and Rust) or an
    /// HF hub id (Rust only).
    pub weights: String,
    pub weights_sha256: Option<String>,
    pub color_sigma: f64,
    pub color_seed: u64,
    /// `color_patches` on `rgb − mean(rgb)` (absent in older exports = false).
    #[serde(default)]
    pub color_chroma: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeatureMlpSpec {
    pub hidden_dim: i64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlotsSpec {
    pub num_slots: i64,
    pub dim: i64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorrectorSpec {
    pub iters_first: i64,
    pub iters: i64,
    pub mlp_hidden: Option<i64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictorSpec {
    pub n_blocks: usize,
    pub n_heads: i64,
    /// `None` = 4 · slot dim.
    pub hidden_dim: Option<i64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecoderSpec {
    pub kind: DecoderKind,
    pub hidden_dims: Vec<i64>,
    pub n_blocks: usize,
    pub n_heads: i64,
    /// Output channels that reconstruct the backbone features.
    pub feature_channels: i64,
    /// Whether P temporal-similarity logits follow them.
    pub similarity_channels: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    /// [H, W] the backbone sees.
    pub resolution: [i64; 2],
    pub mean: [f32; 3],
    pub std: [f32; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NumericsSpec {
    pub gru_hidden: GruHidden,
    pub attn_renorm: AttnRenorm,
    pub transformer_scale: TransformerScale,
    pub eps: f64,
}

impl ExportModel {
    /// Patch grid (rows, cols) at the configured resolution.
    pub fn grid(&self) -> (i64, i64) {
        let p = self.backbone.patch_size.max(1);
        (self.input.resolution[0] / p, self.input.resolution[1] / p)
    }

    /// The trainer's architecture description: maps `model::ModelConfig` + `IoDims` onto this format.
    pub fn from_trainer(m: &ModelConfig, io: IoDims, backbone: BackboneSpec, input: InputSpec) -> Self {
        Self {
            backbone,
            feature_mlp: FeatureMlpSpec { hidden_dim: m.feature_mlp_hidden },
            slots: SlotsSpec { num_slots: m.num_slots, dim: m.slot_dim },
            corrector: CorrectorSpec {
                iters_first: m.iters_first,
                iters: m.iters,
                mlp_hidden: (m.slot_mlp_hidden > 0).then_some(m.slot_mlp_hidden),
            },
            predictor: (m.predictor_blocks > 0).then(|| PredictorSpec { n_blocks: m.predictor_blocks, n_heads: m.heads, hidden_dim: Some(4 * m.slot_dim) }),
            decoder: Some(DecoderSpec {
                kind: m.decoder,
                hidden_dims: m.decoder_hidden.clone(),
                n_blocks: m.allocator_blocks,
                n_heads: m.heads,
                feature_channels: io.feature_dim,
                similarity_channels: io.sim_outputs > 0,
            }),
            input,
            numerics: NumericsSpec { gru_hidden: m.gru_hidden, attn_renorm: m.attn_renorm, transformer_scale: m.transformer_scale, eps: m.attn_eps },
        }
    }

    /// The inverse of [`Self::from_trainer`]; `Err` names what the tch model cannot express.
    pub fn to_trainer(&self) -> Result<(ModelConfig, IoDims), String> {
        let d = self.slots.dim;
        let dec = self.decoder.as_ref().ok_or("this export has no decoder; `spotlight encode` needs the decoder masks (Python can load it)")?;
        if dec.feature_channels != self.backbone.embed_dim {
            return Err(format!(
                "decoder.feature_channels = {} but the backbone has {} channels; the tch decoder always reconstructs the features",
                dec.feature_channels, self.backbone.embed_dim
            ));
        }
        let heads = match &self.predictor {
            Some(p) if dec.kind == DecoderKind::SlotMixer && p.n_heads != dec.n_heads => {
                return Err(format!("predictor.n_heads {} != decoder.n_heads {}: the tch model shares one head count", p.n_heads, dec.n_heads));
            }
            Some(p) => p.n_heads,
            None => dec.n_heads,
        };
        if let Some(p) = &self.predictor
            && p.hidden_dim.is_some_and(|h| h != 4 * d)
        {
            return Err(format!("predictor.hidden_dim {:?} != 4 × slot dim {}", p.hidden_dim, 4 * d));
        }
        let (gh, gw) = self.grid();
        let p = gh * gw;
        let cfg = ModelConfig {
            num_slots: self.slots.num_slots,
            slot_dim: d,
            feature_mlp_hidden: self.feature_mlp.hidden_dim,
            iters_first: self.corrector.iters_first,
            iters: self.corrector.iters,
            slot_mlp_hidden: self.corrector.mlp_hidden.unwrap_or(0),
            attn_eps: self.numerics.eps,
            gru_hidden: self.numerics.gru_hidden,
            attn_renorm: self.numerics.attn_renorm,
            transformer_scale: self.numerics.transformer_scale,
            predictor_blocks: self.predictor.as_ref().map_or(0, |p| p.n_blocks),
            heads,
            decoder: dec.kind,
            decoder_hidden: dec.hidden_dims.clone(),
            allocator_blocks: dec.n_blocks,
        };
        let io = IoDims { feature_dim: self.backbone.embed_dim, num_patches: p, sim_outputs: if dec.similarity_channels { p } else { 0 } };
        Ok((cfg, io))
    }
}

impl ExportModel {
    /// DINOv2 ViT-S/14 at 224 px (16×16 patches) with the VideoSAUR ytvis slot model (K = 7, Ds = 64,
    /// 1 predictor block, SlotMixer 3 blocks / renderer 1024³): the default of `spotlight bench encode`.
    pub fn bench_preset() -> Self {
        let cfg = ModelConfig {
            num_slots: 7,
            slot_dim: 64,
            feature_mlp_hidden: 768,
            slot_mlp_hidden: 0,
            predictor_blocks: 1,
            heads: 4,
            decoder: DecoderKind::SlotMixer,
            decoder_hidden: vec![1024; 3],
            allocator_blocks: 3,
            ..Default::default()
        };
        let io = IoDims { feature_dim: 384, num_patches: 256, sim_outputs: 256 };
        let backbone = BackboneSpec {
            kind: BackboneKind::Dinov2,
            embed_dim: 384,
            depth: 12,
            num_heads: 6,
            patch_size: 14,
            pos_grid: 37,
            num_register_tokens: 0,
            layerscale: true,
            interpolation: Interpolation::Antialias,
            weights: "embedded".into(),
            weights_sha256: None,
            color_sigma: 0.0,
            color_seed: 0,
            color_chroma: false,
        };
        let mean = crate::backbone::preprocess::IMAGENET_MEAN;
        let std = crate::backbone::preprocess::IMAGENET_STD;
        Self::from_trainer(&cfg, io, backbone, InputSpec { resolution: [224, 224], mean, std })
    }
}
