//! Round trips: fixture writer → `spotlight ingest` → Parquet → values equal what was written, for every
//! schema; plus --resize, image folders and job-array partitions.

mod ingest_util;
use ingest_util::*;

use std::collections::BTreeMap;

use spotlight_ingest::adapters::{column_name, rel2abs_gripper};
use spotlight_ingest::example::{Feature, Kind};
use spotlight_ingest::fixtures::{Decl, FixtureConfig, Schema};
use spotlight_shards::{Episode, Values};

fn fixture(schema: Schema) -> FixtureConfig {
    FixtureConfig { schema, episodes: 3, steps_min: 3, steps_max: 6, shards: 2, seed: 3, height: 24, width: 32, splits: vec!["train".into()] }
}

fn write_fixture(cfg: &FixtureConfig, dir: &std::path::Path) {
    let size = format!("{}x{}", cfg.height, cfg.width);
    let (e, s, lo, hi, seed) = (cfg.episodes.to_string(), cfg.shards.to_string(), cfg.steps_min.to_string(), cfg.steps_max.to_string(), cfg.seed.to_string());
    ok(&["fixtures", "rlds", "--schema", cfg.schema.name(), "--out", p(dir), "--episodes", &e, "--shards", &s, "--steps-min", &lo, "--steps-max", &hi, "--seed", &seed, "--size", &size]);
}

fn f32s(f: &Feature) -> Vec<f32> {
    match &f.kind {
        Some(Kind::FloatList(l)) => l.value.clone(),
        Some(Kind::Int64List(l)) => l.value.iter().map(|&v| v as f32).collect(),
        other => panic!("{other:?}"),
    }
}
fn blobs(f: &Feature) -> Vec<Vec<u8>> {
    match &f.kind {
        Some(Kind::BytesList(l)) => l.value.iter().map(|b| b.to_vec()).collect(),
        other => panic!("{other:?}"),
    }
}
/// Row-major concat of per-step blocks.
fn concat(t: usize, parts: &[(Vec<f32>, usize)]) -> Vec<f32> {
    (0..t).flat_map(|i| parts.iter().flat_map(move |(v, w)| v[i * w..(i + 1) * w].to_vec())).collect()
}

/// The standardized action and state, computed from the raw fields per docs/shards.md.
fn standard(schema: Schema, m: &BTreeMap<String, Feature>, t: usize) -> (Vec<f32>, Vec<f32>, &'static str) {
    let g = |k: &str| f32s(&m[k]);
    match schema {
        Schema::Droid | Schema::Droid100 => {
            let cv: Vec<f32> = g("steps/action_dict/cartesian_velocity");
            let gp: Vec<f32> = g("steps/action_dict/gripper_position").iter().map(|x| 1.0 - x).collect();
            (concat(t, &[(cv, 6), (gp, 1)]), concat(t, &[(g("steps/observation/cartesian_position"), 6), (g("steps/observation/gripper_position"), 1)]), "steps/language_instruction")
        }
        Schema::Bridge => (g("steps/action"), g("steps/observation/state"), "steps/language_instruction"),
        Schema::BridgeOxe => (
            concat(t, &[(g("steps/action/world_vector"), 3), (g("steps/action/rotation_delta"), 3), (g("steps/action/open_gripper"), 1)]),
            g("steps/observation/state"),
            "steps/observation/natural_language_instruction",
        ),
        Schema::Fractal => {
            let grip = rel2abs_gripper(&g("steps/action/gripper_closedness_action"));
            // The fixture's gripper closes once and stays closed: absolute "open" = 1 − commanded closedness.
            let commanded: Vec<f32> = g("steps/observation/gripper_closedness_commanded").iter().map(|c| 1.0 - c).collect();
            assert_eq!(grip, commanded);
            (
                concat(t, &[(g("steps/action/world_vector"), 3), (g("steps/action/rotation_delta"), 3), (grip, 1)]),
                concat(t, &[(g("steps/observation/base_pose_tool_reached"), 7), (g("steps/observation/gripper_closed"), 1)]),
                "steps/observation/natural_language_instruction",
            )
        }
    }
}

