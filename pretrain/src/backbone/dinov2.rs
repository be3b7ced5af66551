//! DINOv2 ViT in tch. The VarStore paths equal the official checkpoint keys (`patch_embed.proj`,
//! `cls_token`, `pos_embed`, `register_tokens`, `blocks.N.{norm1, attn.qkv, attn.proj, ls1.gamma, norm2,
//! mlp.fc1, mlp.fc2 | mlp.w12, mlp.w3, ls2.gamma}`, `norm`), like candle's dinov2.rs.
//! Forward = official `forward_features` (model-spec.md §1.2) plus the last block's attention keys.

use super::config::{Dinov2Config, Ffn, HfConfig, Interpolation};
use crate::error::{Error, Result, TorchContext};
use super::{keys, load};
use std::collections::BTreeMap;
use std::path::Path;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

/// Which token features a consumer wants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layer {
    /// Last block output before the final LayerNorm: what DINOSAUR / VideoSAUR reconstruct.
    Prenorm,
    /// After the final LayerNorm (HF `last_hidden_state`).
    Normed,
}

impl std::str::FromStr for Layer {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "prenorm" => Ok(Self::Prenorm),
            "normed" => Ok(Self::Normed),
            _ => Err(Error::Invalid(format!("unknown layer `{s}` (expected prenorm | normed)"))),
        }
    }
}

/// One forward pass. P = patch tokens (row-major grid), CLS and registers dropped.
#[derive(Debug)]
pub struct Dinov2Output {
    /// Last block output before the final norm, [N, P, D].
    pub prenorm: Tensor,
    /// After the final norm, [N, P, D]; `None` for checkpoints without `norm.*` (videosaur).
    pub normed: Option<Tensor>,
    /// CLS token [N, D], after the final norm when it exists.
    pub cls: Tensor,
    /// Keys of the last block's attention (`attn.qkv` output rows D..2D, bias included, heads
    /// concatenated head-major), [N, P, D]: the temporal-similarity target (model-spec.md §0.3).
    pub keys: Tensor,
    /// Patch grid (rows, cols).
    pub grid: (i64, i64),
}

impl Dinov2Output {
    pub fn layer(&self, layer: Layer) -> Result<&Tensor> {
        match layer {
            Layer::Prenorm => Ok(&self.prenorm),
            Layer::Normed => self.normed.as_ref().ok_or_else(|| Error::Invalid("these weights have no final norm (`norm.*`): use the prenorm layer".into())),
        }
    }
}

/// Loading options; `Default` = CPU, fp32, architecture and interpolation inferred from the weights.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// Device the model runs on.
    pub device: Device,
    /// Weight/activation dtype: `Float`, or `BFloat16` (CUDA).
    pub kind: Kind,
    /// Expected architecture; `None` infers it from key shapes and HF config.json.
    pub config: Option<Dinov2Config>,
    /// Overrides the position-embedding rule (default: official rule for the checkpoint kind).
    pub interpolation: Option<Interpolation>,
}

impl Default for LoadOptions {
    fn default() -> Self {
        Self { device: Device::Cpu, kind: Kind::Float, config: None, interpolation: None }
    }
}

/// `SwiGLU` blocks of the giant model, or the plain GELU MLP.
enum FeedForward {
    Mlp { fc1: nn::Linear, fc2: nn::Linear },
    Swiglu { w12: nn::Linear, w3: nn::Linear },
}

impl FeedForward {
    fn forward(&self, x: &Tensor) -> Tensor {
        match self {
            Self::Mlp { fc1, fc2 } => fc2.forward(&fc1.forward(x).gelu("none")),
            Self::Swiglu { w12, w3 } => {
                let h = w12.forward(x);
                let parts = h.chunk(2, -1);
                w3.forward(&(parts[0].silu() * &parts[1]))
            }
        }
    }
}

struct Block {
    norm1: nn::LayerNorm,
    qkv: nn::Linear,
    proj: nn::Linear,
    ls1: Tensor,
    norm2: nn::LayerNorm,
    ffn: FeedForward,
    ls2: Tensor,
    heads: i64,
}

