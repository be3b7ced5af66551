//! Loader tests on in-memory shards (no files): every frame is a flat-colour PNG whose colour encodes
//! (episode, frame, camera), so a decoded pixel tells exactly which row it came from.

use std::collections::{BTreeMap, HashMap};
use std::ops::Range;
use std::sync::Arc;

use arrow::array::{ArrayRef, FixedSizeListArray, Float32Array, Int64Array, LargeBinaryArray, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field};

use super::*;
use super::sampler::{DrawRules, Sampler};
use crate::loader::rows::{image_column, mask_column};

/// Rows of whole shards held in memory; `read_rows` slices and projects like the Parquet reader.
struct MemRows(HashMap<String, RecordBatch>);

impl RowSource for MemRows {
    fn read_rows(&self, url: &str, rows: Range<usize>, columns: &[String]) -> Result<RecordBatch> {
        let b = self.0.get(url).ok_or_else(|| LoaderError::Plan(format!("{url}: not found")))?;
        let idx: Vec<usize> = columns.iter().filter_map(|c| b.schema().index_of(c).ok()).collect();
        let end = rows.end.min(b.num_rows());
        Ok(b.project(&idx).unwrap().slice(rows.start, end.saturating_sub(rows.start)))
    }
}

/// Colour of a frame: R = 10·episode, G = 10·frame, B = 100 + camera.
fn colour(episode: u64, frame: u64, camera: usize) -> [u8; 3] {
    [(10 * episode % 256) as u8, (10 * frame % 256) as u8, 100 + camera as u8]
}

fn png(w: u32, h: u32, px: impl Fn(u32, u32) -> Vec<u8>, gray: bool) -> bytes::Bytes {
    let data: Vec<u8> = (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).flat_map(|(x, y)| px(x, y)).collect();
    let mut out = std::io::Cursor::new(Vec::new());
    let fmt = if gray { image::ExtendedColorType::L8 } else { image::ExtendedColorType::Rgb8 };
    image::write_buffer_with_format(&mut out, &data, w, h, fmt, image::ImageFormat::Png).unwrap();
    bytes::Bytes::from(out.into_inner())
}

/// One shard: episodes `first..first+lens.len()` with the given lengths, cameras image_0/image_1, masks on
/// image_0 (left half 1, right half 2).
fn shard(name: &str, first: u64, lens: &[usize]) -> RecordBatch {
    let (mut ep, mut fr, mut task, mut act, mut st) = (vec![], vec![], vec![], vec![], vec![]);
    let (mut im0, mut im1, mut m0) = (vec![], vec![], vec![]);
    for (k, &len) in lens.iter().enumerate() {
        let e = first + k as u64;
        for f in 0..len as u64 {
            ep.push(e as i64);
            fr.push(f as i64);
            task.push(format!("{name} task {e}"));
            act.extend((0..7).map(|j| (e * 100 + f) as f32 + j as f32 / 10.0));
            st.extend((0..7).map(|j| -((e * 100 + f) as f32) - j as f32));
            im0.push(png(40, 32, |_, _| colour(e, f, 0).to_vec(), false));
            im1.push(png(40, 32, |_, _| colour(e, f, 1).to_vec(), false));
            m0.push(png(40, 32, |x, _| vec![if x < 20 { 1 } else { 2 }], true));
        }
    }
    let list = |v: Vec<f32>| -> ArrayRef {
        let field = Arc::new(Field::new("item", DataType::Float32, false));
        Arc::new(FixedSizeListArray::try_new(field, 7, Arc::new(Float32Array::from(v)), None).unwrap())
    };
    let bin = |v: Vec<bytes::Bytes>| -> ArrayRef {
        Arc::new(LargeBinaryArray::from_iter_values(v.iter().map(|b| b.as_ref())))
    };
    RecordBatch::try_from_iter(vec![
        ("episode_index", Arc::new(Int64Array::from(ep)) as ArrayRef),
        ("frame_index", Arc::new(Int64Array::from(fr)) as ArrayRef),
        ("task", Arc::new(StringArray::from(task)) as ArrayRef),
        ("action", list(act)),
        ("observation.state", list(st)),
        (image_column("image_0").as_str(), bin(im0)),
        (image_column("image_1").as_str(), bin(im1)),
        (mask_column("image_0").as_str(), bin(m0)),
    ])
    .unwrap()
}

