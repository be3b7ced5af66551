//! Helpers shared by the `tests/ingest_*.rs` end-to-end tests (compiled into each via `mod ingest_util`).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use spotlight_ingest::tfrecord::{encode_records, Record, RecordReader};
use spotlight_shards::{Episode, Location, ShardReader};

pub const OCTO: &str = "../shared/fixtures/octo_bridge_debug/bridge_dataset/1.0.0";

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn spotlight(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_spotlight")).args(args).current_dir(repo()).output().expect("spawn spotlight")
}

/// Runs and asserts success; returns stdout.
pub fn ok(args: &[&str]) -> String {
    let out = spotlight(args);
    assert!(out.status.success(), "spotlight {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs and asserts failure; returns stderr.
pub fn fails(args: &[&str]) -> String {
    let out = spotlight(args);
    assert!(!out.status.success(), "spotlight {args:?} should have failed; stdout:\n{}", String::from_utf8_lossy(&out.stdout));
    String::from_utf8_lossy(&out.stderr).into_owned()
}

pub fn json(s: &str) -> serde_json::Value {
    serde_json::from_str(s).unwrap_or_else(|e| panic!("not JSON ({e}):\n{s}"))
}

pub fn manifest(root: &Path) -> serde_json::Value {
    json(&std::fs::read_to_string(root.join("manifest.json")).expect("manifest.json"))
}

pub fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

/// Every episode of every shard of `dataset/split`, in episode order.
pub fn episodes(root: &Path, dataset: &str, split: &str) -> Vec<Episode> {
    let loc = Location::local(root).unwrap();
    let mut shards: Vec<_> = std::fs::read_dir(root.join(dataset).join(split)).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| n.ends_with(".parquet") && !n.starts_with('.')).collect();
    shards.sort();
    let mut out = Vec::new();
    for s in shards {
        let r = ShardReader::open(&loc, &format!("{dataset}/{split}/{s}")).unwrap();
        out.extend(r.read_all_episodes().unwrap());
    }
    out
}

pub fn records(path: &Path) -> Vec<Record> {
    let bytes = std::fs::read(path).unwrap();
    RecordReader::new(&bytes[..], "t", Some(bytes.len() as u64)).map(|r| r.unwrap()).collect()
}

pub fn write_records(path: &Path, payloads: &[Vec<u8>]) {
    std::fs::write(path, encode_records(payloads.iter().map(|p| p.as_slice()))).unwrap();
}

/// Every file under `root` (relative path → bytes), hidden files included.
pub fn tree(root: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut std::collections::BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let path = e.path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                out.insert(path.strip_prefix(root).unwrap().display().to_string(), std::fs::read(&path).unwrap());
            }
        }
    }
    let mut out = Default::default();
    walk(root, root, &mut out);
    out
}
