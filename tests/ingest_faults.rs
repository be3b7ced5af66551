//! Fault tests: flipped byte, truncated file, bad protobuf, wrong features.json, bad JPEG under
//! --resize. Each checks the error text (file, byte offset, reason) under `--on-error fail` and the
//! result under `--on-error skip`.

mod ingest_util;
use ingest_util::*;

use std::path::{Path, PathBuf};

use spotlight_ingest::example::{Example, Kind};

const SHARD: &str = "bridge_dataset-train.tfrecord-00000-of-00001";

/// A 4-episode, 1-shard bridge fixture; returns (dir, record offsets, record payloads).
fn source() -> (tempfile::TempDir, Vec<u64>, Vec<Vec<u8>>) {
    let dir = tempfile::tempdir().unwrap();
    ok(&["fixtures", "rlds", "--schema", "bridge", "--out", p(dir.path()), "--episodes", "4", "--shards", "1", "--steps-min", "3", "--steps-max", "5", "--size", "24x32"]);
    let recs = records(&dir.path().join(SHARD));
    (dir, recs.iter().map(|r| r.offset).collect(), recs.iter().map(|r| r.data.to_vec()).collect())
}

fn shard_url(dir: &Path) -> String {
    format!("{}/{SHARD}", std::path::absolute(dir).unwrap().display())
}

fn ingest(src: &Path, out: &Path, extra: &[&str]) -> (bool, String, String) {
    let mut args = vec!["ingest", "--source", p(src), "--out", p(out), "--json"];
    args.extend_from_slice(extra);
    let o = spotlight(&args);
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// Under `fail`: non-zero exit with `expect` in stderr and no shard or manifest visible.
fn assert_fails(src: &Path, expect: &str, extra: &[&str]) {
    let out = tempfile::tempdir().unwrap();
    let (success, _, stderr) = ingest(src, out.path(), extra);
    assert!(!success, "should fail");
    assert!(stderr.contains(expect), "expected `{expect}` in:\n{stderr}");
    let visible: Vec<String> = tree(out.path()).into_keys().filter(|k| !k.rsplit('/').next().unwrap_or("").starts_with('.')).collect();
    assert!(visible.is_empty(), "nothing may be visible after a failure: {visible:?}");
}

/// Under `skip`: success, the skipped records listed, the surviving episode indices.
fn assert_skips(src: &Path, skipped: &[(u64, &str)], kept: &[u64], extra: &[&str]) {
    let out = tempfile::tempdir().unwrap();
    let mut args = vec!["--on-error", "skip"];
    args.extend_from_slice(extra);
    let (success, stdout, stderr) = ingest(src, out.path(), &args);
    assert!(success, "{stderr}");
    let r = json(&stdout);
    let got: Vec<(u64, String)> = r["skipped"].as_array().unwrap().iter().map(|s| (s["offset"].as_u64().unwrap(), s["reason"].as_str().unwrap().to_string())).collect();
    assert_eq!(got.len(), skipped.len(), "{got:?}");
    for ((off, reason), (want_off, want)) in got.iter().zip(skipped) {
        assert_eq!(off, want_off);
        assert!(reason.contains(want), "`{want}` not in `{reason}`");
    }
    assert_eq!(r["episodes"].as_u64(), Some(kept.len() as u64));
    if !kept.is_empty() {
        let idx: Vec<u64> = episodes(out.path(), "bridge_dataset", "train").iter().map(|e| e.episode_index).collect();
        assert_eq!(idx, kept);
        assert_eq!(manifest(out.path())["episodes"].as_u64(), Some(kept.len() as u64));
    }
}

#[test]
fn flipped_byte() {
    let (dir, offs, _) = source();
    let path = dir.path().join(SHARD);
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[offs[1] as usize + 12 + 100] ^= 0x20;
    std::fs::write(&path, bytes).unwrap();
    assert_fails(dir.path(), &format!("{} at byte {}: data CRC mismatch", shard_url(dir.path()), offs[1]), &[]);
    assert_skips(dir.path(), &[(offs[1], "data CRC mismatch")], &[0, 2, 3], &[]);
}

#[test]
fn truncated_file() {
    let (dir, offs, _) = source();
    let path = dir.path().join(SHARD);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 10]).unwrap();
    assert_fails(dir.path(), &format!("{} at byte {}: truncated file or corrupt length", shard_url(dir.path()), offs[3]), &[]);
    assert_skips(dir.path(), &[(offs[3], "truncated")], &[0, 1, 2], &[]);
}

#[test]
fn bad_proto() {
    let (dir, offs, mut payloads) = source();
    payloads[2] = b"\x0a\xff\xff\xff\x0f not a protobuf".to_vec();
    write_records(&dir.path().join(SHARD), &payloads);
    assert_fails(dir.path(), &format!("{} record at byte {}: not a tf.train.Example", shard_url(dir.path()), offs[2]), &[]);
    assert_skips(dir.path(), &[(offs[2], "not a tf.train.Example")], &[0, 1, 3], &[]);
}

fn edit_features(dir: &Path, key: &str, dims: &[&str]) -> PathBuf {
    let path = dir.join("features.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let steps = &mut v["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]["features"];
    steps[key]["tensor"]["shape"]["dimensions"] = serde_json::json!(dims);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    path
}

#[test]
fn wrong_features_json() {
    // An adapter key with the wrong shape: the job cannot start, whatever the policy.
    let (dir, _, _) = source();
    let path = edit_features(dir.path(), "action", &["8"]);
    let msg = format!("{}: adapter `bridge` needs `steps/action` with 7 numbers per step, features.json declares float32[8]", std::path::absolute(&path).unwrap().display());
    assert_fails(dir.path(), &msg, &[]);
    assert_fails(dir.path(), &msg, &["--on-error", "skip"]);
    // Any other key: every record is checked against it.
    let (dir, offs, _) = source();
    edit_features(dir.path(), "language_embedding", &["256"]);
    assert_fails(dir.path(), "record at byte 0: key `steps/language_embedding`: declared float32[256] expects T = ", &[]);
    let reason = "key `steps/language_embedding`: declared float32[256]";
    assert_skips(dir.path(), &[(offs[0], reason), (offs[1], reason), (offs[2], reason), (offs[3], reason)], &[], &[]);
}

#[test]
fn bad_jpeg_with_resize() {
    let (dir, offs, mut payloads) = source();
    let mut map = Example::parse(payloads[1].clone().into()).unwrap().into_map();
    let Some(Kind::BytesList(l)) = &mut map.get_mut("steps/observation/image_0").unwrap().kind else { panic!() };
    l.value[2] = bytes::Bytes::from_static(b"\xFF\xD8\xFF\x00 broken jpeg");
    payloads[1] = Example::from_features(map).to_bytes();
    write_records(&dir.path().join(SHARD), &payloads);
    // Passthrough never decodes frames: the corrupt frame is kept byte-for-byte.
    let out = tempfile::tempdir().unwrap();
    assert!(ingest(dir.path(), out.path(), &[]).0);
    let eps = episodes(out.path(), "bridge_dataset", "train");
    assert_eq!(eps[1].cameras[0].frames[2].as_ref(), b"\xFF\xD8\xFF\x00 broken jpeg");
    // --resize decodes every frame.
    assert_fails(dir.path(), &format!("{} record at byte {}: camera `image_0` step 2: image: JPEG", shard_url(dir.path()), offs[1]), &["--resize", "16x16"]);
    assert_skips(dir.path(), &[(offs[1], "camera `image_0` step 2")], &[0, 2, 3], &["--resize", "16x16"]);
}
