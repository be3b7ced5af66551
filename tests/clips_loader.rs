//! The clip loader on real shards: the Octo Bridge sample and `spotlight fixtures rlds` + `spotlight ingest`
//! fixtures (DROID 15 Hz, Bridge 5 Hz, Fractal 3 Hz, with ground-truth masks), through the library and the CLI.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use spotlight_shards::loader::{Batch, ClipLoader, CropMode, IMAGENET_MEAN, IMAGENET_STD, LoaderConfig, OutputKind, ResizeFilter};
use spotlight_shards::{Episode, Location, Manifest, ShardReader};

const BIN: &str = env!("CARGO_BIN_EXE_spotlight");
const OCTO: &str = "../shared/fixtures/octo_bridge_debug/bridge_dataset/1.0.0";

fn spotlight(args: &[&str]) -> std::process::Output {
    Command::new(BIN).args(args).current_dir(env!("CARGO_MANIFEST_DIR")).output().expect("run spotlight")
}

fn ok(args: &[&str]) -> String {
    let out = spotlight(args);
    assert!(out.status.success(), "spotlight {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// Shard roots built once per test binary: `octo`, `droid`, `bridge`, `fractal`.
fn roots() -> &'static BTreeMap<&'static str, PathBuf> {
    static ROOTS: OnceLock<(tempfile::TempDir, BTreeMap<&'static str, PathBuf>)> = OnceLock::new();
    &ROOTS
        .get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let mut roots = BTreeMap::new();
            let octo = dir.path().join("octo");
            ok(&["ingest", "--source", OCTO, "--out", octo.to_str().unwrap()]);
            roots.insert("octo", octo);
            for schema in ["droid", "bridge", "fractal"] {
                let rlds = dir.path().join(format!("rlds_{schema}"));
                let root = dir.path().join(schema);
                let (r, o) = (rlds.to_str().unwrap(), root.to_str().unwrap());
                ok(&["fixtures", "rlds", "--schema", schema, "--out", r, "--episodes", "6", "--steps-min", "12",
                     "--steps-max", "20", "--shards", "2", "--size", "48x64", "--seed", "3"]);
                ok(&["ingest", "--source", r, "--out", o]);
                roots.insert(schema, root);
            }
            (dir, roots)
        })
        .1
}

fn loc(p: &Path) -> Location {
    Location::parse(p.to_str().unwrap()).unwrap()
}

/// Every episode of a root by (dataset, episode_index), read with the shard reader.
fn episodes(root: &Path) -> BTreeMap<(String, u64), Episode> {
    let l = loc(root);
    let m = Manifest::read(&l, "manifest.json").unwrap();
    let mut out = BTreeMap::new();
    for (_, s) in m.shards() {
        for e in ShardReader::open(&l, &s.path).unwrap().read_all_episodes().unwrap() {
            out.insert((e.dataset.clone(), e.episode_index), e);
        }
    }
    out
}

fn take(l: &mut ClipLoader, n: usize) -> Vec<Batch> {
    (0..n).map(|_| l.next().unwrap().unwrap()).collect()
}

#[test]
fn octo_sample_clips_are_the_source_frames_after_the_same_resize() {
    let root = &roots()["octo"];
    let cfg = LoaderConfig {
        clip_len: 4,
        resolution: 64,
        resize_short_side: Some(80),
        crop: CropMode::Center,
        filter: ResizeFilter::Bilinear,
        output: OutputKind::Both,
        batch_size: 8,
        seed: 5,
        ..Default::default()
    };
    let mut l = ClipLoader::new(cfg, &[loc(root)], None).unwrap();
    assert_eq!(l.datasets()[0].name, "bridge_dataset");
    assert_eq!(l.datasets()[0].episodes, 25);
    let eps = episodes(root);
    let mut resizer = spotlight_shards::image::Resizer::new();
    let (mut worst, mut sum_abs, mut n) = (0u8, 0u64, 0u64);
    for batch in take(&mut l, 2) {
        let (u8s, f32s) = (batch.frames_u8.as_ref().unwrap(), batch.frames_f32.as_ref().unwrap());
        let plane = batch.plane();
        for (i, m) in batch.meta.iter().enumerate() {
            let ep = &eps[&(m.dataset.clone(), m.episode_index)];
            assert_eq!(m.camera, "image_0");
            let f0 = m.frame_indices[0];
            assert_eq!(m.frame_indices, vec![f0, f0 + 1, f0 + 2, f0 + 3], "consecutive at stride 1 (5 Hz native)");
            assert!(f0 as usize + 4 <= ep.len());
            assert_eq!(m.instruction, ep.task[f0 as usize]);
            let cam = ep.cameras.iter().find(|c| c.name == "image_0").unwrap();
            for (t, &f) in m.frame_indices.iter().enumerate() {
                let f = f as usize;
                assert_eq!(m.actions[t * 7..(t + 1) * 7], ep.action[f * 7..(f + 1) * 7]);
                assert_eq!(m.states[t * 7..(t + 1) * 7], ep.state[f * 7..(f + 1) * 7]);
                // Reference: decode the source JPEG, resize the whole frame to 80 × 80, cut the centre 64 × 64.
                let px = spotlight_shards::image::decode_rgb(&cam.frames[f]).unwrap();
                assert_eq!((px.width, px.height), (64, 64));
                let full = resizer.resize(&px, 80, 80, spotlight_shards::image::Filter::Bilinear).unwrap();
                let at = (i * 4 + t) * 3 * plane;
                for y in 0..64 {
                    for x in 0..64 {
                        for c in 0..3 {
                            let want = full.data[((y + 8) * 80 + x + 8) * 3 + c];
                            let got = u8s[at + c * plane + y * 64 + x];
                            worst = worst.max(want.abs_diff(got));
                            sum_abs += want.abs_diff(got) as u64;
                            n += 1;
                            let norm = (got as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
                            assert!((f32s[at + c * plane + y * 64 + x] - norm).abs() < 1e-6);
                        }
                    }
                }
            }
        }
    }
    // Tolerance: same decoder and filter; fast_image_resize rounds its fixed-point intermediate rows, which
    // differ between the fused crop-resize and the full-frame resize: at most 2 levels, mean well under 0.1.
    let mean = sum_abs as f64 / n as f64;
    eprintln!("max |loader − reference| = {worst}, mean {mean:.4}");
    assert!(worst <= 2 && mean < 0.1, "max |loader − reference| = {worst}, mean {mean}");
}

#[test]
fn strides_follow_the_target_fps_and_slow_datasets_say_so() {
    let r = roots();
    let cfg = LoaderConfig { clip_len: 3, fps: Some(5.0), output: OutputKind::U8, resolution: 32, batch_size: 16, ..Default::default() };
    let all = [loc(&r["droid"]), loc(&r["fractal"])];
    let mut l = ClipLoader::new(cfg, &all, None).unwrap();
    let plans: BTreeMap<String, _> = l.datasets().iter().map(|p| (p.name.clone(), p.clone())).collect();
    assert_eq!((plans["droid_101"].stride, plans["droid_101"].fps), (3, 5.0));
    assert_eq!((plans["fractal20220817_data"].stride, plans["fractal20220817_data"].fps), (1, 3.0));
    assert!(plans["fractal20220817_data"].note.as_deref().unwrap().contains("below the target"));
    let droid = episodes(&r["droid"]);
    let mut seen = BTreeSet::new();
    for m in take(&mut l, 3).iter().flat_map(|b| b.meta.clone()) {
        let s = if m.dataset == "droid_101" { 3 } else { 1 };
        let f0 = m.frame_indices[0];
        assert_eq!(m.frame_indices, vec![f0, f0 + s, f0 + 2 * s]);
        if m.dataset == "droid_101" {
            // The action of each sampled step is that step's standardized action.
            let ep = &droid[&(m.dataset.clone(), m.episode_index)];
            assert_eq!(m.actions[7..14], ep.action[(f0 as usize + 3) * 7..(f0 as usize + 4) * 7]);
        }
        seen.insert(m.dataset);
    }
    assert_eq!(seen.len(), 2);
}

#[test]
fn masks_come_from_the_source_and_flip_with_the_frames() {
    let r = &roots()["droid"];
    let cfg = |hflip_prob| LoaderConfig {
        clip_len: 2, resolution: 32, with_masks: true, output: OutputKind::U8, batch_size: 6, hflip_prob, seed: 9,
        cameras: [("droid_101".to_string(), vec!["exterior_image_1_left".to_string()])].into(),
        ..Default::default()
    };
    let plain = take(&mut ClipLoader::new(cfg(0.0), &[loc(r)], None).unwrap(), 1).remove(0);
    let flipped = take(&mut ClipLoader::new(cfg(1.0), &[loc(r)], None).unwrap(), 1).remove(0);
    let eps = episodes(r);
    let (w, plane) = (plain.w, plain.plane());
    let (pm, fm) = (plain.masks.as_ref().unwrap(), flipped.masks.as_ref().unwrap());
    let (pf, ff) = (plain.frames_u8.as_ref().unwrap(), flipped.frames_u8.as_ref().unwrap());
    let mut objects = 0;
    for (i, m) in plain.meta.iter().enumerate() {
        assert_eq!(flipped.meta[i].frame_indices, m.frame_indices, "flipping draws nothing else differently");
        assert!(flipped.meta[i].flipped && !m.flipped);
        let ep = &eps[&(m.dataset.clone(), m.episode_index)];
        let src = ep.masks.iter().find(|c| c.name == "exterior_image_1_left").unwrap();
        for (t, &f) in m.frame_indices.iter().enumerate() {
            let ids: BTreeSet<u8> = spotlight_shards::image::decode_mask(&src.frames[f as usize]).unwrap().data.into_iter().collect();
            let k = i * 2 + t;
            let mask = &pm[k * plane..(k + 1) * plane];
            assert!(mask.iter().all(|v| ids.contains(v)), "nearest neighbour only yields source ids");
            objects += mask.iter().collect::<BTreeSet<_>>().len();
            for y in 0..w {
                for x in 0..w {
                    assert_eq!(fm[k * plane + y * w + x], mask[y * w + (w - 1 - x)]);
                    for c in 0..3 {
                        assert_eq!(ff[(k * 3 + c) * plane + y * w + x], pf[(k * 3 + c) * plane + y * w + (w - 1 - x)]);
                    }
                }
            }
        }
    }
    assert!(objects > 12, "masks hold objects, not only background ({objects} ids over 12 frames)");
}

#[test]
fn identical_batches_across_thread_counts_and_exact_resume() {
    let r = roots();
    let all = [loc(&r["droid"]), loc(&r["bridge"]), loc(&r["fractal"])];
    let cfg = |threads| LoaderConfig {
        clip_len: 3, fps: Some(5.0), resolution: 24, resize_short_side: Some(28), crop: CropMode::Random, hflip_prob: 0.5,
        output: OutputKind::Both, with_masks: true, batch_size: 6, shuffle_buffer: 3, threads, seed: 17,
        ..Default::default()
    };
    let one = take(&mut ClipLoader::new(cfg(1), &all, None).unwrap(), 4);
    assert_eq!(take(&mut ClipLoader::new(cfg(2), &all, None).unwrap(), 4), one);
    assert_eq!(take(&mut ClipLoader::new(cfg(4), &all, None).unwrap(), 4), one);
    let mut l = ClipLoader::new(cfg(2), &all, None).unwrap();
    let head = take(&mut l, 2);
    let saved = serde_json::to_vec(&l.state()).unwrap();
    drop(l);
    let state = serde_json::from_slice(&saved).unwrap();
    let tail = take(&mut ClipLoader::restore(cfg(3), &all, None, state).unwrap(), 2);
    assert_eq!([head, tail].concat(), one);
}

#[test]
fn ranks_see_disjoint_episodes_that_cover_the_split() {
    let r = &roots()["bridge"];
    let mut union = Vec::new();
    let mut per_rank = Vec::new();
    for rank in 0..2 {
        let cfg = LoaderConfig { rank, world_size: 2, shuffle_buffer: 1, batch_size: 3, clip_len: 2, resolution: 16, output: OutputKind::U8, ..Default::default() };
        let mut l = ClipLoader::new(cfg, &[loc(r)], None).unwrap();
        assert_eq!(l.datasets()[0].episodes, 3);
        // With a buffer of 1, the first 3 clips are the rank's 3 episodes, each once.
        let eps: BTreeSet<u64> = take(&mut l, 1)[0].meta.iter().map(|m| m.episode_index).collect();
        assert_eq!(eps.len(), 3);
        union.extend(eps.iter().copied());
        per_rank.push(eps);
    }
    assert!(per_rank[0].is_disjoint(&per_rank[1]));
    union.sort();
    assert_eq!(union, (0..6).collect::<Vec<u64>>());
}

/// Frequencies of `clips sample --json` per dataset.
fn sample_counts(args: &[&str]) -> BTreeMap<String, f64> {
    let out = ok(&[&["clips", "sample", "--json"], args].concat());
    let mut counts = BTreeMap::new();
    let lines: Vec<&str> = out.lines().collect();
    for line in &lines {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        *counts.entry(v["dataset"].as_str().unwrap().to_string()).or_insert(0.0) += 1.0;
    }
    counts.values_mut().for_each(|c| *c /= lines.len() as f64);
    counts
}

#[test]
fn proportions_follow_plain_and_balance_mixtures() {
    let r = roots();
    let dir = tempfile::tempdir().unwrap();
    let frames: BTreeMap<String, f64> = ["droid", "bridge", "fractal"].iter()
        .flat_map(|s| Manifest::read(&loc(&r[s]), "manifest.json").unwrap().datasets.into_iter().map(|(n, d)| (n, d.frames as f64)))
        .collect();
    let weights = [("droid_101", 1.0), ("bridge_dataset", 1.0), ("fractal20220817_data", 2.0)];
    for mode in ["plain", "balance"] {
        let path = dir.path().join(format!("{mode}.toml"));
        let mut text = format!("mode = \"{mode}\"\n");
        for (name, w) in weights {
            text += &format!("[datasets.{name}]\nweight = {w}\n");
        }
        std::fs::write(&path, text).unwrap();
        let mass = |n: &str, w: f64| if mode == "plain" { w } else { w * frames[n] };
        let total: f64 = weights.iter().map(|(n, w)| mass(n, *w)).sum();
        let got = sample_counts(&[
            "--shards", r["droid"].to_str().unwrap(), r["bridge"].to_str().unwrap(), r["fractal"].to_str().unwrap(),
            "--mixture", path.to_str().unwrap(), "--clips", "4000", "--clip-len", "2", "--seed", "3",
        ]);
        for (name, w) in weights {
            let want = mass(name, w) / total;
            // 4000 draws: sd = sqrt(p(1-p)/n) ≤ 0.0079; the bound 0.04 is 5 sd.
            assert!((got[name] - want).abs() < 0.04, "{mode}: p({name}) = {} vs {want}", got[name]);
        }
    }
    // Without a mixture: manifest weights (all 1.0) in plain mode → equal shares.
    let got = sample_counts(&["--shards", r["droid"].to_str().unwrap(), r["fractal"].to_str().unwrap(), "--clips", "4000", "--clip-len", "2"]);
    assert!((got["droid_101"] - 0.5).abs() < 0.04, "{got:?}");
}

#[test]
fn sample_is_deterministic_and_prints_what_the_loader_loads() {
    let r = &roots()["droid"];
    let args = ["clips", "sample", "--shards", r.to_str().unwrap(), "--clips", "12", "--clip-len", "3", "--fps", "5", "--seed", "4", "--json"];
    let a = ok(&args);
    assert_eq!(a, ok(&[&args[..], &["--threads", "1"]].concat()));
    let cfg = LoaderConfig { clip_len: 3, fps: Some(5.0), seed: 4, batch_size: 12, resolution: 16, output: OutputKind::U8, ..Default::default() };
    let batch = take(&mut ClipLoader::new(cfg, &[loc(r)], None).unwrap(), 1).remove(0);
    for (line, m) in a.lines().zip(&batch.meta) {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v["episode_index"], m.episode_index);
        assert_eq!(v["camera"], m.camera.as_str());
        assert_eq!(v["frame_indices"], serde_json::json!(m.frame_indices));
    }
}

/// A copy of the bridge fixture root that a test may damage.
fn damaged_copy() -> (tempfile::TempDir, PathBuf, String) {
    let dir = tempfile::tempdir().unwrap();
    let src = &roots()["bridge"];
    let m = Manifest::read(&loc(src), "manifest.json").unwrap();
    for (_, s) in m.shards() {
        let to = dir.path().join(&s.path);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(src.join(&s.path), to).unwrap();
    }
    std::fs::copy(src.join("manifest.json"), dir.path().join("manifest.json")).unwrap();
    let first = m.shards().next().unwrap().1.path.clone();
    let root = dir.path().to_path_buf();
    (dir, root, first)
}

fn first_error(root: &Path) -> String {
    let cfg = LoaderConfig { clip_len: 2, batch_size: 12, shuffle_buffer: 1, resolution: 16, output: OutputKind::U8, ..Default::default() };
    let mut l = ClipLoader::new(cfg, &[loc(root)], None).unwrap();
    l.find_map(|r| r.err()).unwrap().to_string()
}

#[test]
fn bad_inputs_are_clear_errors() {
    // A shard listed in the manifest is gone.
    let (_d, root, shard) = damaged_copy();
    std::fs::remove_file(root.join(&shard)).unwrap();
    let e = first_error(&root);
    assert!(e.contains(&shard), "names the missing file: {e}");

    // A corrupt row group: the first page of `episode_index` (zstd) overwritten.
    let (_d, root, shard) = damaged_copy();
    let reader = ShardReader::open(&loc(&root), &shard).unwrap();
    let schema = reader.schema();
    let col = schema.index_of("episode_index").unwrap();
    let offset = reader.parquet_metadata().row_group(0).column(col).data_page_offset() as u64;
    let path = root.join(&shard);
    let mut bytes = std::fs::read(&path).unwrap();
    for b in &mut bytes[offset as usize + 2..offset as usize + 40] {
        *b = 0xA5;
    }
    std::fs::write(&path, bytes).unwrap();
    let e = first_error(&root);
    assert!(e.contains(&shard), "names the corrupt file: {e}");

    // A mixture naming a dataset the roots do not hold.
    let dir = tempfile::tempdir().unwrap();
    let mix = dir.path().join("m.toml");
    std::fs::write(&mix, "[datasets.kuka]\nweight = 1.0\n").unwrap();
    let out = spotlight(&["clips", "sample", "--shards", roots()["bridge"].to_str().unwrap(), "--mixture", mix.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("kuka") && err.contains("bridge_dataset"), "{err}");

    // A root without a manifest.
    let out = spotlight(&["clips", "sample", "--shards", dir.path().to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("manifest.json"), "{err}");

    // A camera the dataset does not have.
    let out = spotlight(&["clips", "sample", "--shards", roots()["bridge"].to_str().unwrap(), "--camera", "bridge_dataset=wrist"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("no camera `wrist`"), "{err}");
}

#[test]
fn dump_writes_strips_with_mask_rows() {
    let r = &roots()["droid"];
    let dir = tempfile::tempdir().unwrap();
    let out = ok(&["clips", "dump", "--shards", r.to_str().unwrap(), "--out", dir.path().to_str().unwrap(), "--clips", "2",
                   "--clip-len", "3", "--resolution", "32", "--masks", "--gif"]);
    assert_eq!(out.lines().count(), 2);
    let names: BTreeSet<String> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert_eq!(names, ["clip-000000.png", "clip-000000.gif", "clip-000001.png", "clip-000001.gif"].map(String::from).into());
    let strip = spotlight_shards::image::decode_rgb(&std::fs::read(dir.path().join("clip-000000.png")).unwrap()).unwrap();
    assert_eq!((strip.width, strip.height), (3 * 32, 2 * 32), "T frames wide, frames + overlay rows");
}
