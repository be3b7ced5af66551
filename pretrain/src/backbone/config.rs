//! DINOv2 architecture: presets (S/B/L/G, with/without registers), inference from checkpoint shapes,
//! and HF `config.json` (model-spec.md §1.1).

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// How the 37×37 position-embedding table is resampled to another patch grid (model-spec.md §1.3).
/// At the native grid every rule is the identity and no resampling runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Interpolation {
    /// Official non-register hub models (and HF ≤ 4.44): bicubic with
    /// `scale_factor = (n + 0.1) / 37`, no antialias.
    Official,
    /// Official `_reg` models, timm, videosaur and HF `Dinov2WithRegistersModel`: bicubic to the
    /// target size with antialias. The released videosaur checkpoints were trained with this rule.
    Antialias,
    /// HF `Dinov2Model` in transformers 4.57: bicubic to the target size, no antialias, no offset.
    Bicubic,
}

impl std::str::FromStr for Interpolation {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "official" => Ok(Self::Official),
            "antialias" | "timm" | "videosaur" => Ok(Self::Antialias),
            "bicubic" | "hf" => Ok(Self::Bicubic),
            _ => Err(Error::Invalid(format!(
                "unknown interpolation `{s}` (expected official | antialias | bicubic)"
            ))),
        }
    }
}

/// Feed-forward block kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Ffn {
    /// `fc2(GELU(fc1(x)))` (S, B, L).
    Mlp,
    /// `w3(SiLU(x1) * x2)` with `x1, x2 = w12(x).chunk(2)` (giant).
    Swiglu,
}

/// The architecture of one DINOv2 ViT. Weights fix most of it; `num_heads` and `layer_norm_eps` are not
/// visible in shapes and come from HF `config.json` or the DINOv2 convention (head dim 64, eps 1e-6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Dinov2Config {
    /// Token width D (S 384, B 768, L 1024, G 1536).
    pub embed_dim: i64,
    /// Number of transformer blocks.
    pub depth: i64,
    /// Attention heads (D / 64 for every released DINOv2).
    pub num_heads: i64,
    /// Hidden width of the feed-forward block (4·D for MLP; for SwiGLU the width of `w3`'s input).
    pub mlp_hidden: i64,
    /// Feed-forward kind.
    pub ffn: Ffn,
    /// Patch size in pixels.
    pub patch_size: i64,
    /// Side of the square grid the position table was trained at (37 = 518 px / 14).
    pub native_grid: i64,
    /// Register tokens (0 or 4).
    pub num_register_tokens: i64,
    /// LayerNorm epsilon (1e-6 in every DINOv2).
    pub layer_norm_eps: f64,
    /// Position-embedding resampling rule for non-native grids.
    pub interpolation: Interpolation,
    /// Whether the final LayerNorm exists (videosaur checkpoints drop it; `normed` is then absent).
    pub final_norm: bool,
}

impl Default for Dinov2Config {
    fn default() -> Self {
        Self::preset(768, 12, 0)
    }
}

impl Dinov2Config {
    fn preset(d: i64, depth: i64, registers: i64) -> Self {
        Self {
            embed_dim: d,
            depth,
            num_heads: d / 64,
            mlp_hidden: 4 * d,
            ffn: Ffn::Mlp,
            patch_size: 14,
            native_grid: 37,
            num_register_tokens: registers,
            layer_norm_eps: 1e-6,
            interpolation: Self::default_interpolation(registers),
            final_norm: true,
        }
    }

    /// Named presets: `vits14`, `vitb14`, `vitl14`, `vitg14`, each optionally `_reg`.
    pub fn named(name: &str) -> Result<Self> {
        let (base, reg) = match name.strip_suffix("_reg") {
            Some(b) => (b, 4),
            None => (name, 0),
        };
        let mut cfg = match base {
            "vits14" => Self::preset(384, 12, reg),
            "vitb14" => Self::preset(768, 12, reg),
            "vitl14" => Self::preset(1024, 24, reg),
            "vitg14" => Self::preset(1536, 40, reg),
            _ => return Err(Error::Invalid(format!("unknown preset `{name}` (vits14, vitb14, vitl14, vitg14, +_reg)"))),
        };
        if base == "vitg14" {
            cfg.ffn = Ffn::Swiglu;
            cfg.mlp_hidden = swiglu_hidden(4 * 1536);
        }
        Ok(cfg)
    }

    /// The rule the official hub models use: +0.1 offset without registers, antialias with them.
    pub fn default_interpolation(registers: i64) -> Interpolation {
        if registers > 0 { Interpolation::Antialias } else { Interpolation::Official }
    }