struct Fixture {
    sources: Vec<DatasetSource>,
    rows: Arc<MemRows>,
}

/// Dataset `a` (15 fps, 2 shards × [12, 9, 20] frames) and `b` (5 fps, 1 shard × [6; 4]).
fn fixture() -> Fixture {
    let mut rows = HashMap::new();
    let mut sources = Vec::new();
    for (name, fps, shards, lens) in [("a", 15.0, 2, vec![12, 9, 20]), ("b", 5.0, 1, vec![6; 4])] {
        let mut entries = Vec::new();
        for s in 0..shards {
            let url = format!("mem://{name}/{s}.parquet");
            let first = (s * lens.len()) as u64;
            rows.insert(url.clone(), shard(name, first, &lens));
            entries.push(ShardEpisodes { url, episode_indices: (first..first + lens.len() as u64).collect(), episode_frames: lens.clone() });
        }
        sources.push(DatasetSource {
            name: name.into(),
            fps,
            cameras: vec!["image_0".into(), "image_1".into()],
            masks: vec!["image_0".into()],
            state_dim: 7,
            shards: entries,
        });
    }
    Fixture { sources, rows: Arc::new(MemRows(rows)) }
}

fn equal_weights() -> Weights {
    Weights { weights: [("a".into(), 1.0), ("b".into(), 1.0)].into(), origin: "test".into() }
}

fn config() -> LoaderConfig {
    LoaderConfig {
        clip_len: 3,
        fps: Some(5.0),
        resolution: 16,
        resize_short_side: Some(20),
        crop: CropMode::Random,
        hflip_prob: 0.5,
        output: OutputKind::Both,
        batch_size: 5,
        shuffle_buffer: 2,
        seed: 42,
        cameras: [("a".to_string(), vec!["image_0".to_string(), "image_1".to_string()])].into(),
        ..Default::default()
    }
}

fn loader(cfg: LoaderConfig, state: Option<LoaderState>) -> Result<ClipLoader> {
    let f = fixture();
    ClipLoader::from_sources(cfg, f.sources, &equal_weights(), f.rows, state)
}

fn take(l: &mut ClipLoader, n: usize) -> Vec<Batch> {
    (0..n).map(|_| l.next().unwrap().unwrap()).collect()
}

