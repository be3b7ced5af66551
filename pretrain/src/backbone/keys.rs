//! One mapping table from every supported key naming onto the official torch-hub names
//! (= our module tree): official `.pth`, HF `Dinov2Model` / `Dinov2WithRegistersModel`, timm, and
//! backbones embedded in videosaur / DINOSAUR checkpoints (model-spec.md §1.4, §3.6).

use crate::error::{Error, Result, TorchContext};
use std::collections::BTreeMap;
use std::path::Path;
use tch::Tensor;

/// Prefixes under which a backbone sits inside a larger checkpoint. When any key carries one, only that
/// sub-tree is the backbone and every other key (slot model, optimizer) is ignored.
const SUBTREE_PREFIXES: &[&str] = &[
    "encoder.module.backbone.model.", // videosaur video models (MapOverTime)
    "encoder.backbone.model.",        // videosaur image DINOSAUR
    "backbone.model.",
];
/// Wrappers that carry nothing but a name (HF heads' `dinov2.`, DDP `module.`, hub `model.`).
const STRIP_PREFIXES: &[&str] = &["dinov2.", "module.", "model."];

/// Whole-key renames (HF / timm → official).
const TOP_LEVEL: &[(&str, &str)] = &[
    ("embeddings.cls_token", "cls_token"),
    ("embeddings.mask_token", "mask_token"),
    ("embeddings.position_embeddings", "pos_embed"),
    ("embeddings.register_tokens", "register_tokens"),
    ("reg_token", "register_tokens"), // timm
    ("embeddings.patch_embeddings.projection.weight", "patch_embed.proj.weight"),
    ("embeddings.patch_embeddings.projection.bias", "patch_embed.proj.bias"),
    ("layernorm.weight", "norm.weight"),
    ("layernorm.bias", "norm.bias"),
];