impl Block {
    fn new(p: &nn::Path, cfg: &Dinov2Config) -> Self {
        let d = cfg.embed_dim;
        let ln = nn::LayerNormConfig { eps: cfg.layer_norm_eps, ..Default::default() };
        let lin = nn::LinearConfig::default();
        let attn = p / "attn";
        let mlp = p / "mlp";
        let ffn = match cfg.ffn {
            Ffn::Mlp => FeedForward::Mlp {
                fc1: nn::linear(&mlp / "fc1", d, cfg.mlp_hidden, lin),
                fc2: nn::linear(&mlp / "fc2", cfg.mlp_hidden, d, lin),
            },
            Ffn::Swiglu => FeedForward::Swiglu {
                w12: nn::linear(&mlp / "w12", d, 2 * cfg.mlp_hidden, lin),
                w3: nn::linear(&mlp / "w3", cfg.mlp_hidden, d, lin),
            },
        };
        Self {
            norm1: nn::layer_norm(p / "norm1", vec![d], ln),
            qkv: nn::linear(&attn / "qkv", d, 3 * d, lin),
            proj: nn::linear(&attn / "proj", d, d, lin),
            ls1: (p / "ls1").var("gamma", &[d], nn::Init::Const(1.0)),
            norm2: nn::layer_norm(p / "norm2", vec![d], ln),
            ffn,
            ls2: (p / "ls2").var("gamma", &[d], nn::Init::Const(1.0)),
            heads: cfg.num_heads,
        }
    }

    /// Pre-norm block; also returns the qkv key slice when asked (last block only).
    fn forward(&self, x: &Tensor, want_keys: bool) -> (Tensor, Option<Tensor>) {
        let (b, n, d) = x.size3().unwrap_or((0, 0, 0));
        let qkv = self.qkv.forward(&self.norm1.forward(x));
        let keys = want_keys.then(|| qkv.narrow(2, d, d));
        let qkv = qkv.reshape([b, n, 3, self.heads, d / self.heads]).permute([2, 0, 3, 1, 4]);
        let (q, k, v) = (qkv.get(0), qkv.get(1), qkv.get(2));
        let a = Tensor::scaled_dot_product_attention(&q, &k, &v, None::<Tensor>, 0.0, false, None, false);
        let a = a.transpose(1, 2).reshape([b, n, d]);
        let x = x + self.proj.forward(&a) * &self.ls1;
        let y = self.ffn.forward(&self.norm2.forward(&x));
        (x + y * &self.ls2, keys)
    }
}

/// A frozen DINOv2 backbone. `Send` but not `Sync` (tch tensors): run it on one thread.
pub struct Dinov2 {
    cfg: Dinov2Config,
    vs: nn::VarStore,
    patch_embed: nn::Conv2D,
    cls_token: Tensor,
    pos_embed: Tensor,
    register_tokens: Option<Tensor>,
    blocks: Vec<Block>,
    norm: Option<nn::LayerNorm>,
    kind: Kind,
    batch_chunk: i64,
}

/// Default images per forward chunk: bounds activation memory for large batches.
pub const DEFAULT_BATCH_CHUNK: i64 = 64;

impl Dinov2 {
    fn build(cfg: Dinov2Config, device: Device) -> Result<Self> {
        cfg.validate()?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let d = cfg.embed_dim;
        let patch_embed = nn::conv2d(
            &root / "patch_embed" / "proj",
            3,
            d,
            cfg.patch_size,
            nn::ConvConfig { stride: cfg.patch_size, ..Default::default() },
        );
        let tok = nn::Init::Randn { mean: 0.0, stdev: 0.02 };
        let n_pos = 1 + cfg.native_grid * cfg.native_grid;
        let cls_token = root.var("cls_token", &[1, 1, d], tok);
        let pos_embed = root.var("pos_embed", &[1, n_pos, d], tok);
        let register_tokens = (cfg.num_register_tokens > 0).then(|| root.var("register_tokens", &[1, cfg.num_register_tokens, d], tok));
        let blocks = (0..cfg.depth).map(|i| Block::new(&(&root / "blocks" / i), &cfg)).collect();
        let norm = cfg
            .final_norm
            .then(|| nn::layer_norm(&root / "norm", vec![d], nn::LayerNormConfig { eps: cfg.layer_norm_eps, ..Default::default() }));
        Ok(Self { cfg, vs, patch_embed, cls_token, pos_embed, register_tokens, blocks, norm, kind: Kind::Float, batch_chunk: DEFAULT_BATCH_CHUNK })
    }