fn check_episode(schema: Schema, cfg: &FixtureConfig, k: u64, ep: &Episode) {
    let fields = cfg.episode("train", k);
    let m: BTreeMap<String, Feature> = fields.iter().map(|f| (f.key.clone(), f.value.clone())).collect();
    let t = m["steps/is_first"].len();
    assert_eq!((ep.episode_index, ep.len()), (k, t));
    let (action, state, instruction) = standard(schema, &m, t);
    assert_eq!(ep.action, action, "{schema:?} action");
    assert_eq!(ep.state, state, "{schema:?} state");
    assert_eq!(ep.task.iter().map(|s| s.as_bytes().to_vec()).collect::<Vec<_>>(), blobs(&m[instruction]));
    let mut consumed = vec![instruction.to_string()];
    for cam in &ep.cameras {
        let key = format!("steps/observation/{}", cam.name);
        assert_eq!(cam.frames.iter().map(|f| f.to_vec()).collect::<Vec<_>>(), blobs(&m[&key]), "{key}");
        consumed.push(key);
    }
    for mask in &ep.masks {
        let key = format!("steps/observation/{}_instance_mask", mask.name);
        assert_eq!(mask.frames.iter().map(|f| f.to_vec()).collect::<Vec<_>>(), blobs(&m[&key]), "{key}");
        consumed.push(key);
    }
    let cameras = fields.iter().filter(|f| matches!(f.decl, Decl::Image { .. }) && !f.key.ends_with("_instance_mask")).count();
    assert_eq!(ep.cameras.len(), cameras);
    // Every other field is an extra column with the same values.
    let rest: Vec<_> = fields.iter().filter(|f| !consumed.contains(&f.key)).collect();
    assert_eq!(ep.extra.len(), rest.len(), "{schema:?}: {:?}", ep.extra.iter().map(|f| &f.name).collect::<Vec<_>>());
    for f in rest {
        let per_step = f.key.starts_with("steps/");
        let name = column_name(&f.key, "steps", per_step);
        let x = ep.extra.iter().find(|e| e.name == name).unwrap_or_else(|| panic!("{schema:?}: no column {name}"));
        let want = match (&f.decl, &f.value.kind) {
            (Decl::Tensor { dtype: "bool", .. }, Some(Kind::Int64List(l))) => Values::Bool(l.value.iter().map(|&v| v != 0).collect()),
            (_, Some(Kind::Int64List(l))) => Values::I64(l.value.clone()),
            (_, Some(Kind::FloatList(l))) => Values::F32(l.value.clone()),
            (Decl::Image { .. }, _) => Values::Bytes(blobs(&f.value).into_iter().map(Into::into).collect()),
            (_, _) => Values::Str(blobs(&f.value).into_iter().map(|b| String::from_utf8(b).unwrap()).collect()),
        };
        assert_eq!(x.values, want, "{schema:?} {name}");
        if let Decl::Tensor { shape, .. } = &f.decl {
            assert_eq!(&x.shape, shape, "{name}");
        }
    }
}

#[test]
fn every_schema_round_trips() {
    for schema in Schema::ALL {
        let (src, out) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let cfg = fixture(schema);
        write_fixture(&cfg, src.path());
        let report = json(&ok(&["ingest", "--source", p(src.path()), "--out", p(out.path()), "--json"]));
        assert_eq!(report["episodes"], 3, "{schema:?}");
        assert_eq!(report["shards_written"], 2);
        let eps = episodes(out.path(), schema.dataset(), "train");
        assert_eq!(eps.len(), 3);
        let fps = match schema {
            Schema::Droid | Schema::Droid100 => 15.0,
            Schema::Bridge | Schema::BridgeOxe => 5.0,
            Schema::Fractal => 3.0,
        };
        for (k, ep) in eps.iter().enumerate() {
            assert_eq!(ep.fps, fps);
            check_episode(schema, &cfg, k as u64, ep);
        }
        let m = manifest(out.path());
        let d = &m["datasets"][schema.dataset()];
        assert_eq!(d["episodes"], 3);
        assert_eq!(d["masks"].as_array().unwrap().len(), if schema == Schema::Bridge { 3 } else { d["cameras"].as_array().unwrap().len() });
    }
}

#[test]
fn resize_reencodes_frames_and_masks() {
    let (src, out) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = fixture(Schema::BridgeOxe); // PNG frames
    write_fixture(&cfg, src.path());
    ok(&["ingest", "--source", p(src.path()), "--out", p(out.path()), "--resize", "16x20"]);
    for (k, ep) in episodes(out.path(), "bridge", "train").iter().enumerate() {
        let fields = cfg.episode("train", k as u64);
        let orig_mask = &fields.iter().find(|f| f.key == "steps/observation/image_instance_mask").unwrap().value;
        for f in &ep.cameras[0].frames {
            assert_eq!(spotlight_shards::image::dimensions(f).unwrap(), (20, 16));
        }
        for (small, big) in ep.masks[0].frames.iter().zip(blobs(orig_mask)) {
            let small = spotlight_shards::image::decode_mask(small).unwrap();
            let big = spotlight_shards::image::decode_mask(&big).unwrap();
            assert_eq!((small.width, small.height), (20, 16));
            let labels = |d: &[u8]| d.iter().copied().collect::<std::collections::BTreeSet<u8>>();
            assert!(labels(&small.data).is_subset(&labels(&big.data)), "nearest-neighbour masks keep labels");
        }
    }
}

