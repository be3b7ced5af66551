//! Feature decoders: DINOSAUR's MLP decoder and VideoSAUR's SlotMixer (model-spec §2.1, §3.3).
use super::config::{DecoderKind, IoDims, ModelConfig};
use super::layers::{Init, LayerNorm, Linear, Mlp, MlpSpec, cast};
use super::transformer::TransformerEncoder;
use tch::{Tensor, nn};

/// Decoder output for B frames: reconstruction (B, P, out) and slot masks (B, K, P).
#[derive(Debug)]
pub struct Decoded {
    pub recon: Tensor,
    pub masks: Tensor,
}

#[derive(Debug)]
pub enum Decoder {
    Mlp(MlpDecoder),
    SlotMixer(SlotMixerDecoder),
}

impl Decoder {
    pub fn new(p: nn::Path, cfg: &ModelConfig, io: IoDims) -> Self {
        match cfg.decoder {
            DecoderKind::Mlp => Decoder::Mlp(MlpDecoder::new(p, cfg, io)),
            DecoderKind::SlotMixer => Decoder::SlotMixer(SlotMixerDecoder::new(p, cfg, io)),
        }
    }

    /// `slots` (B, K, Ds) → reconstruction of the P patches and masks.
    pub fn forward(&self, slots: &Tensor) -> Decoded {
        match self {
            Decoder::Mlp(d) => d.forward(slots),
            Decoder::SlotMixer(d) => d.forward(slots),
        }
    }
}

/// DINOSAUR `MLPDecoder`: keys `pos_emb` (1,1,P,Ds), `mlp.layers.{0,2,4,6}` (last out = out_dim + 1 alpha).
#[derive(Debug)]
pub struct MlpDecoder {
    pos_emb: Tensor,
    mlp: Mlp,
}

impl MlpDecoder {
    pub fn new(p: nn::Path, cfg: &ModelConfig, io: IoDims) -> Self {
        let d = cfg.slot_dim;
        let mut dims = vec![d];
        dims.extend(&cfg.decoder_hidden);
        dims.push(io.feature_dim + io.sim_outputs + 1);
        let spec = MlpSpec { dims, initial_layer_norm: false, final_relu: false, residual: false, ln_eps: 1e-5, init: Init::TorchZeroBias };
        Self {
            pos_emb: p.randn("pos_emb", &[1, 1, io.num_patches, d], 0.0, (d as f64).powf(-0.5)),
            mlp: Mlp::new(&p / "mlp", &spec),
        }
    }

    fn forward(&self, slots: &Tensor) -> Decoded {
        let x = slots.unsqueeze(2) + cast(&self.pos_emb, slots.kind()); // (B, K, P, Ds)
        let out = self.mlp.forward(&x); // (B, K, P, out + 1)
        let n_out = out.size()[3] - 1;
        let (recon_k, alpha) = (out.narrow(3, 0, n_out), out.narrow(3, n_out, 1));
        let masks = alpha.softmax(1, None); // over slots
        let recon = (&recon_k * &masks).sum_dim_intlist(1, false, None);
        Decoded { recon, masks: masks.squeeze_dim(3) }
    }
}

/// VideoSAUR `SlotMixerDecoder`: keys `pos_emb` (1,P,Ds), `allocator.blocks.N.*`, `renderer.layers.{0,2,4}`,
/// `to_q`, `to_k`, `norm_q`, `norm_k`, `norm_memory`, `output_transform`.
#[derive(Debug)]
pub struct SlotMixerDecoder {
    pos_emb: Tensor,
    norm_memory: LayerNorm,
    allocator: TransformerEncoder,
    norm_q: LayerNorm,
    norm_k: LayerNorm,
    to_q: Linear,
    to_k: Linear,
    renderer: Mlp,
    output_transform: Linear,
    dim: i64,
}

impl SlotMixerDecoder {
    pub fn new(p: nn::Path, cfg: &ModelConfig, io: IoDims) -> Self {
        let d = cfg.slot_dim;
        let mut dims = vec![d];
        dims.extend(&cfg.decoder_hidden);
        let last = *dims.last().unwrap_or(&d);
        let spec = MlpSpec { dims, initial_layer_norm: false, final_relu: true, residual: false, ln_eps: 1e-5, init: Init::TorchZeroBias };
        Self {
            pos_emb: p.randn("pos_emb", &[1, io.num_patches, d], 0.0, (d as f64).powf(-0.5)),
            norm_memory: LayerNorm::new(&p / "norm_memory", d, 1e-5),
            allocator: TransformerEncoder::new(&p / "allocator", d, cfg.allocator_blocks, cfg.heads, 4 * d, cfg.transformer_scale),
            norm_q: LayerNorm::new(&p / "norm_q", d, 1e-5),
            norm_k: LayerNorm::new(&p / "norm_k", d, 1e-5),
            to_q: Linear::new(&p / "to_q", d, d, false, Init::Xavier),
            to_k: Linear::new(&p / "to_k", d, d, false, Init::Xavier),
            renderer: Mlp::new(&p / "renderer", &spec),
            output_transform: Linear::new(&p / "output_transform", last, io.feature_dim + io.sim_outputs, true, Init::Xavier),
            dim: d,
        }
    }

    fn forward(&self, slots: &Tensor) -> Decoded {
        let b = slots.size()[0];
        let pos = cast(&self.pos_emb, slots.kind());
        let queries = pos.expand([b, -1, -1], false);
        let memory = self.norm_memory.forward(slots);
        let x = self.allocator.forward(&queries, Some(&memory));
        let q = self.to_q.forward(&self.norm_q.forward(&x));
        let k = self.to_k.forward(&self.norm_k.forward(slots));
        let attn = (q.matmul(&k.transpose(1, 2)) * (self.dim as f64).powf(-0.5)).softmax(-1, None); // (B, P, K)
        // Mixed values are the raw slots; the position embedding is added again (model-spec §0.10).
        let mixed = attn.matmul(slots) + pos;
        let recon = self.output_transform.forward(&self.renderer.forward(&mixed));
        Decoded { recon, masks: attn.transpose(1, 2) }
    }
}
