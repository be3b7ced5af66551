//! Frozen-feature cache: DINOv2 features of every frame of a shard root, computed once, so the trainer
//! can train without running the backbone each step.
//!
//! Layout of a cache root (one safetensors chunk per group of whole episodes of one source shard and camera):
//! ```text
//! <out>/features.json                                   # written last, atomically
//! <out>/<dataset>/<split>/<shard stem>/<camera>-<k:05>.safetensors
//!     features [F, P, D] (f16|f32), cls [F, D], episode_index [F] i64, frame_index [F] i64,
//!     keys [F, P, D] (last-block attention keys, only with `keys = true`: the temporal-similarity target)
//!     metadata: fingerprint (settings + source sha256), dataset, camera, shard
//! ```
//! Chunks are planned from the source manifest's `episode_frames`, so a rerun finds the same chunk names;
//! a chunk whose fingerprint matches is skipped (resume), anything else is recomputed. Every file is
//! written under a temporary name and renamed.
//!
//! The source is read through the shards crate: `shards::manifest` for manifest.json, a
//! `shards::storage::Location` for the root (local path, file://, gs://, s3://, http(s)://) and
//! `shards::reader::ShardReader` for selective reads of the key + image columns.

use crate::error::{Error, Result, TorchContext};
use crate::backbone::preprocess::{self, Crop};
use crate::backbone::{Dinov2, Interpolation, Layer, st_io};
use arrow::array::{Array, AsArray, LargeBinaryArray, RecordBatch};
use arrow::datatypes::Int64Type;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use spotlight_shards::image as shards_image;
use spotlight_shards::manifest::MANIFEST_FILE;
use spotlight_shards::schema::{EPISODE_INDEX, FRAME_INDEX, image_column};
use spotlight_shards::{Location, Manifest, ShardEntry, ShardReader};
use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use tch::{Kind, Tensor};

pub const MANIFEST: &str = "features.json";
const FORMAT: &str = "spotlight-features";
const FORMAT_VERSION: u32 = 1;

/// Stored feature dtype.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CacheDtype {
    F16,
    F32,
}

impl CacheDtype {
    fn kind(self) -> Kind {
        match self {
            Self::F16 => Kind::Half,
            Self::F32 => Kind::Float,
        }
    }
}

impl std::str::FromStr for CacheDtype {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "f16" => Ok(Self::F16),
            "f32" => Ok(Self::F32),
            _ => Err(Error::Invalid(format!("unknown dtype `{s}` (expected f16 | f32)"))),
        }
    }
}

/// Settings of `spotlight features`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeatureConfig {
    /// Backbone checkpoint path or HF hub id (recorded in the fingerprint).
    pub backbone: String,
    /// Square model input size in pixels (a multiple of the patch size; 224 → 16×16 patches).
    pub resolution: i64,
    /// Which token features are stored.
    pub layer: Layer,
    /// Stored dtype (f16 halves the cache; features are O(1) so f16 keeps ~3 significant digits).
    pub dtype: CacheDtype,
    /// Frames per backbone forward.
    pub batch: usize,
    /// Resize/crop of each frame to `resolution`.
    pub crop: Crop,
    /// Target frames per chunk file; chunks hold whole episodes (a longer episode gets its own chunk).
    pub chunk_frames: usize,
    /// Cameras to cache; empty = every camera of each dataset.
    pub cameras: Vec<String>,
    /// Also store the last block's attention keys (needed to train with the temporal-similarity loss from
    /// the cache; doubles its size).
    pub keys: bool,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            backbone: String::new(),
            resolution: 224,
            layer: Layer::Prenorm,
            dtype: CacheDtype::F16,
            batch: 32,
            crop: Crop::Center,
            chunk_frames: 256,
            cameras: Vec::new(),
            keys: false,
        }
    }
}

