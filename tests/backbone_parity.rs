//! DINOv2 parity with the Python references (tests/python/ref_backbone.py, random weights):
//! HF transformers `Dinov2Model` / `Dinov2WithRegistersModel` and the official-equivalent module,
//! at 518 px (no interpolation), 224 px (each rule) and a rectangular size; every key format.
//! Tolerance: max abs error ≤ 1e-4 in fp32 (outputs reach |x| ≈ 60 here). Run with `--nocapture`
//! to see the measured errors.

mod backbone_common;

use backbone_common::{assert_close, load_st, reference};
use spotlight_pretrain::backbone::{Dinov2, Interpolation, LoadOptions};
use std::collections::HashMap;
use std::path::Path;
use tch::Tensor;

const TOL: f64 = 1e-4;

fn load(dir: &Path, file: &str, rule: Option<Interpolation>) -> Dinov2 {
    let spec = dir.join(file);
    let opts = LoadOptions { interpolation: rule, ..Default::default() };
    Dinov2::load_with(spec.to_str().unwrap(), &opts).unwrap_or_else(|e| panic!("loading {file}: {e}"))
}

/// Compares one model against the refs `{tag}.{rule}.*` for every input `x{tag}`; `keys` only exist for
/// the official module's refs. Returns the largest error.
fn check(model: &Dinov2, inputs: &HashMap<String, Tensor>, refs: &HashMap<String, Tensor>, rule: &str, what: &str) -> f64 {
    let mut worst = 0.0f64;
    let mut tags: Vec<&String> = inputs.keys().collect();
    tags.sort();
    for x in tags {
        let tag = &x[1..];
        let out = model.forward(&inputs[x]).unwrap();
        let r = |k: &str| refs.get(&format!("{tag}.{rule}.{k}")).unwrap_or_else(|| panic!("no ref {tag}.{rule}.{k}"));
        worst = worst.max(assert_close(&format!("{what} {tag} {rule} prenorm"), &out.prenorm, r("prenorm"), TOL));
        worst = worst.max(assert_close(&format!("{what} {tag} {rule} normed"), out.normed.as_ref().expect("normed"), r("normed"), TOL));
        worst = worst.max(assert_close(&format!("{what} {tag} {rule} cls"), &out.cls, r("cls"), TOL));
        if rule != "hf" {
            worst = worst.max(assert_close(&format!("{what} {tag} {rule} keys"), &out.keys, r("keys"), TOL));
        }
    }
    worst
}

#[test]
fn vits_depth2_matches_hf_and_official_for_every_rule() {
    let dir = reference("small");
    let inputs = load_st(&dir.join("inputs.safetensors"));
    let refs = load_st(&dir.join("refs.safetensors"));
    // HF weights + HF config.json, with HF's own rule (transformers 4.57 Dinov2Model: bicubic, no antialias).
    check(&load(dir, "hf", Some(Interpolation::Bicubic)), &inputs, &refs, "hf", "hf-dir");
    // Official torch-hub `.pth` (torch.save zip pickle), each rule against the official-equivalent module.
    for (rule, name) in [(Interpolation::Official, "official"), (Interpolation::Antialias, "antialias"), (Interpolation::Bicubic, "bicubic")] {
        check(&load(dir, "official.pth", Some(rule)), &inputs, &refs, name, "official.pth");
    }
    // The default rule of a non-register checkpoint is the official +0.1-offset one.
    assert_eq!(load(dir, "official.pth", None).config().interpolation, Interpolation::Official);
}

