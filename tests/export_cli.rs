//! End-to-end `spotlight encode` on a shard root written through the shard writer, against `--video` on the
//! same PNG frames, and the CLI's refusals. The export is a random-weight tiny model written by the library
//! (the Python parity tests live in tests/python/test_export_parity.py).
use spotlight_pretrain::backbone::Interpolation;
use spotlight_pretrain::export::format::{BackboneKind, BackboneSpec, ExportModel, InputSpec};
use spotlight_pretrain::export::{Parts, write::write_export};
use spotlight_pretrain::model::{DecoderKind, IoDims, ModelConfig};
use spotlight_shards::manifest::DatasetEntry;
use spotlight_shards::{Camera, Episode, Location, Manifest, ShardInfo, ShardWriter, SourceInfo, WriterOptions};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use tch::Tensor;

fn spotlight(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_spotlight")).args(args).output().expect("running spotlight")
}

fn ok(out: Output) -> String {
    assert!(out.status.success(), "spotlight failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A 24×24 px image model on color_patches (patch 8 → 3×3 grid), MLP decoder, 4 slots.
fn tiny_export(dir: &Path) -> PathBuf {
    let cfg = ModelConfig { num_slots: 4, slot_dim: 8, feature_mlp_hidden: 16, predictor_blocks: 0, heads: 2, decoder: DecoderKind::Mlp, decoder_hidden: vec![16], ..Default::default() };
    let io = IoDims { feature_dim: 10, num_patches: 9, sim_outputs: 0 };
    let backbone = BackboneSpec {
        kind: BackboneKind::ColorPatches,
        embed_dim: 10,
        depth: 0,
        num_heads: 0,
        patch_size: 8,
        pos_grid: 0,
        num_register_tokens: 0,
        layerscale: false,
        interpolation: Interpolation::Antialias,
        weights: "embedded".into(),
        weights_sha256: None,
        color_sigma: 3.0,
        color_seed: 11,
        color_chroma: false,
    };
    let spec = ExportModel::from_trainer(&cfg, io, backbone, InputSpec { resolution: [24, 24], mean: [0.0; 3], std: [1.0; 3] });
    let out = dir.join("export");
    write_export(&Parts::random(spec, 5).unwrap(), &out, false).unwrap();
    out
}

/// PNG frames of a flat rectangle on a gradient; 40×30 px so both paths resize + crop.
fn png(seed: u32) -> Vec<u8> {
    let (w, h) = (40u32, 30u32);
    let mut data = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            let inside = (x + seed) % 40 > 10 && (x + seed) % 40 < 22 && y > 8 && y < 20;
            data.extend(if inside { [200, 40, (seed * 30) as u8] } else { [(x * 6) as u8, (y * 8) as u8, 90] });
        }
    }
    spotlight_shards::image::encode_png(&spotlight_shards::image::Pixels { width: w, height: h, channels: 3, data }).unwrap()
}

/// One shard of `toy` with two 4-frame episodes of camera `front`, plus the manifest.
fn shard_root(dir: &Path) -> (PathBuf, Vec<Vec<u8>>) {
    let root = dir.join("shards");
    std::fs::create_dir_all(&root).unwrap();
    let loc = Location::local(&root).unwrap();
    let source = SourceInfo { url: "memory".into(), name: "toy".into(), version: "1.0.0".into() };
    let info = ShardInfo { dataset: "toy".into(), split: "train".into(), adapter: "images".into(), fps: 5.0, source: source.clone(), source_file: String::new(), weight: 1.0 };
    let rel = "toy/train/toy-train-00000-of-00001.parquet";
    let mut w = ShardWriter::create(&loc, rel, info, WriterOptions::default()).unwrap();
    let frames: Vec<Vec<u8>> = (0..8).map(png).collect();
    for e in 0..2u64 {
        let t = 4;
        let cam = Camera { name: "front".into(), frames: frames[e as usize * 4..e as usize * 4 + 4].iter().map(|b| b.clone().into()).collect() };
        let ep = Episode { dataset: "toy".into(), episode_index: e, fps: 5.0, task: vec![String::new(); t], action: vec![0.0; t * 7], state: vec![], state_dim: 0, cameras: vec![cam], masks: vec![], extra: vec![] };
        w.write_episode(&ep).unwrap();
    }
    let entry = w.finish().unwrap();
    let ds = DatasetEntry { adapter: "images".into(), fps: 5.0, cameras: vec!["front".into()], masks: vec![], state_dim: 0, weight: 1.0, episodes: 0, frames: 0, bytes: 0, source, shards: vec![] };
    Manifest::single("toy", ds, entry).write(&loc, "manifest.json").unwrap();
    (root, frames)
}