/// `features.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CacheManifest {
    pub format: String,
    pub format_version: u32,
    pub config: FeatureConfig,
    /// Position-embedding rule the backbone used.
    pub interpolation: Interpolation,
    pub embed_dim: i64,
    /// Patch grid (rows, cols); P = rows · cols.
    pub grid: [i64; 2],
    /// Source shard root as given.
    pub source: String,
    pub frames: usize,
    pub chunks: Vec<ChunkEntry>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChunkEntry {
    /// Relative to the cache root.
    pub path: String,
    pub dataset: String,
    pub camera: String,
    /// Source shard path (relative to the shard root).
    pub shard: String,
    /// `[episode_index, frames]` in row order.
    pub episodes: Vec<[u64; 2]>,
    pub frames: usize,
}

/// What one `build` did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BuildSummary {
    pub chunks_written: usize,
    pub chunks_skipped: usize,
    pub frames_computed: usize,
    pub frames_total: usize,
}

/// One planned chunk: episodes `[first, first+count)` of a shard, rows `rows`.
struct Plan {
    entry: ChunkEntry,
    rows: std::ops::Range<usize>,
    done: bool,
}

/// Computes the cache for every frame of the shard root `shards` (local or object store) into `out`
/// (resumable).
pub fn build(cfg: &FeatureConfig, model: &Dinov2, shards: &Location, out: &Path) -> Result<BuildSummary> {
    if cfg.batch == 0 || cfg.chunk_frames == 0 || cfg.resolution < model.patch_size() {
        return Err(Error::Invalid(format!("batch, chunk_frames must be ≥ 1 and resolution ≥ patch size: {cfg:?}")));
    }
    let manifest = Manifest::read(shards, MANIFEST_FILE)?;
    let (gh, gw) = model.config().grid(cfg.resolution, cfg.resolution);
    let weights = weights_sha256(model)?;
    let mut summary = BuildSummary::default();
    let mut chunks = Vec::new();
    for (dataset, ds) in &manifest.datasets {
        let cameras: Vec<&String> = ds.cameras.iter().filter(|c| cfg.cameras.is_empty() || cfg.cameras.contains(c)).collect();
        for shard in &ds.shards {
            for camera in &cameras {
                let fingerprint = fingerprint(cfg, model, &weights, &shard.sha256);
                let mut plans = plan(cfg, out, dataset, camera, shard, &fingerprint)?;
                summary.frames_total += plans.iter().map(|p| p.entry.frames).sum::<usize>();
                summary.chunks_skipped += plans.iter().filter(|p| p.done).count();
                if plans.iter().any(|p| !p.done) {
                    let reader = ShardReader::open(shards, &shard.path)?;
                    if reader.num_rows() as u64 != shard.frames {
                        let reason = format!("{} rows, but the manifest lists {} frames", reader.num_rows(), shard.frames);
                        return Err(Error::Cache { path: reader.url().into(), reason });
                    }
                    compute_shard(cfg, model, &reader, camera, &mut plans, out, &fingerprint, &mut summary)?;
                }
                chunks.extend(plans.into_iter().map(|p| p.entry));
            }
        }
    }
    let m = CacheManifest {
        format: FORMAT.into(),
        format_version: FORMAT_VERSION,
        config: cfg.clone(),
        interpolation: model.config().interpolation,
        embed_dim: model.embed_dim(),
        grid: [gh, gw],
        source: shards.url().to_string(),
        frames: summary.frames_total,
        chunks,
    };
    let json = serde_json::to_vec_pretty(&m).map_err(|e| Error::Invalid(e.to_string()))?;
    st_io::write_atomic(&out.join(MANIFEST), &json)?;
    Ok(summary)
}

/// Everything that changes the stored numbers. The weights enter by content (not by path), so weights
/// overwritten at the same path invalidate old chunks, and the same weights found elsewhere (another
/// path, a hub id, `.pth` vs safetensors) keep them.
fn fingerprint(cfg: &FeatureConfig, model: &Dinov2, weights_sha256: &str, source_sha256: &str) -> String {
    serde_json::json!({
        "weights_sha256": weights_sha256, "model": format!("{:?}", model.config()), "precision": format!("{:?}", model.kind()),
        "resolution": cfg.resolution, "layer": cfg.layer, "dtype": cfg.dtype, "crop": cfg.crop,
        "chunk_frames": cfg.chunk_frames, "source_sha256": source_sha256, "keys": cfg.keys,
    })
    .to_string()
}

