//! End to end: `spotlight fixtures rlds` → `spotlight ingest` → `spotlight shards inspect | verify | merge`.

use std::path::Path;
use std::process::{Command, Output};

fn spotlight(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_spotlight")).args(args).output().expect("run spotlight")
}

fn ok(args: &[&str]) -> String {
    let out = spotlight(args);
    assert!(out.status.success(), "spotlight {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).expect("utf-8 stdout")
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

/// A fixture dataset of `schema` ingested into `root`.
fn ingest(tmp: &Path, schema: &str, root: &Path, extra: &[&str]) {
    let src = tmp.join(format!("src_{schema}"));
    if !src.exists() {
        ok(&["fixtures", "rlds", "--schema", schema, "--out", p(&src), "--episodes", "6", "--shards", "2", "--steps-min", "3", "--steps-max", "6", "--size", "32x40"]);
    }
    let mut args = vec!["ingest", "--source", p(&src), "--out", p(root)];
    args.extend_from_slice(extra);
    ok(&args);
}

fn manifest(root: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(root.join("manifest.json")).unwrap()).unwrap()
}

fn first_shard(root: &Path) -> std::path::PathBuf {
    let m = manifest(root);
    let (_, d) = m["datasets"].as_object().unwrap().iter().next().unwrap();
    root.join(d["shards"][0]["path"].as_str().unwrap())
}

#[test]
fn inspect_reports_what_the_manifest_and_files_hold() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("root");
    ingest(tmp.path(), "bridge", &root, &[]);
    let m = manifest(&root);
    let j: serde_json::Value = serde_json::from_str(&ok(&["shards", "inspect", p(&root), "--json"])).unwrap();
    assert_eq!(j["episodes"], 6);
    assert_eq!(j["frames"], m["frames"]);
    let d = &j["datasets"]["bridge_dataset"];
    assert_eq!(d["episodes"], 6);
    assert_eq!(d["frames"], m["datasets"]["bridge_dataset"]["frames"]);
    assert_eq!(d["shards"], 2);
    assert_eq!(d["fps"], 5.0);
    assert_eq!(d["cameras"], serde_json::json!(["image_0", "image_1", "image_2", "image_3"]));
    let columns: Vec<&str> = d["columns"].as_array().unwrap().iter().map(|c| c["name"].as_str().unwrap()).collect();
    assert_eq!(&columns[..8], ["dataset", "episode_index", "frame_index", "timestamp", "task", "action", "observation.state", "observation.images.image_0"]);
    assert!(columns.contains(&"episode_metadata.file_path"));
    let text = ok(&["shards", "inspect", p(&root)]);
    assert!(text.contains("bridge_dataset  (adapter bridge, 5 fps"), "{text}");
    assert!(text.contains("cameras: image_0, image_1, image_2, image_3"), "{text}");
}

#[test]
fn verify_passes_clean_roots_and_fails_on_damage() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("root");
    ingest(tmp.path(), "bridge", &root, &[]);
    let out = ok(&["shards", "verify", p(&root)]);
    assert!(out.starts_with("ok: 2 shards, 6 episodes"), "{out}");

    // One flipped byte.
    let shard = first_shard(&root);
    let mut bytes = std::fs::read(&shard).unwrap();
    let original = bytes.clone();
    let at = bytes.len() / 2;
    bytes[at] ^= 1;
    std::fs::write(&shard, &bytes).unwrap();
    let out = spotlight(&["shards", "verify", p(&root)]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("sha256 is") && err.contains("verify failed"), "{err}");

    // A missing file.
    std::fs::remove_file(&shard).unwrap();
    let out = spotlight(&["shards", "verify", p(&root)]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not found"));

    // A count that no longer matches (the file itself restored).
    std::fs::write(&shard, &original).unwrap();
    let mut m = manifest(&root);
    let s = &mut m["datasets"]["bridge_dataset"]["shards"][0];
    let f0 = s["episode_frames"][0].as_u64().unwrap();
    let f1 = s["episode_frames"][1].as_u64().unwrap();
    s["episode_frames"][0] = (f0 + 1).into();
    s["episode_frames"][1] = (f1 - 1).into();
    std::fs::write(root.join("manifest.json"), serde_json::to_string(&m).unwrap()).unwrap();
    let out = spotlight(&["shards", "verify", p(&root), "--json"]);
    assert_eq!(out.status.code(), Some(1));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let problems = report["problems"].as_array().unwrap();
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].as_str().unwrap().contains("differ from the manifest at episode 0"), "{problems:?}");
}

#[test]
fn merge_combines_job_array_workers_and_roots() {
    let tmp = tempfile::tempdir().unwrap();
    // Reference: one run.
    let single = tmp.path().join("single");
    ingest(tmp.path(), "bridge", &single, &[]);
    // Two job-array workers into one root, then merge.
    let arr = tmp.path().join("array");
    ingest(tmp.path(), "bridge", &arr, &["--worker-index", "0", "--num-workers", "2"]);
    ingest(tmp.path(), "bridge", &arr, &["--worker-index", "1", "--num-workers", "2"]);
    std::fs::remove_file(arr.join("manifest.json")).ok();
    let out = ok(&["shards", "merge", p(&arr)]);
    assert!(out.contains("1 datasets, 2 shards, 6 episodes"), "{out}");
    let (mut a, mut b) = (manifest(&arr), manifest(&single));
    a["created_by"] = "".into();
    b["created_by"] = "".into();
    assert_eq!(a, b, "merged worker manifests equal a single run's manifest");
    ok(&["shards", "verify", p(&arr)]);

    // Two roots of different datasets into a third directory: paths become absolute, verify follows them.
    let fractal = tmp.path().join("fractal");
    ingest(tmp.path(), "fractal", &fractal, &[]);
    let both = tmp.path().join("both");
    ok(&["shards", "merge", p(&single), p(&fractal), "--out", p(&both)]);
    let m = manifest(&both);
    assert_eq!(m["episodes"], 12);
    let path = m["datasets"]["fractal20220817_data"]["shards"][0]["path"].as_str().unwrap();
    assert!(path.starts_with(p(&fractal)), "{path}");
    ok(&["shards", "verify", p(&both)]);
    let j: serde_json::Value = serde_json::from_str(&ok(&["shards", "inspect", p(&both), "--json"])).unwrap();
    assert_eq!(j["datasets"]["fractal20220817_data"]["episodes"], 6);
    assert_eq!(j["datasets"]["bridge_dataset"]["episodes"], 6);

    let out = spotlight(&["shards", "merge", p(&single), p(&fractal)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("needs --out"));
}