/// Per-block suffix renames, after `encoder.layer.N.` → `blocks.N.`. A `Qkv(i)` target is one third
/// of the fused `attn.qkv` (HF stores query/key/value separately).
enum Target {
    Name(&'static str),
    Qkv(usize, &'static str),
}
const BLOCK: &[(&str, Target)] = &[
    ("attention.attention.query.weight", Target::Qkv(0, "weight")),
    ("attention.attention.key.weight", Target::Qkv(1, "weight")),
    ("attention.attention.value.weight", Target::Qkv(2, "weight")),
    ("attention.attention.query.bias", Target::Qkv(0, "bias")),
    ("attention.attention.key.bias", Target::Qkv(1, "bias")),
    ("attention.attention.value.bias", Target::Qkv(2, "bias")),
    ("attention.output.dense.weight", Target::Name("attn.proj.weight")),
    ("attention.output.dense.bias", Target::Name("attn.proj.bias")),
    ("layer_scale1.lambda1", Target::Name("ls1.gamma")),
    ("layer_scale2.lambda1", Target::Name("ls2.gamma")),
    ("mlp.weights_in.weight", Target::Name("mlp.w12.weight")),
    ("mlp.weights_in.bias", Target::Name("mlp.w12.bias")),
    ("mlp.weights_out.weight", Target::Name("mlp.w3.weight")),
    ("mlp.weights_out.bias", Target::Name("mlp.w3.bias")),
];

/// Renames `tensors` (any supported naming) to official names, fusing HF's split q/k/v and undoing
/// timm's register-model CLS folding. Keys that map to nothing stay as they are, so the caller's
/// missing/unexpected check reports them.
pub fn canonicalize(path: &Path, tensors: Vec<(String, Tensor)>) -> Result<BTreeMap<String, Tensor>> {
    let tensors = select_subtree(tensors);
    let mut out: BTreeMap<String, Tensor> = BTreeMap::new();
    // (block, weight|bias) → [q, k, v]
    let mut qkv: BTreeMap<(String, &'static str), [Option<Tensor>; 3]> = BTreeMap::new();
    for (raw, t) in tensors {
        let mut name = raw.as_str();
        while let Some(rest) = STRIP_PREFIXES.iter().find_map(|p| name.strip_prefix(p)) {
            name = rest;
        }
        let renamed = match rename(name) {
            Renamed::Plain(n) => n,
            Renamed::Qkv(block, part, field) => {
                qkv.entry((block, field)).or_default()[part] = Some(t);
                continue;
            }
        };
        if out.insert(renamed.clone(), t).is_some() {
            return Err(Error::format(path, format!("two keys map to `{renamed}` (last one: `{raw}`)")));
        }
    }
    for ((block, field), parts) in qkv {
        let key = format!("{block}.attn.qkv.{field}");
        let [Some(q), Some(k), Some(v)] = parts else {
            return Err(Error::format(path, format!("`{key}`: HF query/key/value are not all present")));
        };
        let fused = Tensor::f_cat(&[q, k, v], 0).ctx(|| format!("{}: fusing {key}", path.display()))?;
        out.insert(key, fused);
    }
    unfold_timm_cls(path, &mut out)?;
    Ok(out)
}

enum Renamed {
    Plain(String),
    Qkv(String, usize, &'static str),
}

fn rename(name: &str) -> Renamed {
    if let Some((_, official)) = TOP_LEVEL.iter().find(|(from, _)| *from == name) {
        return Renamed::Plain((*official).to_string());
    }
    if let Some(rest) = name.strip_prefix("encoder.layer.")
        && let Some((n, suffix)) = rest.split_once('.')
    {
        let block = format!("blocks.{n}");
        return match BLOCK.iter().find(|(from, _)| *from == suffix) {
            Some((_, Target::Name(to))) => Renamed::Plain(format!("{block}.{to}")),
            Some((_, Target::Qkv(part, field))) => Renamed::Qkv(block, *part, field),
            None => Renamed::Plain(format!("{block}.{suffix}")), // norm1, norm2, mlp.fc1, mlp.fc2
        };
    }
    // Official training checkpoints with `block_chunks > 0` nest blocks as `blocks.C.N.*`.
    if let Some(rest) = name.strip_prefix("blocks.") {
        let mut it = rest.splitn(3, '.');
        if let (Some(c), Some(n), Some(suffix)) = (it.next(), it.next(), it.next())
            && c.parse::<u32>().is_ok()
            && n.parse::<u32>().is_ok()
        {
            return Renamed::Plain(format!("blocks.{n}.{suffix}"));
        }
    }
    Renamed::Plain(name.to_string())
}

fn select_subtree(tensors: Vec<(String, Tensor)>) -> Vec<(String, Tensor)> {
    let Some(prefix) = SUBTREE_PREFIXES.iter().find(|p| tensors.iter().any(|(k, _)| k.starts_with(*p))) else {
        return tensors;
    };
    tensors.into_iter().filter_map(|(k, t)| Some((k.strip_prefix(prefix)?.to_string(), t))).collect()
}

/// timm register models store `pos_embed` without the CLS row and `cls_token + pos_embed[:, 0]` as the
/// CLS token (timm `_convert_dinov2`). Prepending a zero row gives the official layout with the same sums.
fn unfold_timm_cls(path: &Path, out: &mut BTreeMap<String, Tensor>) -> Result<()> {
    let Some(pos) = out.get("pos_embed") else { return Ok(()) };
    let size = pos.size();
    let n = size.get(1).copied().unwrap_or(0);
    let side = (n as f64).sqrt().round() as i64;
    if size.len() != 3 || side * side != n {
        return Ok(());
    }
    let zero = Tensor::f_zeros([1, 1, size[2]], (pos.kind(), pos.device())).ctx(|| path.display().to_string())?;
    let full = Tensor::f_cat(&[&zero, pos], 1).ctx(|| format!("{}: pos_embed", path.display()))?;
    out.insert("pos_embed".to_string(), full);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        let keys: Vec<(String, Tensor)> = v.iter().map(|k| (k.to_string(), Tensor::zeros([2], tch::kind::FLOAT_CPU))).collect();
        canonicalize(Path::new("x"), keys).unwrap().into_keys().collect()
    }

    #[test]
    fn hf_timm_videosaur_and_chunked_names_map_to_official() {
        assert_eq!(
            names(&[
                "embeddings.position_embeddings",
                "encoder.layer.3.layer_scale2.lambda1",
                "encoder.layer.3.mlp.fc1.weight",
                "encoder.layer.0.attention.attention.query.bias",
                "encoder.layer.0.attention.attention.key.bias",
                "encoder.layer.0.attention.attention.value.bias",
                "dinov2.layernorm.weight",
            ]),
            ["blocks.0.attn.qkv.bias", "blocks.3.ls2.gamma", "blocks.3.mlp.fc1.weight", "norm.weight", "pos_embed"]
        );
        assert_eq!(
            names(&["encoder.module.backbone.model.blocks.1.ls1.gamma", "decoder.module.pos_emb", "reg_tokenx"]),
            ["blocks.1.ls1.gamma"]
        );
        assert_eq!(names(&["blocks.0.5.norm1.weight", "reg_token"]), ["blocks.5.norm1.weight", "register_tokens"]);
    }

    #[test]
    fn incomplete_hf_qkv_is_an_error() {
        let keys = vec![("encoder.layer.0.attention.attention.query.bias".to_string(), Tensor::zeros([2], tch::kind::FLOAT_CPU))];
        let err = canonicalize(Path::new("w.safetensors"), keys).unwrap_err().to_string();
        assert!(err.contains("blocks.0.attn.qkv.bias") && err.contains("w.safetensors"), "{err}");
    }
}