/// SHA-256 over the model's parameters as loaded (name, dtype, shape, bytes; sorted by name): hashes what
/// runs, so bf16 and f32 loads of one file differ, and no weight file has to be re-read.
pub fn weights_sha256(model: &Dinov2) -> Result<String> {
    let mut vars: Vec<(String, Tensor)> = model.var_store().variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let mut h = Sha256::new();
    let mut buf = Vec::new();
    for (name, t) in vars {
        let t = t.to_device(tch::Device::Cpu).contiguous();
        let n = t.numel();
        buf.resize(n * t.kind().elt_size_in_bytes(), 0);
        t.f_copy_data_u8(&mut buf, n).ctx(|| format!("hashing parameter `{name}`"))?;
        h.update(format!("{name}\0{:?}\0{:?}\0", t.kind(), t.size()).as_bytes());
        h.update(&buf);
    }
    Ok(hex::encode(h.finalize()))
}

fn plan(cfg: &FeatureConfig, out: &Path, dataset: &str, camera: &str, shard: &ShardEntry, fingerprint: &str) -> Result<Vec<Plan>> {
    let stem = shard.path.rsplit('/').next().and_then(|n| Path::new(n).file_stem()).map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let mut plans: Vec<Plan> = Vec::new();
    let mut row = 0;
    let mut episodes = Vec::new();
    let mut frames = 0;
    let n = shard.episode_frames.len();
    for (k, &len) in shard.episode_frames.iter().enumerate() {
        let index = shard.episode_index(k).ok_or_else(|| Error::Cache { path: shard.path.clone(), reason: format!("no episode_index for episode {k}") })?;
        episodes.push([index, len]);
        frames += len as usize;
        if frames >= cfg.chunk_frames || k + 1 == n {
            let path = format!("{dataset}/{}/{stem}/{camera}-{:05}.safetensors", shard.split, plans.len());
            let done = st_io::read_metadata(&out.join(&path)).is_ok_and(|m| m.get("fingerprint").map(String::as_str) == Some(fingerprint));
            let entry = ChunkEntry { path, dataset: dataset.into(), camera: camera.into(), shard: shard.path.clone(), episodes: std::mem::take(&mut episodes), frames };
            plans.push(Plan { entry, rows: row..row + frames, done });
            row += frames;
            frames = 0;
        }
    }
    Ok(plans)
}

/// Finished feature batches of one chunk.
#[derive(Default)]
struct Pending {
    episode: Vec<i64>,
    frame: Vec<i64>,
    feats: Vec<Tensor>,
    cls: Vec<Tensor>,
    keys: Vec<Tensor>,
}

/// Computes and writes every chunk of `plans` not yet done. The key and image columns of one chunk are
/// read with a selective `read_rows` (only those pages), the next chunk's read overlapping this chunk's
/// forward passes (object stores: latency hidden behind compute).
#[allow(clippy::too_many_arguments)]
fn compute_shard(
    cfg: &FeatureConfig,
    model: &Dinov2,
    reader: &ShardReader,
    camera: &str,
    plans: &mut [Plan],
    out: &Path,
    fingerprint: &str,
    summary: &mut BuildSummary,
) -> Result<()> {
    let column = image_column(camera);
    let todo: Vec<(usize, std::ops::Range<usize>)> = plans.iter().enumerate().filter(|(_, p)| !p.done).map(|(i, p)| (i, p.rows.clone())).collect();
    let columns = [EPISODE_INDEX, FRAME_INDEX, column.as_str()];
    std::thread::scope(|s| -> Result<()> {
        let fetch = |rows: std::ops::Range<usize>| s.spawn(move || reader.read_rows(rows, &columns));
        let mut next = todo.first().map(|(_, rows)| fetch(rows.clone()));
        for (k, (i, rows)) in todo.iter().enumerate() {
            let batch = next.take().ok_or_else(|| Error::Cache { path: reader.url().into(), reason: "read not started".into() })?;
            let batch = batch.join().map_err(|_| Error::Cache { path: reader.url().into(), reason: "shard read thread panicked".into() })??;
            next = todo.get(k + 1).map(|(_, r)| fetch(r.clone()));
            let p = &plans[*i];
            let pending = compute_chunk(cfg, model, reader.url(), &column, &p.entry, rows.clone(), &batch, summary)?;
            write_chunk(&out.join(&p.entry.path), &p.entry, pending, fingerprint)?;
            summary.chunks_written += 1;
            plans[*i].done = true;
        }
        Ok(())
    })
}