    pub fn head_dim(&self) -> i64 {
        self.embed_dim / self.num_heads.max(1)
    }

    /// Patch grid for an input of `h × w` pixels (the conv drops a remainder, as every reference does).
    pub fn grid(&self, h: i64, w: i64) -> (i64, i64) {
        (h / self.patch_size, w / self.patch_size)
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(m));
        if self.embed_dim <= 0 || self.depth <= 0 || self.num_heads <= 0 || self.patch_size <= 0 {
            return bad(format!("sizes must be positive: {self:?}"));
        }
        if self.embed_dim % self.num_heads != 0 {
            return bad(format!("embed_dim {} is not divisible by num_heads {}", self.embed_dim, self.num_heads));
        }
        if self.native_grid <= 0 || self.mlp_hidden <= 0 || self.num_register_tokens < 0 {
            return bad(format!("native_grid, mlp_hidden must be positive and registers ≥ 0: {self:?}"));
        }
        if self.layer_norm_eps.is_nan() || self.layer_norm_eps <= 0.0 {
            return bad(format!("layer_norm_eps must be > 0, got {}", self.layer_norm_eps));
        }
        Ok(())
    }

    /// Infers the architecture from canonical (official) parameter names and shapes.
    /// `num_heads` follows the DINOv2 convention D / 64 unless `hf` (config.json) says otherwise.
    pub fn infer(shapes: &BTreeMap<String, Vec<i64>>, hf: Option<&HfConfig>) -> Result<Self> {
        let get = |k: &str| shapes.get(k).ok_or_else(|| Error::Invalid(format!("no `{k}` in the weights")));
        let cls = get("cls_token")?;
        let d = *cls.last().ok_or_else(|| Error::Invalid("`cls_token` has no dims".into()))?;
        let proj = get("patch_embed.proj.weight")?;
        let patch = proj.get(2).copied().ok_or_else(|| Error::Invalid(format!("`patch_embed.proj.weight` shape {proj:?} is not 4-D")))?;
        let pos = get("pos_embed")?;
        let n_pos = pos.get(1).copied().unwrap_or(0) - 1;
        let grid = (n_pos as f64).sqrt().round() as i64;
        if grid * grid != n_pos {
            return Err(Error::Invalid(format!("`pos_embed` {pos:?} is not 1 + a square grid")));
        }
        let depth = shapes
            .keys()
            .filter_map(|k| k.strip_prefix("blocks.")?.split('.').next()?.parse::<i64>().ok())
            .max()
            .map_or(0, |m| m + 1);
        let (ffn, mlp_hidden) = match (shapes.get("blocks.0.mlp.fc1.weight"), shapes.get("blocks.0.mlp.w3.weight")) {
            (Some(fc1), _) => (Ffn::Mlp, fc1[0]),
            (None, Some(w3)) => (Ffn::Swiglu, w3.get(1).copied().unwrap_or(0)),
            (None, None) => return Err(Error::Invalid("no `blocks.0.mlp.fc1` / `blocks.0.mlp.w3` in the weights".into())),
        };
        let registers = shapes.get("register_tokens").and_then(|s| s.get(1).copied()).unwrap_or(0);
        let mut cfg = Self {
            embed_dim: d,
            depth,
            num_heads: (d / 64).max(1),
            mlp_hidden,
            ffn,
            patch_size: patch,
            native_grid: grid,
            num_register_tokens: registers,
            layer_norm_eps: 1e-6,
            interpolation: Self::default_interpolation(registers),
            final_norm: shapes.contains_key("norm.weight"),
        };
        if let Some(hf) = hf {
            hf.check_against(&mut cfg)?;
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// The official SwiGLU hidden width: 2/3 of the MLP width, rounded up to a multiple of 8.
pub fn swiglu_hidden(mlp: i64) -> i64 {
    (mlp * 2 / 3 + 7) / 8 * 8
}

/// The fields of HF `Dinov2Config` / `Dinov2WithRegistersConfig` (config.json) that matter here.
/// Unknown fields are expected (HF writes many) and ignored.
#[derive(Debug, Clone, Deserialize)]
pub struct HfConfig {
    pub model_type: Option<String>,
    pub hidden_size: Option<i64>,
    pub num_hidden_layers: Option<i64>,
    pub num_attention_heads: Option<i64>,
    pub mlp_ratio: Option<f64>,
    pub layer_norm_eps: Option<f64>,
    pub patch_size: Option<i64>,
    pub image_size: Option<i64>,
    pub use_swiglu_ffn: Option<bool>,
    pub num_register_tokens: Option<i64>,
    pub hidden_act: Option<String>,
}

impl HfConfig {
    /// Takes heads and eps from config.json and cross-checks everything shapes already fixed.
    fn check_against(&self, cfg: &mut Dinov2Config) -> Result<()> {
        if let Some(t) = &self.model_type
            && !t.starts_with("dinov2")
        {
            return Err(Error::Invalid(format!("config.json model_type `{t}` is not a DINOv2 model")));
        }
        if let Some(act) = &self.hidden_act {
            let ok = matches!(act.as_str(), "gelu") || (cfg.ffn == Ffn::Swiglu);
            if !ok {
                return Err(Error::Invalid(format!("config.json hidden_act `{act}` is not supported (only exact `gelu`)")));
            }
        }
        let mut mismatch = Vec::new();
        let mut cmp = |name: &str, json: Option<i64>, weights: i64| {
            if let Some(j) = json
                && j != weights
            {
                mismatch.push(format!("{name}: config.json {j} vs weights {weights}"));
            }
        };
        cmp("hidden_size", self.hidden_size, cfg.embed_dim);
        cmp("num_hidden_layers", self.num_hidden_layers, cfg.depth);
        cmp("patch_size", self.patch_size, cfg.patch_size);
        cmp("image_size / patch_size", self.image_size.map(|s| s / cfg.patch_size.max(1)), cfg.native_grid);
        cmp("num_register_tokens", self.num_register_tokens.filter(|_| self.is_registers()), cfg.num_register_tokens);
        if let Some(sw) = self.use_swiglu_ffn
            && sw != (cfg.ffn == Ffn::Swiglu)
        {
            mismatch.push(format!("use_swiglu_ffn: config.json {sw} vs weights {:?}", cfg.ffn));
        }
        if !mismatch.is_empty() {
            return Err(Error::Invalid(format!("config.json disagrees with the weights: {}", mismatch.join("; "))));
        }
        if let Some(h) = self.num_attention_heads {
            cfg.num_heads = h;
        }
        if let Some(eps) = self.layer_norm_eps {
            cfg.layer_norm_eps = eps;
        }
        Ok(())
    }

    fn is_registers(&self) -> bool {
        self.model_type.as_deref() == Some("dinov2_with_registers")
    }

    /// The interpolation HF's own model class uses (for parity with HF outputs).
    pub fn hf_interpolation(&self) -> Interpolation {
        if self.is_registers() { Interpolation::Antialias } else { Interpolation::Bicubic }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_have_reference_sizes() {
        let g = Dinov2Config::named("vitg14").unwrap();
        assert_eq!((g.embed_dim, g.depth, g.num_heads, g.mlp_hidden, g.ffn), (1536, 40, 24, 4096, Ffn::Swiglu));
        let s = Dinov2Config::named("vits14_reg").unwrap();
        assert_eq!((s.embed_dim, s.num_heads, s.num_register_tokens, s.interpolation), (384, 6, 4, Interpolation::Antialias));
        assert_eq!(Dinov2Config::named("vitb14").unwrap().interpolation, Interpolation::Official);
        assert!(Dinov2Config::named("vitx14").is_err());
    }

    #[test]
    fn hf_config_mismatch_is_an_error() {
        let mut shapes = BTreeMap::new();
        shapes.insert("cls_token".to_string(), vec![1, 1, 384]);
        shapes.insert("pos_embed".to_string(), vec![1, 1370, 384]);
        shapes.insert("patch_embed.proj.weight".to_string(), vec![384, 3, 14, 14]);
        shapes.insert("blocks.0.mlp.fc1.weight".to_string(), vec![1536, 384]);
        shapes.insert("blocks.1.mlp.fc1.weight".to_string(), vec![1536, 384]);
        let cfg = Dinov2Config::infer(&shapes, None).unwrap();
        assert_eq!((cfg.embed_dim, cfg.depth, cfg.num_heads, cfg.native_grid, cfg.final_norm), (384, 2, 6, 37, false));
        let hf: HfConfig = serde_json::from_str(r#"{"model_type":"dinov2","hidden_size":768,"num_attention_heads":12}"#).unwrap();
        let err = Dinov2Config::infer(&shapes, Some(&hf)).unwrap_err().to_string();
        assert!(err.contains("hidden_size: config.json 768 vs weights 384"), "{err}");
    }
}
