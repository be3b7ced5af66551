//! videosaur's `networks.TransformerEncoder` (pre-norm blocks, no final norm): the predictor over
//! slots and the SlotMixer allocator (cross-attention to slot memory).
//! Keys per block: `self_attn.{qkv,out_proj}`, `linear1`, `linear2`, `norm1`, `norm2`.
use super::config::TransformerScale;
use super::layers::{Init, LayerNorm, Linear};
use tch::{Tensor, nn};

/// Multi-head attention with a packed `qkv` projection (rows 0:D = Q, D:2D = K, 2D:3D = V).
#[derive(Debug)]
pub struct Attention {
    qkv: Linear,
    out_proj: Linear,
    dim: i64,
    heads: i64,
    scale: TransformerScale,
}

impl Attention {
    pub fn new(p: nn::Path, dim: i64, heads: i64, scale: TransformerScale) -> Self {
        // Xavier per q/k/v block (model-spec §3.5): bound computed for a (dim, dim) block.
        let qkv = Linear::new(&p / "qkv", dim, 3 * dim, true, Init::Xavier);
        let b = (6.0 / (2 * dim) as f64).sqrt();
        tch::no_grad(|| {
            let _ = qkv.weight.shallow_clone().uniform_(-b, b);
        });
        Self { qkv, out_proj: Linear::new(&p / "out_proj", dim, dim, true, Init::Xavier), dim, heads, scale }
    }

    fn split_heads(&self, x: &Tensor) -> Tensor {
        let (b, n, _) = x.size3().unwrap_or((0, 0, 0));
        x.reshape([b, n, self.heads, self.dim / self.heads]).transpose(1, 2)
    }

    /// `x` (B, N, D) attends to `memory` (B, M, D), or to itself when `memory` is None.
    pub fn forward(&self, x: &Tensor, memory: Option<&Tensor>) -> Tensor {
        let k = x.kind();
        let w = super::layers::cast(&self.qkv.weight, k);
        let bias = self.qkv.bias.as_ref().map(|b| super::layers::cast(b, k));
        let d = self.dim;
        let (q, kk, v) = match memory {
            None => {
                let qkv = x.linear(&w, bias.as_ref());
                let parts = qkv.split(d, -1);
                (parts[0].shallow_clone(), parts[1].shallow_clone(), parts[2].shallow_clone())
            }
            Some(mem) => {
                let q = x.linear(&w.narrow(0, 0, d), bias.as_ref().map(|b| b.narrow(0, 0, d)));
                let kv = mem.linear(&w.narrow(0, d, 2 * d), bias.as_ref().map(|b| b.narrow(0, d, 2 * d)));
                let parts = kv.split(d, -1);
                (q, parts[0].shallow_clone(), parts[1].shallow_clone())
            }
        };
        let (q, kk, v) = (self.split_heads(&q), self.split_heads(&kk), self.split_heads(&v));
        let hd = (d / self.heads) as f64;
        // videosaur computes `q / scale` with scale = hd^-0.5, i.e. multiplies by √hd (model-spec §0.5).
        let factor = match self.scale {
            TransformerScale::Videosaur => hd.sqrt(),
            TransformerScale::Standard => 1.0 / hd.sqrt(),
        };
        let attn = (q.matmul(&kk.transpose(-2, -1)) * factor).softmax(-1, None);
        let out = attn.matmul(&v).transpose(1, 2);
        let (b, n) = (out.size()[0], out.size()[1]);
        self.out_proj.forward(&out.reshape([b, n, d]))
    }
}

/// Pre-norm block: `x += Attn(LN1(x)[, memory])`; `x += Linear2(ReLU(Linear1(LN2(x))))`.
#[derive(Debug)]
pub struct Block {
    norm1: LayerNorm,
    self_attn: Attention,
    norm2: LayerNorm,
    linear1: Linear,
    linear2: Linear,
}

impl Block {
    pub fn new(p: nn::Path, dim: i64, heads: i64, ff_dim: i64, scale: TransformerScale) -> Self {
        Self {
            norm1: LayerNorm::new(&p / "norm1", dim, 1e-5),
            self_attn: Attention::new(&p / "self_attn", dim, heads, scale),
            norm2: LayerNorm::new(&p / "norm2", dim, 1e-5),
            linear1: Linear::new(&p / "linear1", dim, ff_dim, true, Init::TorchZeroBias),
            linear2: Linear::new(&p / "linear2", ff_dim, dim, true, Init::TorchZeroBias),
        }
    }

    pub fn forward(&self, x: &Tensor, memory: Option<&Tensor>) -> Tensor {
        let x = x + self.self_attn.forward(&self.norm1.forward(x), memory);
        let h = self.linear2.forward(&self.linear1.forward(&self.norm2.forward(&x)).relu());
        x + h
    }
}

/// A stack of `Block`s under `blocks.N`.
#[derive(Debug)]
pub struct TransformerEncoder {
    blocks: Vec<Block>,
}

impl TransformerEncoder {
    pub fn new(p: nn::Path, dim: i64, n_blocks: usize, heads: i64, ff_dim: i64, scale: TransformerScale) -> Self {
        let p = p / "blocks";
        let blocks = (0..n_blocks)
            .map(|i| Block::new(&p / i.to_string().as_str(), dim, heads, ff_dim, scale))
            .collect();
        Self { blocks }
    }

    pub fn forward(&self, x: &Tensor, memory: Option<&Tensor>) -> Tensor {
        self.blocks.iter().fold(x.shallow_clone(), |h, b| b.forward(&h, memory))
    }
}