#[test]
fn frames_are_the_right_rows_at_the_right_stride() {
    let mut l = loader(config(), None).unwrap();
    let plans = l.datasets().to_vec();
    assert_eq!((plans[0].name.as_str(), plans[0].stride, plans[0].fps), ("a", 3, 5.0));
    assert_eq!((plans[1].name.as_str(), plans[1].stride), ("b", 1));
    for batch in take(&mut l, 8) {
        let (u8s, f32s) = (batch.frames_u8.as_ref().unwrap(), batch.frames_f32.as_ref().unwrap());
        let plane = batch.plane();
        for (i, m) in batch.meta.iter().enumerate() {
            let stride = if m.dataset == "a" { 3 } else { 1 };
            assert_eq!(m.stride, stride);
            let f0 = m.frame_indices[0];
            assert_eq!(m.frame_indices, (0..3).map(|k| f0 + k * stride as u64).collect::<Vec<_>>());
            let cam = if m.camera == "image_0" { 0 } else { 1 };
            assert_eq!(m.instruction, format!("{} task {}", m.dataset, m.episode_index));
            for (t, &f) in m.frame_indices.iter().enumerate() {
                // Flat colours survive resize exactly: every pixel of every plane is the source colour.
                let want = colour(m.episode_index, f, cam);
                let at = ((i * 3 + t) * 3) * plane;
                for c in 0..3 {
                    let p = &u8s[at + c * plane..at + (c + 1) * plane];
                    assert!(p.iter().all(|&v| v == want[c]), "clip {i} frame {t} channel {c}: {:?} vs {want:?}", &p[..4]);
                    let norm = (want[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
                    assert!((f32s[at + c * plane] - norm).abs() < 1e-6);
                }
                let a = (m.episode_index * 100 + f) as f32;
                assert_eq!(m.actions[t * 7..t * 7 + 2], [a, a + 0.1]);
                assert_eq!(m.states[t * 7], -a);
            }
        }
    }
}

#[test]
fn identical_batches_with_1_2_and_4_threads() {
    let run = |threads| take(&mut loader(LoaderConfig { threads, ..config() }, None).unwrap(), 6);
    let one = run(1);
    assert_eq!(run(2), one);
    assert_eq!(run(4), one);
    // Not trivially equal: the stream mixes datasets, cameras and flips.
    let metas: Vec<&ClipMeta> = one.iter().flat_map(|b| &b.meta).collect();
    assert!(metas.iter().any(|m| m.flipped) && metas.iter().any(|m| !m.flipped));
    assert!(metas.iter().any(|m| m.dataset == "a") && metas.iter().any(|m| m.dataset == "b"));
}

#[test]
fn restore_continues_exactly() {
    let whole = take(&mut loader(config(), None).unwrap(), 7);
    let mut first = loader(config(), None).unwrap();
    let head = take(&mut first, 3);
    let json = serde_json::to_string(&first.state()).unwrap();
    drop(first);
    let state: LoaderState = serde_json::from_str(&json).unwrap();
    assert_eq!(state.clips, 15);
    // Threads and prefetch do not belong to the stream: restoring with others is fine.
    let cfg = LoaderConfig { threads: 3, prefetch: 0, ..config() };
    let tail = take(&mut loader(cfg, Some(state.clone())).unwrap(), 4);
    assert_eq!([head, tail].concat(), whole);
    // Another seed is another stream: refused with a reason.
    let err = loader(LoaderConfig { seed: 7, ..config() }, Some(state)).err().unwrap().to_string();
    assert!(err.contains("fingerprint"), "{err}");
}

#[test]
fn ranks_are_disjoint_and_cover_every_episode() {
    let cfg = |rank| LoaderConfig { rank, world_size: 3, shuffle_buffer: 1, batch_size: 20, ..config() };
    let weights = Weights { weights: [("a".into(), 1.0)].into(), origin: "test".into() };
    let mut seen = Vec::new();
    for rank in 0..3 {
        let f = fixture();
        let mut l = ClipLoader::from_sources(cfg(rank), f.sources, &weights, f.rows, None).unwrap();
        let eps: std::collections::BTreeSet<u64> = take(&mut l, 1)[0].meta.iter().map(|m| m.episode_index).collect();
        seen.push(eps);
    }
    for i in 0..3 {
        for j in i + 1..3 {
            assert!(seen[i].is_disjoint(&seen[j]), "ranks {i} and {j} share {:?}", seen[i].intersection(&seen[j]));
        }
    }
    let union: Vec<u64> = seen.iter().flatten().copied().collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    // Dataset `a` has 6 episodes (two shards of 3); at stride 3 a 3-frame clip spans 7 frames, so all qualify.
    assert_eq!(union, vec![0, 1, 2, 3, 4, 5]);
}

#[test]
fn masks_are_nearest_resized_and_flip_with_the_frames() {
    let cfg = LoaderConfig { with_masks: true, cameras: BTreeMap::new(), crop: CropMode::Center, ..config() };
    let batch = take(&mut loader(cfg, None).unwrap(), 2).remove(1);
    let masks = batch.masks.as_ref().unwrap();
    let r = batch.w;
    for (i, m) in batch.meta.iter().enumerate() {
        for t in 0..batch.t {
            let row = &masks[(i * batch.t + t) * r * r..][..r];
            let (left, right) = if m.flipped { (2, 1) } else { (1, 2) };
            assert_eq!(row[0], left);
            assert_eq!(row[r - 1], right);
            // Only the instance ids 1 and 2 appear (nearest never blends).
            assert!(masks[(i * batch.t + t) * r * r..][..r * r].iter().all(|&v| v == 1 || v == 2));
        }
    }
}

#[test]
fn output_none_gives_the_same_clips_and_masks_without_pixels() {
    let cfg = LoaderConfig { with_masks: true, cameras: BTreeMap::new(), crop: CropMode::Center, ..config() };
    let full = take(&mut loader(cfg.clone(), None).unwrap(), 3);
    let bare = take(&mut loader(LoaderConfig { output: OutputKind::None, ..cfg }, None).unwrap(), 3);
    for (f, b) in full.iter().zip(&bare) {
        assert!(b.frames_u8.is_none() && b.frames_f32.is_none());
        assert_eq!(f.masks, b.masks);
        let key = |m: &ClipMeta| (m.clip_id, m.dataset.clone(), m.episode_index, m.camera.clone(), m.frame_indices.clone(), m.flipped);
        assert_eq!(f.meta.iter().map(key).collect::<Vec<_>>(), b.meta.iter().map(key).collect::<Vec<_>>());
    }
}

#[test]
fn dataset_frequencies_follow_the_weights() {
    // Weights 1 : 2 (the mixture's modes are resolved by `Mixture::probabilities`; see tests/clips_*.rs).
    let cfg = LoaderConfig { clip_len: 2, fps: None, ..config() };
    let w = Weights { weights: [("a".into(), 1.0), ("b".into(), 2.0)].into(), origin: "test".into() };
    let p = plan::make_plan(&cfg, fixture().sources, &w).unwrap();
    assert!((p.probabilities[0] - 1.0 / 3.0).abs() < 1e-12);
    let rules = DrawRules { seed: 1, rank: 0, clip_len: 2, shuffle_buffer: 2, drop_first: 0, drop_last: 0, random_crop: false, hflip_prob: 0.0 };
    let mut s = Sampler::new(rules, &p.probabilities);
    let mut st = s.initial_state(&p.datasets, String::new());
    let n = 20_000;
    let got = (0..n).filter(|_| s.next_clip(&p.datasets, &mut st).dataset == 0).count() as f64 / n as f64;
    // sd = sqrt(p(1-p)/n) = 0.0033; the bound 0.017 is 5 sd.
    assert!((got - 1.0 / 3.0).abs() < 0.017, "p(a) = {got}");
}

#[test]
fn step_drops_keep_clips_inside_the_window() {
    let cfg = LoaderConfig { drop_first_steps: 2, drop_last_steps: 3, fps: None, clip_len: 1, batch_size: 40, ..config() };
    let f = fixture();
    let lens: HashMap<(String, u64), u64> = f.sources.iter()
        .flat_map(|s| s.shards.iter().flat_map(move |sh| sh.episode_frames.iter().enumerate()
            .map(move |(k, &n)| ((s.name.clone(), sh.episode_indices[k]), n as u64))))
        .collect();
    for m in &take(&mut loader(cfg, None).unwrap(), 2)[1].meta {
        let len = lens[&(m.dataset.clone(), m.episode_index)];
        assert!(m.frame_indices[0] >= 2 && *m.frame_indices.last().unwrap() < len - 3, "{m:?} len {len}");
    }
}

#[test]
fn bad_inputs_are_clear_errors() {
    let err = |cfg: LoaderConfig, w: Weights| {
        let f = fixture();
        ClipLoader::from_sources(cfg, f.sources, &w, f.rows, None).err().unwrap().to_string()
    };
    let w = Weights { weights: [("a".into(), 1.0), ("droid".into(), 1.0)].into(), origin: "mixture x.toml".into() };
    let e = err(config(), w);
    assert!(e.contains("mixture x.toml") && e.contains("`droid`") && e.contains("a, b"), "{e}");
    let e = err(LoaderConfig { cameras: [("b".into(), vec!["wrist".into()])].into(), ..config() }, equal_weights());
    assert!(e.contains("no camera `wrist`") && e.contains("image_0, image_1"), "{e}");
    let e = err(LoaderConfig { with_masks: true, ..config() }, equal_weights());
    assert!(e.contains("no masks for camera `image_1`"), "{e}");
    let e = err(LoaderConfig { clip_len: 30, ..config() }, equal_weights());
    assert!(e.contains("no episodes") && e.contains("`a`"), "{e}");
    let e = err(LoaderConfig { batch_size: 0, ..config() }, equal_weights());
    assert!(e.contains("batch_size"), "{e}");
}

#[test]
fn corrupt_frames_and_misplaced_rows_name_the_row() {
    let mut f = fixture();
    // Corrupt one frame: row 13 of a/0 = episode 1, frame 1 on image_0 (and image_1).
    let url = "mem://a/0.parquet".to_string();
    let b = f.rows.0[&url].clone();
    let mut cols: Vec<ArrayRef> = b.columns().to_vec();
    for col in &mut cols[5..7] {
        let mut vals: Vec<Vec<u8>> = (0..b.num_rows()).map(|r| col.as_any().downcast_ref::<LargeBinaryArray>().unwrap().value(r).to_vec()).collect();
        vals[13] = b"\xFF\xD8\xFF\xE0 truncated".to_vec();
        *col = Arc::new(LargeBinaryArray::from_iter_values(vals.iter()));
    }
    let mut rows = f.rows.0.clone();
    rows.insert(url.clone(), RecordBatch::try_new(b.schema(), cols).unwrap());
    let w = Weights { weights: [("a".into(), 1.0)].into(), origin: "t".into() };
    let cfg = LoaderConfig { fps: None, clip_len: 9, shuffle_buffer: 1, batch_size: 6, ..config() };
    let mut l = ClipLoader::from_sources(cfg.clone(), f.sources.clone(), &w, Arc::new(MemRows(rows)), None).unwrap();
    let mut saw = None;
    for r in l.by_ref() {
        if let Err(e) = r {
            saw = Some(e.to_string());
            break;
        }
    }
    let e = saw.unwrap();
    assert!(e.contains("mem://a/0.parquet") && e.contains("row 13") && e.contains("episode 1, frame 1"), "{e}");
    assert!(l.next().is_none(), "the stream ends after an error");
    // A manifest that puts episodes at the wrong rows is caught by the episode/frame check.
    f.sources[0].shards[0].episode_frames = vec![9, 12, 20];
    let mut l = ClipLoader::from_sources(cfg, f.sources, &w, f.rows, None).unwrap();
    let e = l.find_map(|r| r.err()).unwrap().to_string();
    assert!(e.contains("but the manifest puts episode"), "{e}");
}

#[test]
fn the_stream_alone_draws_the_clips_the_loader_delivers() {
    let f = fixture();
    let mut stream = ClipStream::from_sources(&config(), f.sources, &equal_weights(), None).unwrap();
    let drawn: Vec<SampledClip> = (0..15).map(|_| stream.next_clip()).collect();
    let got: Vec<SampledClip> = take(&mut loader(config(), None).unwrap(), 3)
        .into_iter()
        .flat_map(|b| b.meta)
        .map(|m| SampledClip {
            clip_id: m.clip_id,
            dataset: m.dataset,
            episode_index: m.episode_index,
            camera: m.camera,
            frame_indices: m.frame_indices,
            flipped: m.flipped,
        })
        .collect();
    assert_eq!(got, drawn);
}
