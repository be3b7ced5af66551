use super::{episode, info};
use crate::manifest::{MANIFEST_FILE, Manifest};
use crate::storage::Location;
use crate::tools::verify;
use crate::writer::{ShardWriter, WriterOptions};

/// A root with two shards of one dataset and its manifest.
fn root() -> (tempfile::TempDir, Location, Manifest) {
    let dir = tempfile::tempdir().unwrap();
    let loc = Location::local(dir.path()).unwrap();
    for (shard, eps) in [(0u64, 0..3u64), (1, 3..5)] {
        let rel = format!("bridge_dataset/train/bridge_dataset-train-{shard:05}-of-00002.parquet");
        let mut w = ShardWriter::create(&loc, &rel, info("bridge_dataset"), WriterOptions::default()).unwrap();
        for i in eps {
            w.write_episode(&episode("bridge_dataset", i, 3 + i as usize)).unwrap();
        }
        w.finish().unwrap();
    }
    let m = Manifest::from_done_records(&loc).unwrap();
    m.write(&loc, MANIFEST_FILE).unwrap();
    (dir, loc, m)
}

#[test]
fn a_clean_root_verifies() {
    let (_d, loc, m) = root();
    let r = verify(&loc).unwrap();
    assert!(r.ok(), "{:?}", r.problems);
    assert_eq!((r.shards, r.episodes, r.frames), (2, 5, 3 + 4 + 5 + 6 + 7));
    assert_eq!(m.episodes, 5);
}

#[test]
fn a_flipped_byte_is_caught() {
    let (dir, loc, m) = root();
    let (_, s) = m.shards().next().unwrap();
    let path = dir.path().join(&s.path);
    let mut bytes = std::fs::read(&path).unwrap();
    // Flip a byte in the middle of the file (inside column data), keeping it readable Parquet or not.
    let mid = bytes.len() / 3;
    bytes[mid] ^= 0x40;
    std::fs::write(&path, bytes).unwrap();
    let r = verify(&loc).unwrap();
    assert!(r.problems.iter().any(|p| p.contains(&s.path) && p.contains("sha256 is")), "{:?}", r.problems);
}

#[test]
fn a_missing_file_is_caught() {
    let (dir, loc, m) = root();
    let (_, s) = m.shards().nth(1).unwrap();
    std::fs::remove_file(dir.path().join(&s.path)).unwrap();
    let r = verify(&loc).unwrap();
    assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
    assert!(r.problems[0].contains(&s.path) && r.problems[0].contains("not found"), "{:?}", r.problems);
}

#[test]
fn count_order_and_schema_mismatches_are_caught() {
    let (dir, loc, mut m) = root();
    // Move one frame from episode 0 to episode 1: totals still add up, the per-episode counts do not.
    {
        let s = &mut m.datasets.get_mut("bridge_dataset").unwrap().shards[0];
        s.episode_frames[0] -= 1;
        s.episode_frames[1] += 1;
    }
    m.datasets.get_mut("bridge_dataset").unwrap().cameras.reverse();
    m.write(&loc, MANIFEST_FILE).unwrap();
    let r = verify(&loc).unwrap();
    let all = r.problems.join("\n");
    assert!(all.contains("episodes (episode_index, frames) differ from the manifest at episode 0: file has Some((0, 3)), manifest Some((0, 2))"), "{all}");
    assert!(all.contains("cameras is [\"image_0\", \"image_1\"], manifest says [\"image_1\", \"image_0\"]"), "{all}");

    // An extra .parquet file that the manifest does not list.
    std::fs::copy(dir.path().join(&m.datasets["bridge_dataset"].shards[0].path), dir.path().join("bridge_dataset/train/stray.parquet")).unwrap();
    let r = verify(&loc).unwrap();
    assert!(r.problems.iter().any(|p| p.contains("stray.parquet: a .parquet file not listed")), "{:?}", r.problems);
}

#[test]
fn a_bad_manifest_is_an_error() {
    let (dir, loc, _) = root();
    std::fs::write(dir.path().join(MANIFEST_FILE), "{\"format\": 1").unwrap();
    let e = verify(&loc).unwrap_err().to_string();
    assert!(e.contains("manifest.json: invalid JSON at line 1"), "{e}");
}
