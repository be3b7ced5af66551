//! Parity with the PyTorch twin (python/spotlight_encoder/model.py): random weights and inputs made in
//! Python (tests/python/pretrain_parity_ref.py), loaded here by key name; every output and both losses
//! must agree to 1e-5 (fp32), and the key sets must be identical.
use super::{DecoderKind, IoDims, ModelConfig, SlotModel};
use crate::losses;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use tch::{Device, Tensor, nn};

const TOL: f64 = 1e-5;

struct Case {
    name: &'static str,
    cfg: ModelConfig,
    batch: i64,
    frames: i64,
    patches: i64,
    feature_dim: i64,
    similarity: bool,
}

fn cases() -> Vec<Case> {
    let base = ModelConfig { num_slots: 4, slot_dim: 32, feature_mlp_hidden: 48, heads: 4, decoder_hidden: vec![40, 40], ..ModelConfig::default() };
    let ocl = ModelConfig { gru_hidden: super::GruHidden::Raw, transformer_scale: super::TransformerScale::Standard, slot_mlp_hidden: 48, ..base.clone() };
    let mixer = ModelConfig { decoder: DecoderKind::SlotMixer, allocator_blocks: 2, slot_mlp_hidden: 0, ..base.clone() };
    let savi_image = ModelConfig { attn_renorm: super::AttnRenorm::DivEps, predictor_blocks: 0, decoder: DecoderKind::SlotMixer, iters_first: 3, iters: 3, ..base.clone() };
    vec![
        Case { name: "videosaur_mlp", cfg: ModelConfig { slot_mlp_hidden: 0, ..base.clone() }, batch: 2, frames: 3, patches: 16, feature_dim: 24, similarity: true },
        Case { name: "ocl_mlp", cfg: ocl, batch: 2, frames: 2, patches: 16, feature_dim: 24, similarity: false },
        Case { name: "videosaur_mixer", cfg: mixer, batch: 2, frames: 3, patches: 16, feature_dim: 24, similarity: true },
        Case { name: "savi_mixer_image", cfg: savi_image, batch: 3, frames: 1, patches: 9, feature_dim: 24, similarity: false },
    ]
}

/// The serde name of an enum value (`"normed"`, `"slot_mixer"`, …).
fn e<T: serde::Serialize>(v: &T) -> serde_json::Value {
    serde_json::to_value(v).unwrap_or_default()
}

fn case_json(c: &Case) -> serde_json::Value {
    let m = &c.cfg;
    serde_json::json!({
        "num_slots": m.num_slots, "slot_dim": m.slot_dim, "feature_dim": c.feature_dim, "key_dim": 20,
        "feature_mlp_hidden": m.feature_mlp_hidden, "iters": m.iters, "iters_first": m.iters_first,
        "slot_mlp_hidden": m.slot_mlp_hidden, "predictor_blocks": m.predictor_blocks, "heads": m.heads,
        "decoder": e(&m.decoder), "decoder_hidden": m.decoder_hidden, "allocator_blocks": m.allocator_blocks,
        "batch": c.batch, "frames": c.frames, "patches": c.patches, "similarity": c.similarity, "temperature": 0.15,
        "numerics": {"gru_hidden": e(&m.gru_hidden), "attn_renorm": e(&m.attn_renorm), "transformer_scale": e(&m.transformer_scale), "eps": m.attn_eps},
    })
}

fn read(path: &Path) -> BTreeMap<String, Tensor> {
    Tensor::read_safetensors(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).into_iter().collect()
}

fn max_diff(name: &str, case: &str, a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.size(), b.size(), "{case}/{name}: shape");
    let d = (a - b).abs().max().double_value(&[]);
    assert!(d <= TOL, "{case}/{name}: max abs diff {d:e} > {TOL:e}");
    d
}

#[test]
fn model_matches_pytorch_twin() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let tmp = tempfile::tempdir().unwrap();
    let cases = cases();
    let spec: serde_json::Map<String, serde_json::Value> = cases.iter().map(|c| (c.name.to_string(), case_json(c))).collect();
    let status = std::process::Command::new("python")
        .current_dir(&root)
        .args(["tests/python/pretrain_parity_ref.py", "--out"])
        .arg(tmp.path())
        .args(["--cases", &serde_json::Value::Object(spec).to_string()])
        .status()
        .expect("running python (source scripts/env.sh first)");
    assert!(status.success(), "reference script failed");
    for c in &cases {
        let weights = read(&tmp.path().join(format!("{}.weights.safetensors", c.name)));
        let io = read(&tmp.path().join(format!("{}.io.safetensors", c.name)));
        let dims = IoDims { feature_dim: c.feature_dim, num_patches: c.patches, sim_outputs: if c.similarity { c.patches } else { 0 } };
        let mut vs = nn::VarStore::new(Device::Cpu);
        let model = crate::seeded(0, || SlotModel::new(&vs.root(), &c.cfg, dims));
        let ours: BTreeSet<String> = vs.variables().into_keys().collect();
        let theirs: BTreeSet<String> = weights.keys().cloned().collect();
        assert_eq!(ours, theirs, "{}: key sets differ", c.name);
        crate::train::load_weights(&mut vs, &weights, Path::new(c.name)).unwrap();
        let out = tch::no_grad(|| model.forward(&io["features"], &io["noise"]));
        let mut worst: f64 = 0.0;
        for (name, t) in [("slots", &out.slots), ("sa_masks", &out.sa_masks), ("recon", &out.recon), ("masks", &out.masks)] {
            worst = worst.max(max_diff(name, c.name, t, &io[name]));
        }
        let mse = losses::feature_mse(&out.recon, &io["features"]).reshape([1]);
        worst = worst.max(max_diff("feature_mse", c.name, &mse, &io["feature_mse"]));
        if c.similarity && c.frames > 1 {
            let tg = losses::similarity_targets(&io["keys"], 0.15);
            worst = worst.max(max_diff("similarity_targets", c.name, &tg, &io["similarity_targets"]));
            let ce = losses::similarity_ce(&out.recon, &io["keys"], c.feature_dim, 0.15).reshape([1]);
            worst = worst.max(max_diff("similarity_ce", c.name, &ce, &io["similarity_ce"]));
        }
        eprintln!("parity {}: max abs diff {worst:e}", c.name);
        // Negative control: the other GRU-hidden choice on the same weights must be visibly different,
        // so an exact match above is not an artefact of the comparison.
        let other = ModelConfig { gru_hidden: match c.cfg.gru_hidden { super::GruHidden::Raw => super::GruHidden::Normed, super::GruHidden::Normed => super::GruHidden::Raw }, ..c.cfg.clone() };
        let mut vs2 = nn::VarStore::new(Device::Cpu);
        let model2 = crate::seeded(0, || SlotModel::new(&vs2.root(), &other, dims));
        crate::train::load_weights(&mut vs2, &weights, Path::new(c.name)).unwrap();
        let out2 = tch::no_grad(|| model2.forward(&io["features"], &io["noise"]));
        let d = (&out2.slots - &io["slots"]).abs().max().double_value(&[]);
        assert!(d > 1e-3, "{}: switching gru_hidden changed slots by only {d:e}", c.name);
    }
}