    /// Random weights (tch default inits, tokens ~ N(0, 0.02)) from `seed`: for tests and tiny CPU runs.
    pub fn from_config_random(cfg: Dinov2Config, seed: i64, device: Device) -> Result<Self> {
        let mut m = crate::seeded(seed, || Self::build(cfg, device))?;
        m.vs.freeze();
        Ok(m)
    }

    /// Loads a checkpoint by path (file or directory) or HF hub id, e.g. `facebook/dinov2-base`.
    pub fn load(spec: &str, device: Device, kind: Kind) -> Result<Self> {
        Self::load_with(spec, &LoadOptions { device, kind, ..Default::default() })
    }

    pub fn load_with(spec: &str, opts: &LoadOptions) -> Result<Self> {
        let files = load::resolve(spec)?;
        let hf = files.config.as_deref().map(load::read_hf_config).transpose()?;
        let mut raw = Vec::new();
        for f in &files.files {
            raw.extend(load::read_tensors(f)?);
        }
        let path = files.files.first().map(|p| p.as_path()).unwrap_or(Path::new(spec));
        let mut tensors = keys::canonicalize(path, raw)?;
        // The masked-image-modelling token is never used for feature extraction.
        tensors.remove("mask_token");
        let shapes: BTreeMap<String, Vec<i64>> = tensors.iter().map(|(k, t)| (k.clone(), t.size())).collect();
        let mut cfg = match &opts.config {
            Some(c) => c.clone(),
            None => Dinov2Config::infer(&shapes, hf.as_ref()).map_err(|e| Error::format(path, e.to_string()))?,
        };
        if let Some(rule) = opts.interpolation {
            cfg.interpolation = rule;
        }
        // The initial values are overwritten, but building draws from the global generator: under the lock.
        let mut model = crate::seeded(0, || Self::build(cfg, opts.device))?;
        model.copy_weights(path, tensors)?;
        model.vs.freeze();
        model.set_kind(opts.kind);
        Ok(model)
    }

    /// Copies canonical tensors into the VarStore after checking names and shapes both ways.
    fn copy_weights(&mut self, path: &Path, mut tensors: BTreeMap<String, Tensor>) -> Result<()> {
        let vars = self.vs.variables();
        let mut missing: Vec<String> = vars.keys().filter(|k| !tensors.contains_key(*k)).cloned().collect();
        let mut unexpected: Vec<String> = tensors.keys().filter(|k| !vars.contains_key(*k)).cloned().collect();
        let mut shapes: Vec<String> = vars
            .iter()
            .filter_map(|(k, v)| {
                let t = tensors.get(k)?;
                (t.size() != v.size()).then(|| format!("{k}: file {:?} vs model {:?}", t.size(), v.size()))
            })
            .collect();
        if !(missing.is_empty() && unexpected.is_empty() && shapes.is_empty()) {
            missing.sort();
            unexpected.sort();
            shapes.sort();
            return Err(Error::KeyMismatch { path: path.to_path_buf(), arch: describe(&self.cfg), missing, unexpected, shapes });
        }
        tch::no_grad(|| -> Result<()> {
            for (name, mut var) in vars {
                if let Some(src) = tensors.remove(&name) {
                    // Copy (not set_data): the variable keeps its own dtype, so bf16 files load into fp32.
                    var.f_copy_(&src).ctx(|| format!("{}: copying `{name}`", path.display()))?;
                }
            }
            Ok(())
        })
    }

    /// Casts weights (and hence activations) to `kind`: `Float`, or `BFloat16` on CUDA.
    pub fn set_kind(&mut self, kind: Kind) {
        self.vs.set_kind(kind);
        self.kind = kind;
    }

    /// Images per internal forward chunk (≥ 1).
    pub fn set_batch_chunk(&mut self, n: i64) {
        self.batch_chunk = n.max(1);
    }