#[test]
fn image_folder_becomes_single_frame_episodes() {
    let (src, out) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let folder = src.path().join("train2017");
    std::fs::create_dir(&folder).unwrap();
    let mut files = Vec::new();
    for i in 0..5u8 {
        let px = spotlight_shards::image::Pixels { width: 8, height: 6, channels: 3, data: vec![i * 40; 8 * 6 * 3] };
        let (name, bytes) = (format!("{i:012}.jpg"), spotlight_shards::image::encode_jpeg(&px, 90).unwrap());
        std::fs::write(folder.join(&name), &bytes).unwrap();
        files.push((name, bytes));
    }
    std::fs::write(folder.join("LICENSE.txt"), "not an image").unwrap();
    let report = json(&ok(&["ingest", "--source", p(&folder), "--out", p(out.path()), "--images-per-shard", "2", "--json"]));
    assert_eq!((report["episodes"].as_u64(), report["shards_written"].as_u64(), report["adapter"].as_str()), (Some(5), Some(3), Some("images")));
    let eps = episodes(out.path(), "train2017", "train");
    assert_eq!(eps.len(), 5);
    for (k, (ep, (name, bytes))) in eps.iter().zip(&files).enumerate() {
        assert_eq!(ep.episode_index, k as u64);
        assert_eq!((ep.len(), ep.state_dim, ep.fps), (1, 0, 1.0));
        assert_eq!(ep.action, vec![0.0; 7]);
        assert_eq!(ep.cameras[0].frames[0].as_ref(), bytes.as_slice());
        assert_eq!(ep.extra[0].values, Values::Str(vec![name.clone()]));
    }
    // One image format per shard column: a PNG among JPEGs is named in the error.
    let px = spotlight_shards::image::Pixels { width: 8, height: 6, channels: 3, data: vec![7; 8 * 6 * 3] };
    std::fs::write(folder.join("000000000001b.png"), spotlight_shards::image::encode_png(&px).unwrap()).unwrap();
    let err = fails(&["ingest", "--source", p(&folder), "--out", p(tempfile::tempdir().unwrap().path()), "--images-per-shard", "2"]);
    assert!(err.contains("train2017-train-00001-of-00003.parquet") && err.contains("image_format"), "{err}");
}

#[test]
fn job_array_workers_partition_shards_deterministically() {
    let (src, whole, parts) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = FixtureConfig { shards: 4, episodes: 5, ..fixture(Schema::Bridge) };
    write_fixture(&cfg, src.path());
    ok(&["ingest", "--source", p(src.path()), "--out", p(whole.path())]);
    ok(&["ingest", "--source", p(src.path()), "--out", p(parts.path()), "--worker-index", "0", "--num-workers", "2"]);
    // Worker 1 learns its position from Slurm's environment.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_spotlight"))
        .args(["ingest", "--source", p(src.path()), "--out", p(parts.path())])
        .env("SLURM_ARRAY_TASK_ID", "1")
        .env("SLURM_ARRAY_TASK_COUNT", "2")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let w0 = json(&std::fs::read_to_string(parts.path().join("manifest.worker-0-of-2.json")).unwrap());
    let w1 = json(&std::fs::read_to_string(parts.path().join("manifest.worker-1-of-2.json")).unwrap());
    let paths = |m: &serde_json::Value| -> Vec<String> { m["datasets"]["bridge_dataset"]["shards"].as_array().unwrap().iter().map(|s| s["path"].as_str().unwrap().rsplit('/').next().unwrap().to_string()).collect() };
    assert_eq!(paths(&w0), ["bridge_dataset-train-00000-of-00004.parquet", "bridge_dataset-train-00002-of-00004.parquet"]);
    assert_eq!(paths(&w1), ["bridge_dataset-train-00001-of-00004.parquet", "bridge_dataset-train-00003-of-00004.parquet"]);
    // The union of the workers' shards is byte-identical to a single run's.
    let shards = |root: &std::path::Path| tree(root).into_iter().filter(|(k, _)| k.ends_with(".parquet")).collect::<BTreeMap<_, _>>();
    assert_eq!(shards(parts.path()), shards(whole.path()));
}
