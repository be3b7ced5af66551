//! End-to-end: `spotlight embed` through a hub id in a fake HF cache (laid out like `huggingface_hub`'s,
//! filled from the reference model's `save_pretrained` files), and `spotlight features` → cache reader
//! round trip, resume, f16, roots addressed by `file://` URL and through an object store, and weights
//! overwritten in place.

mod backbone_common;

use backbone_common::{assert_close, load_st, max_abs, python, reference, repo};
use spotlight_pretrain::backbone::preprocess::Crop;
use spotlight_pretrain::backbone::{Dinov2, Layer};
use spotlight_pretrain::features::{self, FeatureCache, FeatureConfig};
use spotlight_shards::Location;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn spotlight(args: &[&str], env: &[(&str, &Path)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_spotlight"));
    cmd.args(args).env_remove("HF_HUB_CACHE").env_remove("HUGGINGFACE_HUB_CACHE");
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().expect("running spotlight")
}

fn ok(out: Output) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "spotlight failed: {stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `<home>/hub/models--facebook--dinov2-small/{refs/main, snapshots/<commit>/…}`.
fn fake_hf_home(model_dir: &Path) -> tempfile::TempDir {
    let home = tempfile::tempdir().unwrap();
    let commit = "0123456789abcdef0123456789abcdef01234567";
    let repo_dir = home.path().join("hub/models--facebook--dinov2-small");
    let snap = repo_dir.join("snapshots").join(commit);
    std::fs::create_dir_all(&snap).unwrap();
    std::fs::create_dir_all(repo_dir.join("refs")).unwrap();
    std::fs::write(repo_dir.join("refs/main"), commit).unwrap();
    for f in ["config.json", "model.safetensors"] {
        std::fs::copy(model_dir.join(f), snap.join(f)).unwrap();
    }
    home
}

#[test]
fn embed_by_hub_id_matches_python_preprocessing_and_model() {
    let dir = reference("small");
    let home = fake_hf_home(&dir.join("hf"));
    let out = tempfile::tempdir().unwrap();
    let feats = out.path().join("feats.safetensors");
    let (img0, img1) = (dir.join("img0.png"), dir.join("img1.png"));
    let args = ["embed", "--backbone", "facebook/dinov2-small", "--device", "cpu", "--resolution", "224", "--out", feats.to_str().unwrap(), "--images", img0.to_str().unwrap(), img1.to_str().unwrap()];
    ok(spotlight(&args, &[("HF_HOME", home.path()), ("HF_HUB_OFFLINE", Path::new("1"))]));
    let got = load_st(&feats);
    let refs = load_st(&dir.join("refs.safetensors"));
    // Python: short side → 224 (bicubic antialias), central crop, ImageNet norm, official +0.1 rule.
    assert_close("embed features", &got["features"], &refs["embed.prenorm"], 1e-4);
    assert_close("embed cls", &got["cls"], &refs["embed.cls"], 1e-4);

    // HF_HUB_CACHE wins over HF_HOME, as in huggingface_hub.
    let again = out.path().join("again.safetensors");
    let args = ["embed", "--backbone", "facebook/dinov2-small@0123456789abcdef0123456789abcdef01234567", "--device", "cpu", "--out", again.to_str().unwrap(), "--images", img0.to_str().unwrap()];
    ok(spotlight(&args, &[("HF_HOME", Path::new("/nonexistent")), ("HF_HUB_CACHE", &home.path().join("hub"))]));
    assert_eq!(backbone_common::max_abs(&load_st(&again)["features"], &got["features"].narrow(0, 0, 1)), 0.0);

    // Offline and not cached: a clear error that says how to get the model.
    let out = spotlight(&["embed", "--backbone", "facebook/dinov2-large", "--device", "cpu", "--out", "x.safetensors", "--images", img0.to_str().unwrap()], &[("HF_HOME", home.path()), ("HF_HUB_OFFLINE", Path::new("1"))]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("HF_HUB_OFFLINE is set") && stderr.contains("hf download facebook/dinov2-large"), "{stderr}");
}

fn shard_root() -> tempfile::TempDir {
    let root = tempfile::tempdir().unwrap();
    let st = Command::new(python()).arg(repo().join("tests/python/ref_backbone_shards.py")).arg(root.path()).status().unwrap();
    assert!(st.success(), "ref_backbone_shards.py failed");
    root
}

fn build_cache(model: &Path, shards: &Path, out: &Path, dtype: &str) -> String {
    build_cache_from(model, shards.to_str().unwrap(), out, dtype)
}

/// `shards`: a path or URL, passed to `--shards` as is.
fn build_cache_from(model: &Path, shards: &str, out: &Path, dtype: &str) -> String {
    let args = ["features", "--backbone", model.to_str().unwrap(), "--device", "cpu", "--shards", shards, "--out", out.to_str().unwrap(), "--resolution", "56", "--dtype", dtype, "--batch", "3", "--chunk-frames", "6"];
    ok(spotlight(&args, &[]))
}

/// Every chunk's tensors by chunk path, for bit-exact comparisons of two caches.
fn chunk_tensors(cache: &Path) -> Vec<(String, HashMap<String, tch::Tensor>)> {
    let m = FeatureCache::open(cache).unwrap().manifest().clone();
    m.chunks.iter().map(|c| (c.path.clone(), load_st(&cache.join(&c.path)))).collect()
}

fn assert_same_chunks(what: &str, a: &Path, b: &Path) {
    let (a, b) = (chunk_tensors(a), chunk_tensors(b));
    assert_eq!(a.iter().map(|c| &c.0).collect::<Vec<_>>(), b.iter().map(|c| &c.0).collect::<Vec<_>>(), "{what}: chunk lists differ");
    assert_eq!(a.len(), 6, "{what}");
    for ((path, x), (_, y)) in a.iter().zip(&b) {
        for name in ["features", "cls", "episode_index", "frame_index"] {
            assert_eq!(max_abs(&x[name], &y[name]), 0.0, "{what}: {path} `{name}` differs");
        }
    }
}

#[test]
fn feature_cache_round_trips_resumes_and_stores_f16() {
    let model_dir = reference("small").join("hf");
    let shards = shard_root();
    let out = tempfile::tempdir().unwrap();
    let cache_dir = out.path().join("f32");
    let first = build_cache(&model_dir, shards.path(), &cache_dir, "f32");
    // 20 frames × 2 cameras; chunk-frames 6 → shard 0 [5,3,4] → chunks {5,3}+{4}, shard 1 [2,6] → {2,6}.
    assert!(first.contains("40 frames in 6 chunks (6 written, 0 already done)"), "{first}");

    let model = Dinov2::load(model_dir.to_str().unwrap(), tch::Device::Cpu, tch::Kind::Float).unwrap();
    let cache = FeatureCache::open(&cache_dir).unwrap();
    assert_eq!(cache.manifest().grid, [4, 4]);
    let episodes: [(u64, usize); 5] = [(0, 5), (1, 3), (2, 4), (3, 2), (4, 6)];
    for camera in ["image_0", "wrist"] {
        for (ep, len) in episodes {
            assert_eq!(cache.episode_len("toy", camera, ep), Some(len));
            let frames: Vec<i64> = (0..len as i64).rev().collect(); // any order
            let files: Vec<PathBuf> = frames.iter().map(|f| shards.path().join(format!("frames/{camera}/{ep}_{f}.png"))).collect();
            let (direct, cls) = features::embed_files(&model, &files, 56, Crop::Center, Layer::Prenorm).unwrap();
            let cached = cache.frames("toy", camera, ep, &frames).unwrap();
            assert_close(&format!("cache {camera} ep {ep}"), &cached.features, &direct, 1e-4);
            assert_close(&format!("cache cls {camera} ep {ep}"), &cached.cls, &cls, 1e-4);
        }
    }
    assert!(cache.frames("toy", "wrist", 4, &[6]).is_err());
    assert!(cache.frames("toy", "wrist", 9, &[0]).is_err());

    // Resume: nothing to do; then one lost chunk is recomputed and nothing else.
    let again = build_cache(&model_dir, shards.path(), &cache_dir, "f32");
    assert!(again.contains("(0 written, 6 already done)"), "{again}");
    std::fs::remove_file(cache_dir.join("toy/train/toy-train-00001-of-00002/wrist-00000.safetensors")).unwrap();
    let again = build_cache(&model_dir, shards.path(), &cache_dir, "f32");
    assert!(again.contains("(1 written, 5 already done)") && again.contains("computed 8 frames"), "{again}");

    // f16 storage: within f16 rounding of the f32 cache (relative 2^-11, plus a small absolute floor).
    let half_dir = out.path().join("f16");
    build_cache(&model_dir, shards.path(), &half_dir, "f16");
    let half = FeatureCache::open(&half_dir).unwrap();
    let a = half.frames("toy", "image_0", 4, &[0, 5]).unwrap().features;
    let b = cache.frames("toy", "image_0", 4, &[0, 5]).unwrap().features;
    let bound = (b.abs() * (1.0 / 2048.0) + 1e-3).to_kind(tch::Kind::Double);
    let excess = ((&a - &b).abs().to_kind(tch::Kind::Double) - bound).max().double_value(&[]);
    assert!(excess <= 0.0, "f16 cache exceeds f16 rounding by {excess}");
}

#[test]
fn feature_cache_reads_file_urls_and_object_stores_like_local_paths() {
    let model_dir = reference("small").join("hf");
    let shards = shard_root();
    let out = tempfile::tempdir().unwrap();
    let local = out.path().join("local");
    build_cache(&model_dir, shards.path(), &local, "f32");

    // `--shards file:///abs/path`: the same chunks, bit for bit.
    let url = format!("file://{}", std::fs::canonicalize(shards.path()).unwrap().display());
    let via_url = out.path().join("url");
    let printed = build_cache_from(&model_dir, &url, &via_url, "f32");
    assert!(printed.contains("40 frames in 6 chunks (6 written, 0 already done)"), "{printed}");
    assert_same_chunks("file:// root", &local, &via_url);

    // The root copied into an object store (object_store's in-memory backend: the code path of gs://,
    // s3:// and http(s):// roots, ranged reads included).
    let store = Location::in_memory();
    for entry in ["manifest.json", "toy/train/toy-train-00000-of-00002.parquet", "toy/train/toy-train-00001-of-00002.parquet"] {
        store.put_atomic(entry, bytes::Bytes::from(std::fs::read(shards.path().join(entry)).unwrap())).unwrap();
    }
    let model = Dinov2::load(model_dir.to_str().unwrap(), tch::Device::Cpu, tch::Kind::Float).unwrap();
    let cfg = FeatureConfig { backbone: model_dir.display().to_string(), resolution: 56, dtype: features::CacheDtype::F32, batch: 3, chunk_frames: 6, ..Default::default() };
    let via_store = out.path().join("store");
    let s = features::build(&cfg, &model, &store, &via_store).unwrap();
    assert_eq!((s.chunks_written, s.frames_computed, s.frames_total), (6, 40, 40));
    assert!(store.io_stats().requests > 0);
    assert_same_chunks("object-store root", &local, &via_store);
    assert_eq!(FeatureCache::open(&via_store).unwrap().manifest().source, "memory://");

    // A manifest whose episode_frames disagree with the rows (totals still valid): a clear error naming
    // the shard, the row and both keys, and no cache manifest.
    let text = std::fs::read_to_string(shards.path().join("manifest.json")).unwrap();
    let mut m: serde_json::Value = serde_json::from_str(&text).unwrap();
    m["datasets"]["toy"]["shards"][0]["episode_frames"] = serde_json::json!([3, 5, 4]);
    store.put_atomic("manifest.json", bytes::Bytes::from(m.to_string())).unwrap();
    let bad_out = out.path().join("bad");
    let err = features::build(&cfg, &model, &store, &bad_out).unwrap_err().to_string();
    assert!(err.contains("toy/train/toy-train-00000-of-00002.parquet: row 3") && err.contains("row 3: (episode 0, frame 3)") && err.contains("(episode 1, frame 0)"), "{err}");
    assert!(!bad_out.join(features::MANIFEST).exists());
}

#[test]
fn feature_cache_fingerprints_weight_contents_not_paths() {
    let shards = shard_root();
    let tmp = tempfile::tempdir().unwrap();
    let model_dir = tmp.path().join("model");
    std::fs::create_dir_all(&model_dir).unwrap();
    for f in ["config.json", "model.safetensors"] {
        std::fs::copy(reference("small").join("hf").join(f), model_dir.join(f)).unwrap();
    }
    let cache = tmp.path().join("cache");
    build_cache(&model_dir, shards.path(), &cache, "f32");

    // The same weights under another path: every chunk is still valid.
    let again = build_cache(&reference("small").join("hf"), shards.path(), &cache, "f32");
    assert!(again.contains("(0 written, 6 already done)"), "{again}");

    // Weights overwritten in place (same path, same architecture): every chunk is recomputed, and the
    // cache then holds the new model's features.
    let weights = model_dir.join("model.safetensors");
    let mut tensors = load_st(&weights);
    let name = tensors.keys().find(|k| k.ends_with("cls_token")).cloned().expect("a cls_token tensor");
    let scaled = &tensors[&name] * 2.0;
    tensors.insert(name, scaled);
    let named: Vec<(&str, &tch::Tensor)> = tensors.iter().map(|(k, v)| (k.as_str(), v)).collect();
    spotlight_pretrain::backbone::st_io::write(&weights, &named, HashMap::new()).unwrap();
    let rebuilt = build_cache(&model_dir, shards.path(), &cache, "f32");
    assert!(rebuilt.contains("(6 written, 0 already done)"), "{rebuilt}");

    let model = Dinov2::load(model_dir.to_str().unwrap(), tch::Device::Cpu, tch::Kind::Float).unwrap();
    let files: Vec<PathBuf> = (0..6).map(|f| shards.path().join(format!("frames/image_0/4_{f}.png"))).collect();
    let (direct, cls) = features::embed_files(&model, &files, 56, Crop::Center, Layer::Prenorm).unwrap();
    let cached = FeatureCache::open(&cache).unwrap().frames("toy", "image_0", 4, &[0, 1, 2, 3, 4, 5]).unwrap();
    assert_close("rebuilt cache", &cached.features, &direct, 1e-4);
    assert_close("rebuilt cache cls", &cached.cls, &cls, 1e-4);
}
