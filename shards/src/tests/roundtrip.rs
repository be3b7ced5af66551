use super::{episode, info};
use crate::error::Error;
use crate::manifest::Manifest;
use crate::reader::ShardReader;
use crate::schema::image_column;
use crate::storage::Location;
use crate::writer::{self, ShardWriter, WriterOptions};
use crate::{Scope, Values};

const REL: &str = "bridge_dataset/train/bridge_dataset-train-00000-of-00001.parquet";

fn write(loc: &Location, eps: &[crate::Episode], opts: WriterOptions) -> crate::ShardEntry {
    let mut w = ShardWriter::create(loc, REL, info("bridge_dataset"), opts).unwrap();
    for ep in eps {
        w.write_episode(ep).unwrap();
    }
    w.finish().unwrap()
}

fn locations() -> (tempfile::TempDir, Vec<Location>) {
    let dir = tempfile::tempdir().unwrap();
    let local = Location::local(dir.path()).unwrap();
    (dir, vec![local, Location::in_memory()])
}

#[test]
fn episodes_round_trip_exactly() {
    let eps = vec![episode("bridge_dataset", 3, 5), episode("bridge_dataset", 4, 1), episode("bridge_dataset", 9, 8)];
    let (_dir, locs) = locations();
    for loc in locs {
        let entry = write(&loc, &eps, WriterOptions::default());
        assert_eq!((entry.episodes, entry.frames), (3, 14));
        assert_eq!(entry.episode_frames, vec![5, 1, 8]);
        assert_eq!(entry.first_episode_index, 3);
        assert_eq!(entry.episode_indices, vec![3, 4, 9], "non-contiguous indices are listed");
        let bytes = loc.get(REL).unwrap();
        assert_eq!(entry.bytes, bytes.len() as u64);
        assert_eq!(entry.sha256, hex::encode(<sha2::Sha256 as sha2::Digest>::digest(&bytes)));

        let r = ShardReader::open(&loc, REL).unwrap();
        assert_eq!(r.num_rows(), 14);
        let back = r.read_all_episodes().unwrap();
        assert_eq!(back, eps, "{loc:?}");
        // Any episode alone, by its manifest row range.
        assert_eq!(r.read_episodes(entry.episode_rows(2).unwrap()).unwrap(), vec![eps[2].clone()]);

        // The `_done` record is a one-shard manifest equal to what finish() returned.
        let done = Manifest::read(&loc, &entry.done_path()).unwrap();
        let d = &done.datasets["bridge_dataset"];
        assert_eq!(d.shards, vec![entry.clone()]);
        assert_eq!((d.cameras.clone(), d.masks.clone(), d.state_dim, d.fps), (vec!["image_0".to_string(), "image_1".into()], vec!["image_0".to_string()], 7, 5.0));
        assert_eq!(Manifest::from_done_records(&loc).unwrap(), done);
    }
}

