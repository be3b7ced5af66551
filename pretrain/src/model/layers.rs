//! Minimal layers whose parameters live in a `VarStore` under PyTorch's names (`weight`, `bias`).
//!
//! Hand-written instead of `tch::nn::Linear`/`LayerNorm` for one reason: mixed precision. tch's
//! autocast is fp16-only (rust-crates.md §6), so for bf16 every layer casts its fp32 master weight to
//! the activation's dtype on the fly (autograd routes the gradient back to the fp32 weight), and
//! LayerNorm always computes in fp32.
use tch::{Kind, Tensor, nn};

/// Casts `t` to `kind` only when it differs (no copy in the fp32 path).
pub(crate) fn cast(t: &Tensor, kind: Kind) -> Tensor {
    if t.kind() == kind { t.shallow_clone() } else { t.to_kind(kind) }
}

/// How a `Linear` is initialised when training from scratch (model-spec.md §3.5).
#[derive(Debug, Clone, Copy)]
pub enum Init {
    /// PyTorch `nn.Linear` default weights (U(±1/√in)) and zero bias (videosaur MLPs).
    TorchZeroBias,
    /// PyTorch default weights and bias (slot-attention projections, GRU).
    Torch,
    /// Xavier-uniform weights, zero bias (transformer attention, SlotMixer projections).
    Xavier,
}

/// `y = x Wᵀ + b`, weight `(out, in)` as in PyTorch.
#[derive(Debug)]
pub struct Linear {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
}

impl Linear {
    pub fn new(p: nn::Path, inp: i64, out: i64, bias: bool, init: Init) -> Self {
        let bound = 1.0 / (inp as f64).sqrt();
        let weight = match init {
            Init::Xavier => {
                let b = (6.0 / (inp + out) as f64).sqrt();
                p.uniform("weight", &[out, inp], -b, b)
            }
            Init::Torch | Init::TorchZeroBias => p.uniform("weight", &[out, inp], -bound, bound),
        };
        let bias = bias.then(|| match init {
            Init::Torch => p.uniform("bias", &[out], -bound, bound),
            Init::TorchZeroBias | Init::Xavier => p.zeros("bias", &[out]),
        });
        Self { weight, bias }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let k = x.kind();
        x.linear(&cast(&self.weight, k), self.bias.as_ref().map(|b| cast(b, k)))
    }
}

/// LayerNorm over the last dimension; computed in fp32 whatever the activation dtype.
#[derive(Debug)]
pub struct LayerNorm {
    pub weight: Tensor,
    pub bias: Tensor,
    dim: i64,
    eps: f64,
}

impl LayerNorm {
    pub fn new(p: nn::Path, dim: i64, eps: f64) -> Self {
        Self { weight: p.ones("weight", &[dim]), bias: p.zeros("bias", &[dim]), dim, eps }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let k = x.kind();
        cast(x, Kind::Float)
            .layer_norm([self.dim], Some(&self.weight), Some(&self.bias), self.eps, true)
            .to_kind(k)
    }
}

/// One entry of an `nn.Sequential` MLP; the index of each entry is its key (`layers.N`).
#[derive(Debug)]
enum Layer {
    Norm(LayerNorm),
    Linear(Linear),
    Relu,
}

/// videosaur's `MLP` / ocl's `build_two_layer_mlp`: optional leading LayerNorm, Linear layers with ReLU
/// between them (and optionally after the last one), optional residual. Keys: `layers.{i}`.
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<Layer>,
    residual: bool,
}

/// Shape and flags of an `Mlp`.
#[derive(Debug, Clone)]
pub struct MlpSpec {
    /// Input dim, then the output dim of each Linear.
    pub dims: Vec<i64>,
    pub initial_layer_norm: bool,
    pub final_relu: bool,
    pub residual: bool,
    pub ln_eps: f64,
    pub init: Init,
}

impl Mlp {
    pub fn new(p: nn::Path, spec: &MlpSpec) -> Self {
        let p = p / "layers";
        let mut layers = Vec::new();
        if spec.initial_layer_norm {
            layers.push(Layer::Norm(LayerNorm::new(&p / "0", spec.dims[0], spec.ln_eps)));
        }
        let n = spec.dims.len() - 1;
        for (i, w) in spec.dims.windows(2).enumerate() {
            let idx = layers.len().to_string();
            layers.push(Layer::Linear(Linear::new(&p / idx.as_str(), w[0], w[1], true, spec.init)));
            if i + 1 < n || spec.final_relu {
                layers.push(Layer::Relu);
            }
        }
        Self { layers, residual: spec.residual }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = x.shallow_clone();
        for l in &self.layers {
            h = match l {
                Layer::Norm(n) => n.forward(&h),
                Layer::Linear(lin) => lin.forward(&h),
                Layer::Relu => h.relu(),
            };
        }
        if self.residual { x + h } else { h }
    }
}
