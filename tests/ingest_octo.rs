//! The real Octo `bridge_dataset` 1.0.0 debug sample (as TFDS wrote it) through `spotlight ingest`:
//! counts, cameras, actions, states and instructions equal what is on disk; frames byte-identical.

mod ingest_util;
use ingest_util::*;

use spotlight_ingest::example::{Example, Kind};

fn floats(map: &std::collections::BTreeMap<String, spotlight_ingest::example::Feature>, key: &str) -> Vec<f32> {
    match &map[key].kind {
        Some(Kind::FloatList(l)) => l.value.clone(),
        other => panic!("{key}: {other:?}"),
    }
}
fn bytes(map: &std::collections::BTreeMap<String, spotlight_ingest::example::Feature>, key: &str) -> Vec<Vec<u8>> {
    match &map[key].kind {
        Some(Kind::BytesList(l)) => l.value.iter().map(|b| b.to_vec()).collect(),
        other => panic!("{key}: {other:?}"),
    }
}

#[test]
fn octo_bridge_sample_ingests_exactly() {
    let out = tempfile::tempdir().unwrap();
    for split in ["train", "val"] {
        let report = json(&ok(&["ingest", "--source", OCTO, "--out", p(out.path()), "--split", split, "--json"]));
        assert_eq!(report["episodes"], 25);
        assert_eq!(report["frames"], 250);
        assert_eq!(report["adapter"], "bridge");
        assert_eq!(report["skipped"].as_array().unwrap().len(), 0);
    }
    let m = manifest(out.path());
    assert_eq!(m["episodes"], 50);
    assert_eq!(m["frames"], 500);
    let d = &m["datasets"]["bridge_dataset"];
    assert_eq!(d["fps"], 5.0);
    assert_eq!(d["cameras"], serde_json::json!(["image_0", "image_1", "image_2", "image_3"]));
    assert_eq!(d["state_dim"], 7);
    assert_eq!(d["source"]["version"], "1.0.0");

    for split in ["train", "val"] {
        let src = repo().join(OCTO).join(format!("bridge_dataset-{split}.tfrecord-00000-of-00001"));
        let recs = records(&src);
        assert_eq!(recs.len(), 25);
        if split == "train" {
            // rlds-formats.md §2.1: the first train record is 144,644 bytes.
            assert_eq!(recs[0].data.len(), 144_644);
        }
        let eps = episodes(out.path(), "bridge_dataset", split);
        assert_eq!(eps.len(), 25);
        for (k, (rec, ep)) in recs.into_iter().zip(&eps).enumerate() {
            let map = Example::parse(rec.data).unwrap().into_map();
            assert_eq!(ep.episode_index, k as u64);
            assert_eq!(ep.len(), 10);
            assert_eq!(ep.action, floats(&map, "steps/action"));
            assert_eq!(ep.state, floats(&map, "steps/observation/state"));
            let tasks: Vec<Vec<u8>> = ep.task.iter().map(|t| t.as_bytes().to_vec()).collect();
            assert_eq!(tasks, bytes(&map, "steps/language_instruction"));
            assert!(!ep.task[0].is_empty());
            let names: Vec<&str> = ep.cameras.iter().map(|c| c.name.as_str()).collect();
            assert_eq!(names, ["image_0", "image_1", "image_2", "image_3"]);
            for cam in &ep.cameras {
                let frames: Vec<Vec<u8>> = cam.frames.iter().map(|f| f.to_vec()).collect();
                assert_eq!(frames, bytes(&map, &format!("steps/observation/{}", cam.name)), "episode {k} {}", cam.name);
            }
            let emb = ep.extra.iter().find(|f| f.name == "language_embedding").unwrap();
            assert_eq!(emb.shape, vec![512]);
            assert_eq!(emb.values, spotlight_shards::Values::F32(floats(&map, "steps/language_embedding")));
            let path = ep.extra.iter().find(|f| f.name == "episode_metadata.file_path").unwrap();
            assert_eq!(path.values, spotlight_shards::Values::Str(vec![String::from_utf8(bytes(&map, "episode_metadata/file_path")[0].clone()).unwrap()]));
            assert!(ep.extra.iter().any(|f| f.name == "action.original"));
        }
    }
}

#[test]
fn octo_sample_cameras_and_max_episodes() {
    let out = tempfile::tempdir().unwrap();
    let report = json(&ok(&["ingest", "--source", OCTO, "--out", p(out.path()), "--cameras", "image_0,image_1", "--max-episodes", "7", "--json"]));
    assert_eq!(report["episodes"], 7);
    let eps = episodes(out.path(), "bridge_dataset", "train");
    assert_eq!(eps.len(), 7);
    assert!(eps.iter().all(|e| e.cameras.iter().map(|c| c.name.as_str()).eq(["image_0", "image_1"])));
    let err = fails(&["ingest", "--source", OCTO, "--out", p(out.path()), "--cameras", "wrist"]);
    assert!(err.contains("camera `wrist` not in this dataset (cameras: image_0, image_1, image_2, image_3)"), "{err}");
    let err = fails(&["ingest", "--source", OCTO, "--out", p(out.path()), "--split", "test"]);
    assert!(err.contains("no split `test` (splits: train, val)"), "{err}");
}
