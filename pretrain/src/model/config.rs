//! Model hyper-parameters (the `[model]` table of a pretrain config; docs/configs.md).
use serde::{Deserialize, Serialize};

/// GRU hidden state of the slot-attention update (model-spec §0.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GruHidden {
    /// videosaur: the LayerNorm-ed slots.
    Normed,
    /// ocl/DINOSAUR and SAVi: the previous, un-normalised slots.
    Raw,
}

/// Re-normalisation of the slot-softmaxed attention over inputs (model-spec §0.7).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttnRenorm {
    /// ocl and videosaur: `(A + ε) / Σ_inputs (A + ε)`.
    AddEps,
    /// SAVi: `A / (Σ_inputs A + ε)`.
    DivEps,
}

/// Logit scaling of the transformer attention in predictor and allocator (model-spec §0.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TransformerScale {
    /// videosaur's `q / head_dim**-0.5`: logits × √head_dim (needed to reuse released weights).
    Videosaur,
    /// Standard scaled dot product: logits ÷ √head_dim.
    Standard,
}

/// Which decoder reconstructs the features.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DecoderKind {
    /// DINOSAUR MLP decoder: each slot broadcast to every patch + pos emb, alpha softmax over slots.
    Mlp,
    /// VideoSAUR SlotMixer: transformer allocator over patch queries, slot mixing, MLP renderer.
    SlotMixer,
}

/// Architecture of the slot model. Defaults = the `tiny.toml` scale with videosaur numerics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Number of slots K during training (can be changed at inference: all slots share one Gaussian).
    pub num_slots: i64,
    /// Slot dimension Ds (also the slot-attention k/q/v dim and the decoder's internal dim).
    pub slot_dim: i64,
    /// Hidden width of the feature MLP `encoder.output_transform` (videosaur: 2 × feature dim).
    pub feature_mlp_hidden: i64,
    /// Slot-attention iterations on the first frame (VideoSAUR 3).
    pub iters_first: i64,
    /// Slot-attention iterations on later frames (VideoSAUR 2).
    pub iters: i64,
    /// Hidden width of the residual MLP after the GRU (DINOSAUR 4·Ds); 0 = no MLP (VideoSAUR).
    pub slot_mlp_hidden: i64,
    /// Epsilon of the attention re-normalisation.
    pub attn_eps: f64,
    /// GRU hidden state: `normed` (videosaur) or `raw` (ocl/DINOSAUR).
    pub gru_hidden: GruHidden,
    /// Attention re-normalisation: `add_eps` (ocl, videosaur) or `div_eps` (SAVi).
    pub attn_renorm: AttnRenorm,
    /// Predictor/allocator logit scale: `videosaur` (× √head_dim) or `standard` (÷ √head_dim).
    pub transformer_scale: TransformerScale,
    /// Transformer blocks of the predictor; 0 = no predictor (every frame starts from the initial slots).
    pub predictor_blocks: usize,
    /// Attention heads of predictor and allocator.
    pub heads: i64,
    /// Decoder: `mlp` (DINOSAUR) or `slot_mixer` (VideoSAUR).
    pub decoder: DecoderKind,
    /// Hidden widths of the decoder MLP (`mlp`) or renderer (`slot_mixer`).
    pub decoder_hidden: Vec<i64>,
    /// Transformer blocks of the SlotMixer allocator.
    pub allocator_blocks: usize,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            num_slots: 5,
            slot_dim: 64,
            feature_mlp_hidden: 128,
            iters_first: 3,
            iters: 2,
            slot_mlp_hidden: 256,
            attn_eps: 1e-8,
            gru_hidden: GruHidden::Normed,
            attn_renorm: AttnRenorm::AddEps,
            transformer_scale: TransformerScale::Videosaur,
            predictor_blocks: 1,
            heads: 4,
            decoder: DecoderKind::Mlp,
            decoder_hidden: vec![256, 256, 256],
            allocator_blocks: 2,
        }
    }
}

/// Sizes the model needs from the data/backbone side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IoDims {
    /// Feature dim of the backbone tokens (768 for ViT-B).
    pub feature_dim: i64,
    /// Patches per frame P (the decoder's position embedding has one row per patch).
    pub num_patches: i64,
    /// Extra decoder outputs per patch for the temporal-similarity logits (0 or P).
    pub sim_outputs: i64,
}