/// Checks the rows of one chunk against the manifest and runs the backbone over them in `cfg.batch`es.
#[allow(clippy::too_many_arguments)]
fn compute_chunk(
    cfg: &FeatureConfig,
    model: &Dinov2,
    url: &str,
    column: &str,
    entry: &ChunkEntry,
    rows: std::ops::Range<usize>,
    batch: &RecordBatch,
    summary: &mut BuildSummary,
) -> Result<Pending> {
    let bad = |reason: String| Error::Cache { path: url.to_string(), reason };
    if batch.num_rows() != rows.len() {
        return Err(bad(format!("rows {}..{}: read {} rows, the manifest lists {}", rows.start, rows.end, batch.num_rows(), rows.len())));
    }
    let col = |name: &str| batch.column_by_name(name).ok_or_else(|| bad(format!("no column `{name}`")));
    let ints = |name: &str| -> Result<Vec<i64>> {
        let a = col(name)?;
        Ok(a.as_primitive_opt::<Int64Type>().ok_or_else(|| bad(format!("`{name}` is {}, expected Int64", a.data_type())))?.values().to_vec())
    };
    let (episode, frame) = (ints(EPISODE_INDEX)?, ints(FRAME_INDEX)?);
    let images = col(column)?;
    let images = images.as_binary_opt::<i64>().ok_or_else(|| bad(format!("`{column}` is {}, expected LargeBinary", images.data_type())))?;
    let expect = entry.episodes.iter().flat_map(|&[e, n]| (0..n).map(move |f| (e as i64, f as i64)));
    for (j, want) in expect.enumerate() {
        let got = (episode[j], frame[j]);
        if got != want {
            return Err(bad(format!("row {}: (episode {}, frame {}) but the manifest's episode_frames put (episode {}, frame {}) there", rows.start + j, got.0, got.1, want.0, want.1)));
        }
        if images.is_null(j) {
            return Err(bad(format!("row {}: `{column}` is null", rows.start + j)));
        }
    }
    let mut pending = Pending { episode, frame, ..Default::default() };
    for start in (0..rows.len()).step_by(cfg.batch) {
        let end = (start + cfg.batch).min(rows.len());
        run_batch(cfg, model, url, images, start..end, &mut pending, summary)?;
    }
    Ok(pending)
}

