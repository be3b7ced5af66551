//! Slot initializer and slot attention (the corrector), videosaur `initializers.RandomInit` and
//! `groupers.SlotAttention` with the ocl variants selectable (model-spec §2.1, §0.6, §0.7).
use super::config::{AttnRenorm, GruHidden, ModelConfig};
use super::layers::{Init, LayerNorm, Linear, Mlp, MlpSpec};
use tch::{Tensor, nn};

/// One learned Gaussian shared by all slots: `slot = mean + exp(log_std) · ε`. Keys `mean`, `log_std` (1,1,Ds).
#[derive(Debug)]
pub struct Initializer {
    pub mean: Tensor,
    pub log_std: Tensor,
}

impl Initializer {
    pub fn new(p: nn::Path, dim: i64) -> Self {
        // videosaur RandomInit: μ = 0, log σ = log(dim^-0.5).
        let log_std = p.var("log_std", &[1, 1, dim], nn::Init::Const(-0.5 * (dim as f64).ln()));
        Self { mean: p.zeros("mean", &[1, 1, dim]), log_std }
    }

    /// `noise` (B, K, Ds) ~ N(0, I), drawn by the caller from its seeded RNG (so runs are reproducible
    /// and resumable). K is whatever the noise says.
    pub fn forward(&self, noise: &Tensor) -> Tensor {
        let k = noise.kind();
        super::layers::cast(&self.mean, k) + super::layers::cast(&self.log_std.exp(), k) * noise
    }
}

/// Slot attention with a GRU update. Keys: `to_q/to_k/to_v` (no bias), `gru.{weight,bias}_{ih,hh}`,
/// `norm_features`, `norm_slots`, optional `mlp.layers.{0,1,3}`.
#[derive(Debug)]
pub struct SlotAttention {
    to_q: Linear,
    to_k: Linear,
    to_v: Linear,
    gru_w_ih: Tensor,
    gru_w_hh: Tensor,
    gru_b_ih: Tensor,
    gru_b_hh: Tensor,
    norm_features: LayerNorm,
    norm_slots: LayerNorm,
    mlp: Option<Mlp>,
    dim: i64,
    eps: f64,
    gru_hidden: GruHidden,
    renorm: AttnRenorm,
}

impl SlotAttention {
    pub fn new(p: nn::Path, cfg: &ModelConfig) -> Self {
        let d = cfg.slot_dim;
        let g = &p / "gru";
        // PyTorch GRUCell default init: U(±1/√hidden) for every weight and bias.
        let b = 1.0 / (d as f64).sqrt();
        let mlp = (cfg.slot_mlp_hidden > 0).then(|| {
            let spec = MlpSpec {
                dims: vec![d, cfg.slot_mlp_hidden, d],
                initial_layer_norm: true,
                final_relu: false,
                residual: true,
                ln_eps: 1e-5,
                init: Init::TorchZeroBias,
            };
            Mlp::new(&p / "mlp", &spec)
        });
        Self {
            to_q: Linear::new(&p / "to_q", d, d, false, Init::Torch),
            to_k: Linear::new(&p / "to_k", d, d, false, Init::Torch),
            to_v: Linear::new(&p / "to_v", d, d, false, Init::Torch),
            gru_w_ih: g.uniform("weight_ih", &[3 * d, d], -b, b),
            gru_w_hh: g.uniform("weight_hh", &[3 * d, d], -b, b),
            gru_b_ih: g.uniform("bias_ih", &[3 * d], -b, b),
            gru_b_hh: g.uniform("bias_hh", &[3 * d], -b, b),
            norm_features: LayerNorm::new(&p / "norm_features", d, 1e-5),
            norm_slots: LayerNorm::new(&p / "norm_slots", d, 1e-5),
            mlp,
            dim: d,
            eps: cfg.attn_eps,
            gru_hidden: cfg.gru_hidden,
            renorm: cfg.attn_renorm,
        }
    }

    /// `slots` (B, K, Ds), `features` (B, N, Ds) → (slots (B, K, Ds), masks (B, K, N)); the masks are the
    /// slot-softmaxed attention of the last iteration before re-normalisation (model-spec §0.7).
    pub fn forward(&self, slots: &Tensor, features: &Tensor, iters: i64) -> (Tensor, Tensor) {
        let features = self.norm_features.forward(features);
        let keys = self.to_k.forward(&features);
        let values = self.to_v.forward(&features);
        let mut slots = slots.shallow_clone();
        let mut masks = Tensor::new();
        for _ in 0..iters {
            let (s, m) = self.step(&slots, &keys, &values);
            slots = s;
            masks = m;
        }
        (slots, masks)
    }

    fn step(&self, slots: &Tensor, keys: &Tensor, values: &Tensor) -> (Tensor, Tensor) {
        let size = slots.size();
        let (b, k, d) = (size[0], size[1], self.dim);
        let normed = self.norm_slots.forward(slots);
        let q = self.to_q.forward(&normed);
        let dots = q.matmul(&keys.transpose(1, 2)) * (d as f64).powf(-0.5);
        let attn = dots.softmax(1, None);
        let weights = match self.renorm {
            AttnRenorm::AddEps => {
                let a = &attn + self.eps;
                &a / a.sum_dim_intlist(-1, true, None)
            }
            AttnRenorm::DivEps => &attn / (attn.sum_dim_intlist(-1, true, None) + self.eps),
        };
        let updates = weights.matmul(values);
        let hidden = match self.gru_hidden {
            GruHidden::Normed => &normed,
            GruHidden::Raw => slots,
        };
        let kind = updates.kind();
        let c = |t: &Tensor| super::layers::cast(t, kind);
        let new = updates.reshape([b * k, d]).gru_cell(
            &hidden.reshape([b * k, d]),
            &c(&self.gru_w_ih),
            &c(&self.gru_w_hh),
            Some(c(&self.gru_b_ih)),
            Some(c(&self.gru_b_hh)),
        );
        let new = new.reshape([b, k, d]);
        let new = match &self.mlp {
            Some(mlp) => mlp.forward(&new),
            None => new,
        };
        (new, attn)
    }
}
