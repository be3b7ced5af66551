//! `spotlight pretrain` on a live DINOv2 backbone: a tiny random ViT (2 blocks, D 64, patch 14) written to
//! safetensors, a few CPU steps on the synthetic source at 70 px (5×5 patches, so the position table is
//! resampled), exact resume, and `spotlight export` / `encode` of the run (the Python parity of that export
//! is tests/python/test_export_parity.py::test_rust_dinov2_run_export_matches_python).
use spotlight_pretrain::backbone::{Dinov2, Dinov2Config, st_io};
use std::path::Path;
use std::process::{Command, Output};
use tch::Device;

const BIN: &str = env!("CARGO_BIN_EXE_spotlight");

fn tiny_dinov2(path: &Path) {
    let cfg = Dinov2Config { embed_dim: 64, depth: 2, num_heads: 1, mlp_hidden: 128, native_grid: 4, ..Default::default() };
    let model = Dinov2::from_config_random(cfg, 7, Device::Cpu).unwrap();
    let mut vars: Vec<(String, tch::Tensor)> = model.var_store().variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let named: Vec<(&str, &tch::Tensor)> = vars.iter().map(|(k, v)| (k.as_str(), v)).collect();
    st_io::write(path, &named, Default::default()).unwrap();
}

fn config(weights: &Path) -> String {
    format!(
        r#"
seed = 1
[data.synthetic]
resolution = 70
clip_len = 2
batch_size = 2
[backbone]
kind = "dinov2"
weights = "{}"
interpolation = "antialias"
[model]
num_slots = 3
slot_dim = 16
feature_mlp_hidden = 32
slot_mlp_hidden = 0
predictor_blocks = 1
heads = 2
decoder = "slot_mixer"
decoder_hidden = [32]
allocator_blocks = 1
[loss]
similarity_weight = 0.1
[train]
steps = 4
log_every = 1
checkpoint_every = 2
threads = 1
"#,
        weights.display()
    )
}

fn spotlight(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().unwrap()
}

fn ok(out: Output) -> String {
    assert!(out.status.success(), "spotlight failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// (step, loss text, similarity-loss value) per metrics line; equal JSON text = equal f64 bits.
fn metrics(run: &Path) -> Vec<(u64, String, f64)> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (v["step"].as_u64().unwrap(), v["loss"].to_string(), v["loss_similarity"].as_f64().unwrap())
        })
        .collect()
}

#[test]
fn dinov2_run_trains_resumes_and_exports() {
    let tmp = tempfile::tempdir().unwrap();
    let weights = tmp.path().join("dinov2_tiny.safetensors");
    tiny_dinov2(&weights);
    let cfg = tmp.path().join("dino.toml");
    std::fs::write(&cfg, config(&weights)).unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (full, split) = (tmp.path().join("full"), tmp.path().join("split"));

    ok(spotlight(&["pretrain", "--config", &s(&cfg), "--out", &s(&full), "--device", "cpu"]));
    let m = metrics(&full);
    assert_eq!(m.iter().map(|r| r.0).collect::<Vec<_>>(), [1, 2, 3, 4]);
    for (step, loss, sim) in &m {
        let loss: f64 = loss.parse().unwrap();
        assert!(loss.is_finite() && loss > 0.0, "step {step}: loss {loss}");
        // The similarity term is a cross-entropy over 25 patches of the block-2 keys: > 0, ≤ ln 25 + slack.
        assert!(*sim > 0.0 && *sim < 25f64.ln() + 1.0, "step {step}: similarity loss {sim}");
    }

    // 2 steps, stop, resume to 4: the same loss sequence bit for bit.
    ok(spotlight(&["pretrain", "--config", &s(&cfg), "--out", &s(&split), "--device", "cpu", "--steps", "2"]));
    ok(spotlight(&["pretrain", "--config", &s(&cfg), "--out", &s(&split), "--device", "cpu", "--resume"]));
    assert_eq!(metrics(&full), metrics(&split), "the resumed DINOv2 run differs from the uninterrupted one");

    // Export: the DINOv2 weights are embedded with the run's interpolation rule and ImageNet normalisation.
    let export = tmp.path().join("export");
    ok(spotlight(&["export", "--checkpoint", &s(&full), "--out", &s(&export)]));
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(export.join("config.json")).unwrap()).unwrap();
    let bb = &doc["model"]["backbone"];
    assert_eq!((bb["kind"].as_str(), bb["embed_dim"].as_i64(), bb["depth"].as_i64()), (Some("dinov2"), Some(64), Some(2)));
    assert_eq!((bb["pos_grid"].as_i64(), bb["interpolation"].as_str(), bb["weights"].as_str()), (Some(4), Some("antialias"), Some("embedded")));
    assert_eq!(doc["model"]["input"]["resolution"], serde_json::json!([70, 70]));
    assert!((doc["model"]["input"]["mean"][0].as_f64().unwrap() - 0.485).abs() < 1e-6, "{}", doc["model"]["input"]);

    // `spotlight encode` from the run and from its export: identical outputs.
    let frames: Vec<String> = (0..2)
        .map(|i| {
            let data: Vec<u8> = (0..70 * 70 * 3).map(|j| ((j * 7 + i * 50) % 251) as u8).collect();
            let png = spotlight_shards::image::encode_png(&spotlight_shards::image::Pixels { width: 70, height: 70, channels: 3, data }).unwrap();
            let p = tmp.path().join(format!("f{i}.png"));
            std::fs::write(&p, png).unwrap();
            s(&p)
        })
        .collect();
    let encode = |ck: &Path, out: &Path| {
        let mut args = vec!["encode", "--checkpoint", ck.to_str().unwrap(), "--out", out.to_str().unwrap(), "--seed", "3", "--video"];
        args.extend(frames.iter().map(String::as_str));
        ok(spotlight(&args));
        let mut t: Vec<(String, tch::Tensor)> = tch::Tensor::read_safetensors(out).unwrap();
        t.sort_by(|a, b| a.0.cmp(&b.0));
        t
    };
    let (a, b) = (encode(&full, &tmp.path().join("a.safetensors")), encode(&export, &tmp.path().join("b.safetensors")));
    assert_eq!(a.iter().map(|x| x.0.as_str()).collect::<Vec<_>>(), b.iter().map(|x| x.0.as_str()).collect::<Vec<_>>());
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(x.equal(y), "{name} differs between the run and its export");
    }
    let slots = &a.iter().find(|x| x.0 == "slots").unwrap().1;
    assert_eq!(slots.size(), [1, 2, 3, 16]);
}