/// Decodes (rayon) and preprocesses rows `range` of the chunk, runs the backbone, keeps the CPU features.
///
/// Resize/crop stay on the backbone's own tensor path (`backbone::preprocess::resize_crop`: torch's
/// antialiased bicubic on [0,1] floats, as DINOv2's / videosaur's reference transforms do) rather than
/// `shards::loader::preprocess` (Catmull-Rom on u8): the cache must equal what the reference preprocessing
/// gives, to 1e-4 (tests/backbone_cli.rs), which u8 rounding and a different kernel would not.
fn run_batch(cfg: &FeatureConfig, model: &Dinov2, url: &str, images: &LargeBinaryArray, range: std::ops::Range<usize>, p: &mut Pending, summary: &mut BuildSummary) -> Result<()> {
    let decoded: Vec<_> = range.clone().into_par_iter().map(|j| shards_image::decode_rgb(images.value(j))).collect();
    let mut inputs = Vec::with_capacity(decoded.len());
    for (j, d) in range.clone().zip(decoded) {
        let px = d.map_err(|e| Error::Cache { path: url.to_string(), reason: format!("episode {} frame {}: {e}", p.episode[j], p.frame[j]) })?;
        let x = preprocess::rgb8_to_tensor(&px.data, px.height as usize, px.width as usize)?;
        inputs.push(preprocess::resize_crop(&x, cfg.resolution, cfg.crop)?);
    }
    let x = preprocess::normalize_imagenet(&Tensor::f_cat(&inputs, 0).ctx(|| format!("{url}: stacking frames"))?);
    let out = model.forward(&x)?;
    let kind = cfg.dtype.kind();
    p.feats.push(out.layer(cfg.layer)?.to_device(tch::Device::Cpu).to_kind(kind));
    p.cls.push(out.cls.to_device(tch::Device::Cpu).to_kind(kind));
    if cfg.keys {
        p.keys.push(out.keys.to_device(tch::Device::Cpu).to_kind(kind));
    }
    summary.frames_computed += range.len();
    Ok(())
}

fn write_chunk(path: &Path, entry: &ChunkEntry, p: Pending, fingerprint: &str) -> Result<()> {
    let feats = Tensor::f_cat(&p.feats, 0).ctx(|| path.display().to_string())?;
    let cls = Tensor::f_cat(&p.cls, 0).ctx(|| path.display().to_string())?;
    let ep = Tensor::from_slice(&p.episode);
    let fr = Tensor::from_slice(&p.frame);
    let meta = HashMap::from([
        ("format".to_string(), FORMAT.to_string()),
        ("fingerprint".to_string(), fingerprint.to_string()),
        ("dataset".to_string(), entry.dataset.clone()),
        ("camera".to_string(), entry.camera.clone()),
        ("shard".to_string(), entry.shard.clone()),
    ]);
    let keys = if p.keys.is_empty() { None } else { Some(Tensor::f_cat(&p.keys, 0).ctx(|| path.display().to_string())?) };
    let mut tensors = vec![("features", &feats), ("cls", &cls), ("episode_index", &ep), ("frame_index", &fr)];
    if let Some(k) = &keys {
        tensors.push(("keys", k));
    }
    st_io::write(path, &tensors, meta)
}

/// Features of some frames of one episode, as f32 on the CPU.
#[derive(Debug)]
pub struct CachedFrames {
    /// [T, P, D]
    pub features: Tensor,
    /// [T, D]
    pub cls: Tensor,
    /// [T, P, D] last-block keys, when the cache was built with `keys = true`.
    pub keys: Option<Tensor>,
}

impl std::fmt::Debug for FeatureCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FeatureCache").field("root", &self.root).field("frames", &self.manifest.frames).finish()
    }
}

/// Read side of the cache: features for (dataset, camera, episode, frames). Reads only the rows asked for
/// (positioned reads into the chunk files, headers parsed once per chunk), so the random episode order of a
/// training batch costs T rows per clip, not a chunk. Not `Sync`; open one per thread.
pub struct FeatureCache {
    root: PathBuf,
    manifest: CacheManifest,
    /// (dataset, camera, episode) → (chunk, first row, frames)
    index: HashMap<(String, String, u64), (usize, usize, usize)>,
    /// Open chunk files by chunk index (at most `MAX_OPEN_CHUNKS`).
    readers: RefCell<HashMap<usize, st_io::RowReader>>,
}

/// Open chunk files kept by a reader (file descriptors; the OS page cache holds the data).
const MAX_OPEN_CHUNKS: usize = 256;