    pub fn config(&self) -> &Dinov2Config {
        &self.cfg
    }
    pub fn embed_dim(&self) -> i64 {
        self.cfg.embed_dim
    }
    pub fn patch_size(&self) -> i64 {
        self.cfg.patch_size
    }
    pub fn num_patches(&self, h: i64, w: i64) -> i64 {
        let (gh, gw) = self.cfg.grid(h, w);
        gh * gw
    }
    pub fn device(&self) -> Device {
        self.vs.device()
    }
    pub fn kind(&self) -> Kind {
        self.kind
    }
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// Runs the backbone on ImageNet-normalized images `[N, 3, H, W]` (any float dtype / device;
    /// moved to the model chunk by chunk). Outputs live on the model's device in its dtype.
    pub fn forward(&self, images: &Tensor) -> Result<Dinov2Output> {
        let size = images.size();
        let p = self.cfg.patch_size;
        if size.len() != 4 || size[1] != 3 || size[2] < p || size[3] < p || size[0] == 0 {
            return Err(Error::Input(format!("expected images [N≥1, 3, H≥{p}, W≥{p}], got {size:?}")));
        }
        if !images.is_floating_point() {
            return Err(Error::Input(format!("expected normalized float images, got {:?}", images.kind())));
        }
        // tch's infallible ops panic on libtorch errors (e.g. CUDA out of memory); the shapes are checked
        // above, so what is left is an environment failure, reported as an error instead of a crash.
        let run = std::panic::AssertUnwindSafe(|| {
            tch::no_grad(|| {
                let outs: Vec<_> = images.split(self.batch_chunk, 0).iter().map(|c| self.forward_chunk(c)).collect();
                concat(outs)
            })
        });
        std::panic::catch_unwind(run).map_err(|e| {
            let msg = e.downcast_ref::<String>().cloned().or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
            Error::Torch { context: format!("DINOv2 forward of {size:?}"), source: tch::TchError::Torch(msg) }
        })
    }

    fn forward_chunk(&self, x: &Tensor) -> Dinov2Output {
        let (h, w) = (x.size()[2], x.size()[3]);
        let x = x.to_device(self.device()).to_kind(self.kind);
        let t = self.patch_embed.forward(&x);
        let (b, gh, gw) = (t.size()[0], t.size()[2], t.size()[3]);
        let t = t.flatten(2, 3).transpose(1, 2);
        let t = Tensor::cat(&[self.cls_token.expand([b, -1, -1], false), t], 1);
        let t = t + self.pos_embed_for(gh, gw, h == w);
        let r = self.cfg.num_register_tokens;
        let t = match &self.register_tokens {
            Some(reg) => Tensor::cat(&[t.narrow(1, 0, 1), reg.expand([b, -1, -1], false), t.narrow(1, 1, gh * gw)], 1),
            None => t,
        };
        let last = self.blocks.len().saturating_sub(1);
        let mut t = t;
        let mut keys = None;
        for (i, blk) in self.blocks.iter().enumerate() {
            let (y, k) = blk.forward(&t, i == last);
            t = y;
            keys = k.or(keys);
        }
        let n = gh * gw;
        let keys = keys.unwrap_or_else(|| t.zeros_like()).narrow(1, 1 + r, n).contiguous();
        let prenorm = t.narrow(1, 1 + r, n).contiguous();
        let (normed, cls) = match &self.norm {
            Some(norm) => {
                let y = norm.forward(&t);
                (Some(y.narrow(1, 1 + r, n).contiguous()), y.select(1, 0))
            }
            None => (None, t.select(1, 0)),
        };
        Dinov2Output { prenorm, normed, cls, keys, grid: (gh, gw) }
    }

    /// The position table for a `gh × gw` grid (model-spec.md §1.3). Resampling runs in fp32 like every
    /// reference; the native grid of a square input is used as is (the references skip it too).
    fn pos_embed_for(&self, gh: i64, gw: i64, square_input: bool) -> Tensor {
        let m = self.cfg.native_grid;
        if gh == m && gw == m && square_input {
            return self.pos_embed.shallow_clone();
        }
        let d = self.cfg.embed_dim;
        let cls = self.pos_embed.narrow(1, 0, 1);
        let grid = self.pos_embed.narrow(1, 1, m * m).reshape([1, m, m, d]).permute([0, 3, 1, 2]).to_kind(Kind::Float);
        let grid = match self.cfg.interpolation {
            Interpolation::Official => {
                let (sh, sw) = ((gh as f64 + 0.1) / m as f64, (gw as f64 + 0.1) / m as f64);
                grid.upsample_bicubic2d([gh, gw], false, sh, sw)
            }
            Interpolation::Antialias => grid.internal_upsample_bicubic2d_aa([gh, gw], false, None, None),
            Interpolation::Bicubic => grid.upsample_bicubic2d([gh, gw], false, None, None),
        };
        let grid = grid.to_kind(self.kind).permute([0, 2, 3, 1]).reshape([1, gh * gw, d]);
        Tensor::cat(&[cls, grid], 1)
    }
}