#[test]
fn every_key_format_loads_to_the_same_outputs() {
    let dir = reference("small");
    let x = &load_st(&dir.join("inputs.safetensors"))["x224x168"];
    let base = load(dir, "official.pth", Some(Interpolation::Antialias)).forward(x).unwrap();
    for file in ["official.safetensors", "hf", "hf/model.safetensors", "timm.safetensors", "videosaur.safetensors"] {
        let m = load(dir, file, Some(Interpolation::Antialias));
        let out = m.forward(x).unwrap();
        // Same numbers in the same order of operations: bit-identical.
        assert_eq!(backbone_common::max_abs(&out.prenorm, &base.prenorm), 0.0, "{file} prenorm");
        assert_eq!(backbone_common::max_abs(&out.keys, &base.keys), 0.0, "{file} keys");
        match file {
            // videosaur checkpoints have no final norm: normed is absent, CLS stays pre-norm.
            "videosaur.safetensors" => assert!(out.normed.is_none() && !m.config().final_norm),
            _ => assert_eq!(backbone_common::max_abs(out.normed.as_ref().unwrap(), base.normed.as_ref().unwrap()), 0.0, "{file} normed"),
        }
    }
}

#[test]
fn registers_match_hf_and_official_rules() {
    let dir = reference("small_reg");
    let inputs = load_st(&dir.join("inputs.safetensors"));
    let refs = load_st(&dir.join("refs.safetensors"));
    // Register models default to antialias = what HF Dinov2WithRegistersModel does.
    let hf = load(dir, "hf", None);
    assert_eq!((hf.config().num_register_tokens, hf.config().interpolation), (4, Interpolation::Antialias));
    check(&hf, &inputs, &refs, "hf", "hf-reg");
    check(&load(dir, "official.pth", None), &inputs, &refs, "antialias", "official-reg.pth");
    check(&load(dir, "official.pth", Some(Interpolation::Official)), &inputs, &refs, "official", "official-reg.pth");
    // timm folds the CLS pos row into cls_token and drops it from pos_embed: same outputs.
    check(&load(dir, "timm.safetensors", None), &inputs, &refs, "antialias", "timm-reg");
}

#[test]
fn swiglu_ffn_matches_hf() {
    let dir = reference("swiglu");
    let inputs = load_st(&dir.join("inputs.safetensors"));
    let refs = load_st(&dir.join("refs.safetensors"));
    let m = load(dir, "hf", Some(Interpolation::Bicubic));
    assert_eq!(m.config().ffn, spotlight_pretrain::backbone::Ffn::Swiglu);
    check(&m, &inputs, &refs, "hf", "hf-swiglu");
    check(&load(dir, "official.pth", None), &inputs, &refs, "official", "official-swiglu.pth");
}

#[test]
fn full_size_vitb14_matches_hf() {
    let dir = reference("base");
    let inputs = load_st(&dir.join("inputs.safetensors"));
    let refs = load_st(&dir.join("refs.safetensors"));
    let m = load(dir, "hf", Some(Interpolation::Bicubic));
    let c = m.config();
    assert_eq!((c.embed_dim, c.depth, c.num_heads, c.mlp_hidden, c.native_grid), (768, 12, 12, 3072, 37));
    check(&m, &inputs, &refs, "hf", "hf-vitb14");
}

#[test]
fn unsupported_pickles_fail_with_a_conversion_hint_and_bf16_files_load_as_f32() {
    let dir = reference("small");
    for (file, hint) in [("legacy.pth", "legacy (pre-1.6, non-zip) torch pickle"), ("nested.ckpt", "need a one-time conversion")] {
        let err = Dinov2::load(dir.join(file).to_str().unwrap(), tch::Device::Cpu, tch::Kind::Float).expect_err(file).to_string();
        assert!(err.contains(hint) && err.contains(file) && !err.contains("Exception raised from"), "{err}");
    }
    // bf16 weights are copied into the fp32 VarStore (not `set_data`), so the model stays fp32.
    let m = load(dir, "bf16.safetensors", Some(Interpolation::Official));
    assert!(m.var_store().variables().values().all(|v| v.kind() == tch::Kind::Float));
    let x = &load_st(&dir.join("inputs.safetensors"))["x224x224"];
    let refs = load_st(&dir.join("refs.safetensors"));
    // Reference: the fp32 official module with bf16-rounded weights.
    assert_close("bf16 file in fp32 model", &m.forward(x).unwrap().prenorm, &refs["bf16w.prenorm"], TOL);
}