#[test]
fn file_metadata_and_field_metadata() {
    let loc = Location::in_memory();
    write(&loc, &[episode("bridge_dataset", 0, 3)], WriterOptions::default());
    let r = ShardReader::open(&loc, REL).unwrap();
    assert_eq!(r.key_value(writer::KV_FORMAT), Some("spotlight-shards"));
    assert_eq!(r.key_value(writer::KV_FORMAT_VERSION), Some("1"));
    assert_eq!(r.key_value(writer::KV_DATASET), Some("bridge_dataset"));
    assert_eq!(r.fps().unwrap(), 5.0);
    assert_eq!(r.cameras().unwrap(), vec!["image_0", "image_1"]);
    let source: serde_json::Value = serde_json::from_str(r.key_value(writer::KV_SOURCE).unwrap()).unwrap();
    assert_eq!(source["source_file"], "bridge_dataset-train.tfrecord-00000-of-00001");
    let hf: serde_json::Value = serde_json::from_str(r.key_value(writer::KV_HUGGINGFACE).unwrap()).unwrap();
    let feats = &hf["info"]["features"];
    assert_eq!(feats["observation.images.image_0"]["_type"], "Image");
    assert_eq!(feats["observation.masks.image_0"]["_type"], "Image");
    assert_eq!(feats["action"], serde_json::json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": 7, "_type": "List"}));
    assert_eq!(feats["observation.depth"]["dtype"], "large_binary");
    let schema = r.schema();
    assert_eq!(schema.metadata()[writer::KV_HUGGINGFACE], r.key_value(writer::KV_HUGGINGFACE).unwrap(), "also in the embedded Arrow schema");
    let f = schema.field_with_name("observation.joint_position").unwrap();
    assert_eq!(f.metadata()["spotlight.source_key"], "steps/observation/joint_position");
    assert_eq!(f.metadata()["spotlight.shape"], "[2,3]");
    assert_eq!(f.metadata()["spotlight.scope"], "step");
    let f = schema.field_with_name("action.original").unwrap();
    assert_eq!(f.metadata()["spotlight.source_key"], "steps/action");
    let f = schema.field_with_name("episode_metadata.file_path").unwrap();
    assert_eq!((f.metadata()["spotlight.source_key"].as_str(), f.metadata()["spotlight.scope"].as_str()), ("episode_metadata/file_path", "episode"));
    assert_eq!(schema.field_with_name("observation.images.image_0").unwrap().metadata()["spotlight.image_format"], "jpeg");
    assert_eq!(schema.field_with_name("observation.masks.image_0").unwrap().metadata()["spotlight.image_format"], "png");
    // Frames are stored uncompressed, without statistics; numbers are zstd.
    let rg = r.parquet_metadata().row_group(0);
    for c in rg.columns() {
        let name = c.column_path().parts()[0].clone();
        let frames = name.starts_with("observation.images.") || name.starts_with("observation.masks.");
        let want = if frames { parquet::basic::Compression::UNCOMPRESSED } else { parquet::basic::Compression::ZSTD(Default::default()) };
        assert_eq!(std::mem::discriminant(&c.compression()), std::mem::discriminant(&want), "{name}");
        assert_eq!(c.statistics().is_none(), frames, "{name}");
    }
    assert!(r.parquet_metadata().page_index().is_some(), "offset index read at open");
}

#[test]
fn selective_reads_fetch_only_the_needed_pages() {
    let eps: Vec<_> = (0..40).map(|i| episode("bridge_dataset", i, 10)).collect();
    let loc = Location::in_memory();
    let opts = WriterOptions { page_bytes: 8 << 10, ..WriterOptions::default() };
    let entry = write(&loc, &eps, opts);
    let r = ShardReader::open(&loc, REL).unwrap();
    let rows = entry.episode_rows(17).unwrap();
    let before = loc.io_stats();
    let col = image_column("image_0");
    let batch = r.read_rows(rows.clone(), &[col.as_str(), "frame_index"]).unwrap();
    let fetched = loc.io_stats().bytes - before.bytes;
    assert_eq!(batch.num_rows(), 10);
    assert_eq!(batch.schema().fields().iter().map(|f| f.name().as_str()).collect::<Vec<_>>(), vec!["frame_index", col.as_str()], "schema order");
    let frames = batch.column(1).as_any().downcast_ref::<arrow::array::LargeBinaryArray>().unwrap();
    for (t, want) in eps[17].cameras[0].frames.iter().enumerate() {
        assert_eq!(frames.value(t), &want[..]);
    }
    assert!(fetched * 10 < entry.bytes, "one episode × one camera fetched {fetched} of {} bytes", entry.bytes);
    let e = r.read_rows(0..1, &["nope"]).unwrap_err().to_string();
    assert!(e.contains("no column `nope`; columns: dataset, episode_index"), "{e}");
    assert!(r.read_rows(0..401, &["task"]).is_err());
    let empty = r.read_rows(5..5, &["task", "action"]).unwrap();
    assert_eq!((empty.num_rows(), empty.num_columns()), (0, 2));
    let scanned: usize = r.scan(Some(&["frame_index"])).unwrap().map(|b| b.unwrap().num_rows()).sum();
    assert_eq!(scanned, 400);
}

#[test]
fn row_groups_are_cut_between_episodes() {
    let eps: Vec<_> = (0..12).map(|i| episode("bridge_dataset", i, 6 + i as usize % 3)).collect();
    let one = arrow::array::RecordBatch::get_array_memory_size(
        &crate::schema::episode_batch("t", &std::sync::Arc::new(crate::schema::episode_schema(&eps[0]).unwrap()), &eps[0]).unwrap(),
    );
    let loc = Location::in_memory();
    let entry = write(&loc, &eps, WriterOptions { row_group_bytes: one * 3, ..WriterOptions::default() });
    let r = ShardReader::open(&loc, REL).unwrap();
    let groups = r.row_group_rows();
    assert!(groups.len() >= 3, "{groups:?}");
    let starts: std::collections::HashSet<usize> = (0..eps.len()).map(|k| entry.episode_rows(k).unwrap().start).collect();
    let mut at = 0;
    for g in &groups {
        assert!(starts.contains(&at), "row group starting at row {at} splits an episode ({groups:?})");
        at += g;
    }
    assert_eq!(r.read_all_episodes().unwrap(), eps);

    // One episode bigger than the target is split (and still reads back whole).
    let big = vec![episode("bridge_dataset", 0, 20)];
    let loc = Location::in_memory();
    write(&loc, &big, WriterOptions { row_group_bytes: 4096, ..WriterOptions::default() });
    let r = ShardReader::open(&loc, REL).unwrap();
    assert!(r.row_group_rows().len() > 1);
    assert_eq!(r.read_all_episodes().unwrap(), big);
}

#[test]
fn dropped_or_failed_writers_leave_nothing_visible() {
    let (dir, locs) = locations();
    for loc in locs {
        let mut w = ShardWriter::create(&loc, REL, info("bridge_dataset"), WriterOptions { row_group_bytes: 1024, ..Default::default() }).unwrap();
        for i in 0..5 {
            w.write_episode(&episode("bridge_dataset", i, 4)).unwrap();
        }
        drop(w);
        assert!(loc.list("").unwrap().is_empty(), "{loc:?}: {:?}", loc.list(""));

        let w = ShardWriter::create(&loc, REL, info("bridge_dataset"), WriterOptions::default()).unwrap();
        assert!(matches!(w.finish(), Err(Error::EmptyShard { .. })));
        assert!(loc.list("").unwrap().is_empty());
    }
    // No hidden temporary file is left either.
    let leftovers: Vec<_> = walk(dir.path());
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

fn walk(p: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(p).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            out.extend(walk(&e.path()));
        } else {
            out.push(e.path());
        }
    }
    out
}