impl FeatureCache {
    pub fn open(root: &Path) -> Result<Self> {
        let mpath = root.join(MANIFEST);
        let text = std::fs::read(&mpath).map_err(|e| Error::io(&mpath, e))?;
        let manifest: CacheManifest = serde_json::from_slice(&text).map_err(|e| Error::format(&mpath, e.to_string()))?;
        if manifest.format != FORMAT || manifest.format_version != FORMAT_VERSION {
            return Err(Error::format(&mpath, format!("format {} v{} is not {FORMAT} v{FORMAT_VERSION}", manifest.format, manifest.format_version)));
        }
        let mut index = HashMap::new();
        for (c, chunk) in manifest.chunks.iter().enumerate() {
            let mut row = 0;
            for &[ep, n] in &chunk.episodes {
                index.insert((chunk.dataset.clone(), chunk.camera.clone(), ep), (c, row, n as usize));
                row += n as usize;
            }
        }
        Ok(Self { root: root.to_path_buf(), manifest, index, readers: RefCell::new(HashMap::new()) })
    }

    pub fn manifest(&self) -> &CacheManifest {
        &self.manifest
    }

    /// Frame count of an episode, `None` when it is not cached.
    pub fn episode_len(&self, dataset: &str, camera: &str, episode: u64) -> Option<usize> {
        self.index.get(&(dataset.to_string(), camera.to_string(), episode)).map(|e| e.2)
    }

    /// Features of `frames` (frame indices within the episode) of one episode.
    pub fn frames(&self, dataset: &str, camera: &str, episode: u64, frames: &[i64]) -> Result<CachedFrames> {
        let key = (dataset.to_string(), camera.to_string(), episode);
        let &(chunk, start, len) = self.index.get(&key).ok_or_else(|| Error::Cache {
            path: self.root.display().to_string(),
            reason: format!("no cached features for dataset `{dataset}` camera `{camera}` episode {episode}"),
        })?;
        if let Some(&f) = frames.iter().find(|&&f| f < 0 || f as usize >= len) {
            return Err(Error::Cache { path: self.root.display().to_string(), reason: format!("frame {f} out of range: episode {episode} has {len} frames") });
        }
        let mut readers = self.readers.borrow_mut();
        if !readers.contains_key(&chunk) {
            if readers.len() >= MAX_OPEN_CHUNKS {
                readers.clear();
            }
            readers.insert(chunk, st_io::RowReader::open(&self.root.join(&self.manifest.chunks[chunk].path))?);
        }
        let reader = &readers[&chunk];
        let rows: Vec<i64> = frames.iter().map(|f| start as i64 + f).collect();
        let pick = |name: &str| reader.rows(name, &rows).map(|t| t.to_kind(Kind::Float));
        let keys = if self.manifest.config.keys { Some(pick("keys")?) } else { None };
        Ok(CachedFrames { features: pick("features")?, cls: pick("cls")?, keys })
    }
}

/// `spotlight embed`: preprocess image files (JPEG/PNG) and run the backbone. Returns (features [N,P,D], cls [N,D]).
pub fn embed_files(model: &Dinov2, files: &[PathBuf], resolution: i64, crop: Crop, layer: Layer) -> Result<(Tensor, Tensor)> {
    let mut inputs = Vec::with_capacity(files.len());
    for f in files {
        let bytes = std::fs::read(f).map_err(|e| Error::io(f, e))?;
        // The shard frames' decoder, so `embed` and the cache see the same pixels.
        let px = shards_image::decode_rgb(&bytes).map_err(|e| Error::format(f, e.to_string()))?;
        inputs.push(preprocess::resize_crop(&preprocess::rgb8_to_tensor(&px.data, px.height as usize, px.width as usize)?, resolution, crop)?);
    }
    if inputs.is_empty() {
        return Err(Error::Input("no images given".into()));
    }
    let x = preprocess::normalize_imagenet(&Tensor::f_cat(&inputs, 0).ctx(|| "stacking images".into())?);
    let out = model.forward(&x)?;
    Ok((out.layer(layer)?.to_kind(Kind::Float), out.cls.to_kind(Kind::Float)))
}

/// Summary of the chunks per dataset, for printing.
pub fn chunk_counts(m: &CacheManifest) -> BTreeMap<String, (usize, usize)> {
    let mut out: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    for c in &m.chunks {
        let e = out.entry(c.dataset.clone()).or_default();
        e.0 += 1;
        e.1 += c.frames;
    }
    out
}