fn concat(mut outs: Vec<Dinov2Output>) -> Dinov2Output {
    if outs.len() == 1
        && let Some(o) = outs.pop()
    {
        return o;
    }
    let grid = outs.first().map_or((0, 0), |o| o.grid);
    let cat = |f: &dyn Fn(&Dinov2Output) -> &Tensor| Tensor::cat(&outs.iter().map(f).collect::<Vec<_>>(), 0);
    let normed = outs.iter().all(|o| o.normed.is_some()).then(|| {
        Tensor::cat(&outs.iter().filter_map(|o| o.normed.as_ref()).collect::<Vec<_>>(), 0)
    });
    Dinov2Output { prenorm: cat(&|o| &o.prenorm), normed, cls: cat(&|o| &o.cls), keys: cat(&|o| &o.keys), grid }
}

fn describe(cfg: &Dinov2Config) -> String {
    format!(
        "DINOv2 D={} depth={} heads={} ffn={:?}({}) patch={} grid={}² registers={} final_norm={}",
        cfg.embed_dim, cfg.depth, cfg.num_heads, cfg.ffn, cfg.mlp_hidden, cfg.patch_size, cfg.native_grid, cfg.num_register_tokens, cfg.final_norm
    )
}

/// The HF config.json of a spec, if any (used to pick HF's own interpolation for parity runs).
pub fn hf_config(spec: &str) -> Result<Option<HfConfig>> {
    load::resolve(spec)?.config.as_deref().map(load::read_hf_config).transpose()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> Dinov2Config {
        Dinov2Config { embed_dim: 32, depth: 2, num_heads: 2, mlp_hidden: 64, native_grid: 4, ..Default::default() }
    }

    #[test]
    fn shapes_chunking_and_native_grid() {
        let mut m = Dinov2::from_config_random(tiny(), 0, Device::Cpu).unwrap();
        let x = crate::seeded(0, || Tensor::randn([5, 3, 56, 42], tch::kind::FLOAT_CPU));
        let a = m.forward(&x).unwrap();
        assert_eq!(a.prenorm.size(), [5, 12, 32]);
        assert_eq!(a.keys.size(), [5, 12, 32]);
        assert_eq!(a.cls.size(), [5, 32]);
        assert_eq!(a.grid, (4, 3));
        m.set_batch_chunk(2);
        let b = m.forward(&x).unwrap();
        let diff = (&a.prenorm - &b.prenorm).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "chunked forward differs by {diff}");
        assert_eq!(m.num_patches(56, 42), 12);
        assert!(m.forward(&Tensor::zeros([1, 1, 56, 56], tch::kind::FLOAT_CPU)).is_err());
    }

    #[test]
    fn key_mismatch_lists_keys() {
        let dir = tempfile::tempdir().unwrap();
        let m = Dinov2::from_config_random(tiny(), 0, Device::Cpu).unwrap();
        let mut named: Vec<(String, Tensor)> = m.var_store().variables().into_iter().filter(|(k, _)| k != "blocks.1.mlp.fc2.bias").collect();
        named.push(("blocks.1.mlp.fc3.bias".into(), Tensor::zeros([32], tch::kind::FLOAT_CPU)));
        let path = dir.path().join("w.safetensors");
        Tensor::write_safetensors(&named, &path).unwrap();
        let err = Dinov2::load(path.to_str().unwrap(), Device::Cpu, Kind::Float).err().unwrap().to_string();
        assert!(err.contains("missing keys [blocks.1.mlp.fc2.bias]") && err.contains("unexpected keys [blocks.1.mlp.fc3.bias]"), "{err}");
    }
}