#[test]
fn mismatched_episodes_are_clear_errors() {
    let loc = Location::in_memory();
    let mut w = ShardWriter::create(&loc, REL, info("bridge_dataset"), WriterOptions::default()).unwrap();
    w.write_episode(&episode("bridge_dataset", 0, 3)).unwrap();

    let mut missing = episode("bridge_dataset", 1, 3);
    missing.extra.retain(|f| f.name != "reward");
    let e = w.write_episode(&missing).unwrap_err().to_string();
    assert!(e.contains("episode 1: column `reward` does not match the shard schema: missing from this episode"), "{e}");

    let mut retyped = episode("bridge_dataset", 1, 3);
    retyped.extra[1].values = Values::I64(vec![1, 2, 3]);
    let e = w.write_episode(&retyped).unwrap_err().to_string();
    assert!(e.contains("column `reward` does not match the shard schema: type Int64 vs shard type Float32"), "{e}");

    let mut reshaped = episode("bridge_dataset", 1, 3);
    reshaped.extra[0].shape = vec![3, 2];
    let e = w.write_episode(&reshaped).unwrap_err().to_string();
    assert!(e.contains("column `observation.joint_position`") && e.contains("metadata"), "{e}");

    let mut png = episode("bridge_dataset", 1, 3);
    png.cameras[0].frames[2] = png.masks[0].frames[0].clone();
    let e = w.write_episode(&png).unwrap_err().to_string();
    assert!(e.contains("column `observation.images.image_0`") && e.contains("frame 2 is png"), "{e}");

    let mut short = episode("bridge_dataset", 1, 3);
    short.action.pop();
    let e = w.write_episode(&short).unwrap_err().to_string();
    assert_eq!(e, "episode 1 of `bridge_dataset`: action has 20 values, expected T×7 = 21");

    let mut ep_scope = episode("bridge_dataset", 1, 3);
    ep_scope.extra.iter_mut().find(|f| f.scope == Scope::Episode).unwrap().values = Values::Str(vec!["a".into(), "b".into()]);
    let e = w.write_episode(&ep_scope).unwrap_err().to_string();
    assert!(e.contains("feature `episode_metadata.file_path` (Episode scope, shape []) has 2 values, expected 1"), "{e}");

    let e = w.write_episode(&episode("bridge_dataset", 0, 3)).unwrap_err().to_string();
    assert!(e.contains("episode_index must increase within a shard (previous 0)"), "{e}");
    let e = w.write_episode(&episode("droid_101", 5, 3)).unwrap_err().to_string();
    assert!(e.contains("dataset `droid_101` in a shard of `bridge_dataset`"), "{e}");
    let mut dup = episode("bridge_dataset", 7, 3);
    dup.extra[0].name = "reward".into();
    assert!(w.write_episode(&dup).unwrap_err().to_string().contains("column `reward` appears twice"));

    // The failed episodes left the shard intact.
    w.write_episode(&episode("bridge_dataset", 8, 2)).unwrap();
    let entry = w.finish().unwrap();
    assert_eq!(entry.episode_frames, vec![3, 2]);
    let back = ShardReader::open(&loc, REL).unwrap().read_all_episodes().unwrap();
    assert_eq!(back, vec![episode("bridge_dataset", 0, 3), episode("bridge_dataset", 8, 2)]);
}

#[test]
fn zero_dim_state_and_no_extras() {
    let mut ep = episode("bridge_dataset", 0, 4);
    ep.state.clear();
    ep.state_dim = 0;
    ep.extra.clear();
    ep.masks.clear();
    let loc = Location::in_memory();
    write(&loc, std::slice::from_ref(&ep), WriterOptions::default());
    assert_eq!(ShardReader::open(&loc, REL).unwrap().read_all_episodes().unwrap(), vec![ep]);
}
