//! Resume: a rerun skips finished shards; a run killed with SIGKILL mid-ingest, then rerun, leaves
//! output byte-identical to a clean run (no half-written shard is ever visible).

mod ingest_util;
use ingest_util::*;

use std::time::{Duration, Instant};

/// Visible files (hidden temporaries of a killed run are excluded; they never count as output).
fn visible(root: &std::path::Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    tree(root).into_iter().filter(|(k, _)| !k.rsplit('/').next().unwrap_or("").starts_with('.')).collect()
}

fn fixture(shards: &str, episodes: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    ok(&["fixtures", "rlds", "--schema", "droid", "--out", p(dir.path()), "--episodes", episodes, "--shards", shards, "--steps-min", "8", "--steps-max", "12", "--size", "48x64"]);
    dir
}

#[test]
fn rerun_skips_finished_shards_and_changes_nothing() {
    let (src, out) = (fixture("3", "6"), tempfile::tempdir().unwrap());
    let first = json(&ok(&["ingest", "--source", p(src.path()), "--out", p(out.path()), "--json"]));
    assert_eq!((first["shards_written"].as_u64(), first["shards_resumed"].as_u64()), (Some(3), Some(0)));
    let before = visible(out.path());
    let second = json(&ok(&["ingest", "--source", p(src.path()), "--out", p(out.path()), "--json"]));
    assert_eq!((second["shards_written"].as_u64(), second["shards_resumed"].as_u64(), second["episodes"].as_u64()), (Some(0), Some(3), Some(6)));
    assert_eq!(visible(out.path()), before);
}

#[test]
fn killed_run_then_rerun_equals_clean_run() {
    let src = fixture("16", "32");
    let (clean, killed) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    ok(&["ingest", "--source", p(src.path()), "--out", p(clean.path()), "--workers", "1", "--resize", "40x40"]);
    let done_dir = killed.path().join("droid_101/train/_done");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_spotlight"))
        .args(["ingest", "--source", p(src.path()), "--out", p(killed.path()), "--workers", "1", "--resize", "40x40"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Kill -9 as soon as the first shard is committed (mid-way through the second).
    let deadline = Instant::now() + Duration::from_secs(120);
    let done_at_kill = loop {
        let n = std::fs::read_dir(&done_dir).map(|d| d.flatten().filter(|e| !e.file_name().to_string_lossy().starts_with('.')).count()).unwrap_or(0);
        if n > 0 || Instant::now() > deadline {
            child.kill().unwrap();
            break n;
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let status = child.wait().unwrap();
    assert!(!status.success(), "the run must have been killed, not finished");
    assert!((1..16).contains(&done_at_kill), "killed after {done_at_kill} of 16 shards");
    assert!(!killed.path().join("manifest.json").exists());
    // Whatever is visible after the kill is complete: every .parquet opens and has all its rows.
    let loc = spotlight_shards::Location::local(killed.path()).unwrap();
    for name in visible(killed.path()).keys().filter(|k| k.ends_with(".parquet")) {
        let r = spotlight_shards::ShardReader::open(&loc, name).unwrap_or_else(|e| panic!("{name} visible but incomplete: {e}"));
        assert_eq!(r.read_all_episodes().unwrap().len(), 2, "{name}");
    }
    let rerun = json(&ok(&["ingest", "--source", p(src.path()), "--out", p(killed.path()), "--workers", "1", "--resize", "40x40", "--json"]));
    assert!(rerun["shards_resumed"].as_u64().unwrap() >= done_at_kill as u64);
    assert_eq!(visible(killed.path()), visible(clean.path()));
    // The killed run's temporary files were cleaned up by the rerun.
    assert_eq!(tree(killed.path()).len(), visible(killed.path()).len());
}