fn read(path: &Path) -> std::collections::HashMap<String, Tensor> {
    Tensor::read_safetensors(path).unwrap().into_iter().collect()
}

#[test]
fn encode_shards_equals_encode_video_of_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let export = tiny_export(dir.path());
    let (root, frames) = shard_root(dir.path());
    let files: Vec<PathBuf> = frames[..3]
        .iter()
        .enumerate()
        .map(|(i, b)| {
            let p = dir.path().join(format!("f{i}.png"));
            std::fs::write(&p, b).unwrap();
            p
        })
        .collect();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (a, b) = (dir.path().join("shards.st"), dir.path().join("video.st"));
    let out = ok(spotlight(&["encode", "--checkpoint", &s(&export), "--shards", &s(&root), "--clip-len", "3", "--out", &s(&a), "--seed", "4", "--overlays", &s(&dir.path().join("viz"))]));
    assert!(out.contains("slots [2, 3, 4, 8]"), "{out}");
    let mut args = vec!["encode".to_string(), "--checkpoint".into(), s(&export), "--out".into(), s(&b), "--seed".into(), "4".into(), "--video".into()];
    args.extend(files.iter().map(|p| s(p)));
    ok(spotlight(&args.iter().map(String::as_str).collect::<Vec<_>>()));
    let (sh, vid) = (read(&a), read(&b));
    // Clip 0 of the shard run is episode 0's first 3 frames; its noise is the first draw of the same stream.
    // Outputs agree up to batch-size-dependent GEMM rounding (B = 2 vs 1).
    assert!(sh["init_noise"].get(0).equal(&vid["init_noise"].get(0)));
    for key in ["slots", "masks", "sa_masks"] {
        let err = (sh[key].get(0) - vid[key].get(0)).abs().max().double_value(&[]);
        assert!(err < 1e-5, "{key} differs by {err}");
    }
    assert_eq!(sh["masks"].size(), [2, 3, 4, 3, 3]);
    assert!(dir.path().join("viz/encode.png").is_file() && dir.path().join("viz/encode.gif").is_file());

    // Episodes shorter than --clip-len are skipped; none long enough is an error naming the root.
    let err = spotlight(&["encode", "--checkpoint", &s(&export), "--shards", &s(&root), "--clip-len", "9", "--out", &s(&a)]);
    assert!(!err.status.success() && String::from_utf8_lossy(&err.stderr).contains("no episode with at least 9 frames"));
}

#[test]
fn clear_errors_for_bad_checkpoints_and_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let out = spotlight(&["export", "--checkpoint", &s(dir.path()), "--out", &s(&dir.path().join("e"))]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("no complete checkpoint"), "{stderr}");
    assert!(!dir.path().join("e").exists());

    let export = tiny_export(dir.path());
    let missing = dir.path().join("nope.png");
    let out = spotlight(&["encode", "--checkpoint", &s(&export), "--images", &s(&missing), "--out", &s(&dir.path().join("o.st"))]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("nope.png"), "{stderr}");
    std::fs::write(dir.path().join("bad.png"), b"not a png").unwrap();
    let out = spotlight(&["encode", "--checkpoint", &s(&export), "--images", &s(&dir.path().join("bad.png")), "--out", &s(&dir.path().join("o.st"))]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("bad.png") && stderr.contains("decode"), "{stderr}");
    assert!(!dir.path().join("o.st").exists());
}
