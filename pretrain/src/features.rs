//! Frozen-feature cache: DINOv2 features of every frame of a shard root, computed once, so the trainer
//! can train without running the backbone each step.
//!
//! Layout of a cache root (one safetensors chunk per group of whole episodes of one source shard and camera):
//! ```text
//! <out>/features.json                                   # written last, atomically
//! <out>/<dataset>/<split>/<shard stem>/<camera>-<k:05>.safetensors
//!     features [F, P, D] (f16|f32), cls [F, D], episode_index [F] i64, frame_index [F] i64
//!     metadata: fingerprint (settings + source sha256), dataset, camera, shard
//! ```
//! Chunks are planned from the source manifest's `episode_frames`, so a rerun finds the same chunk names;
//! a chunk whose fingerprint matches is skipped (resume), anything else is recomputed. Every file is
//! written under a temporary name and renamed.
//!
//! Shard reading is minimal glue over `parquet` (manifest subset + the key and image columns of
//! docs/shards.md): `shards::reader` did not exist yet when this was written.

use crate::backbone::error::{BackboneError, Result, TorchContext};
use crate::backbone::preprocess::{self, Crop};
use crate::backbone::{Dinov2, Interpolation, Layer, st_io};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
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
    type Err = BackboneError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "f16" => Ok(Self::F16),
            "f32" => Ok(Self::F32),
            _ => Err(BackboneError::Config(format!("unknown dtype `{s}` (expected f16 | f32)"))),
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

/// Minimal view of the shard manifest (docs/shards.md); unknown fields are ignored on purpose.
mod source {
    use serde::Deserialize;
    use std::collections::BTreeMap;

    #[derive(Debug, Deserialize)]
    pub struct Manifest {
        pub datasets: BTreeMap<String, Dataset>,
    }
    #[derive(Debug, Deserialize)]
    pub struct Dataset {
        pub cameras: Vec<String>,
        pub shards: Vec<Shard>,
    }
    #[derive(Debug, Deserialize)]
    pub struct Shard {
        pub path: String,
        pub split: String,
        #[serde(default)]
        pub sha256: String,
        pub first_episode_index: u64,
        pub episode_frames: Vec<usize>,
    }
}

/// One planned chunk: episodes `[first, first+count)` of a shard, rows `rows`.
struct Plan {
    entry: ChunkEntry,
    rows: std::ops::Range<usize>,
    done: bool,
}

/// Computes the cache for every frame under `shards` into `out` (resumable).
pub fn build(cfg: &FeatureConfig, model: &Dinov2, shards: &Path, out: &Path) -> Result<BuildSummary> {
    if cfg.batch == 0 || cfg.chunk_frames == 0 || cfg.resolution < model.patch_size() {
        return Err(BackboneError::Config(format!("batch, chunk_frames must be ≥ 1 and resolution ≥ patch size: {cfg:?}")));
    }
    let mpath = shards.join("manifest.json");
    let text = std::fs::read(&mpath).map_err(|e| BackboneError::io(&mpath, e))?;
    let manifest: source::Manifest = serde_json::from_slice(&text).map_err(|e| BackboneError::format(&mpath, format!("manifest: {e}")))?;
    let (gh, gw) = model.config().grid(cfg.resolution, cfg.resolution);
    let mut summary = BuildSummary::default();
    let mut chunks = Vec::new();
    for (dataset, ds) in &manifest.datasets {
        let cameras: Vec<&String> = ds.cameras.iter().filter(|c| cfg.cameras.is_empty() || cfg.cameras.contains(c)).collect();
        for shard in &ds.shards {
            for camera in &cameras {
                let fingerprint = fingerprint(cfg, model, &shard.sha256);
                let mut plans = plan(cfg, out, dataset, camera, shard, &fingerprint);
                summary.frames_total += plans.iter().map(|p| p.entry.frames).sum::<usize>();
                summary.chunks_skipped += plans.iter().filter(|p| p.done).count();
                if plans.iter().any(|p| !p.done) {
                    let path = shard_path(shards, &shard.path)?;
                    compute_shard(cfg, model, &path, shard, camera, &mut plans, out, &fingerprint, &mut summary)?;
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
        source: shards.display().to_string(),
        frames: summary.frames_total,
        chunks,
    };
    let json = serde_json::to_vec_pretty(&m).map_err(|e| BackboneError::Config(e.to_string()))?;
    st_io::write_atomic(&out.join(MANIFEST), &json)?;
    Ok(summary)
}

/// Everything that changes the stored numbers.
fn fingerprint(cfg: &FeatureConfig, model: &Dinov2, source_sha256: &str) -> String {
    let c = model.config();
    serde_json::json!({
        "backbone": cfg.backbone, "resolution": cfg.resolution, "layer": cfg.layer, "dtype": cfg.dtype,
        "crop": cfg.crop, "chunk_frames": cfg.chunk_frames, "interpolation": c.interpolation,
        "embed_dim": c.embed_dim, "depth": c.depth, "source_sha256": source_sha256,
    })
    .to_string()
}

fn shard_path(root: &Path, rel: &str) -> Result<PathBuf> {
    let local = rel.strip_prefix("file://").unwrap_or(rel);
    if local.contains("://") {
        return Err(BackboneError::Cache { path: rel.into(), reason: "remote shard URLs are not supported by the feature cache yet; copy the root locally".into() });
    }
    Ok(root.join(local))
}

fn plan(cfg: &FeatureConfig, out: &Path, dataset: &str, camera: &str, shard: &source::Shard, fingerprint: &str) -> Vec<Plan> {
    let stem = Path::new(&shard.path).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let mut plans: Vec<Plan> = Vec::new();
    let mut row = 0;
    let mut episodes = Vec::new();
    let mut frames = 0;
    let n = shard.episode_frames.len();
    for (k, &len) in shard.episode_frames.iter().enumerate() {
        episodes.push([shard.first_episode_index + k as u64, len as u64]);
        frames += len;
        if frames >= cfg.chunk_frames || k + 1 == n {
            let path = format!("{dataset}/{}/{stem}/{camera}-{:05}.safetensors", shard.split, plans.len());
            let done = st_io::read_metadata(&out.join(&path)).is_ok_and(|m| m.get("fingerprint").map(String::as_str) == Some(fingerprint));
            let entry = ChunkEntry { path, dataset: dataset.into(), camera: camera.into(), shard: shard.path.clone(), episodes: std::mem::take(&mut episodes), frames };
            plans.push(Plan { entry, rows: row..row + frames, done });
            row += frames;
            frames = 0;
        }
    }
    plans
}

/// Frames of one chunk in flight: encoded images waiting for a forward, finished feature batches.
#[derive(Default)]
struct Pending {
    images: Vec<bytes::Bytes>,
    episode: Vec<i64>,
    frame: Vec<i64>,
    feats: Vec<Tensor>,
    cls: Vec<Tensor>,
}

#[allow(clippy::too_many_arguments)]
fn compute_shard(
    cfg: &FeatureConfig,
    model: &Dinov2,
    path: &Path,
    shard: &source::Shard,
    camera: &str,
    plans: &mut [Plan],
    out: &Path,
    fingerprint: &str,
    summary: &mut BuildSummary,
) -> Result<()> {
    use arrow::array::{Array, Int64Array, LargeBinaryArray};
    let column = format!("observation.images.{camera}");
    let file = std::fs::File::open(path).map_err(|e| BackboneError::io(path, e))?;
    let builder = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| BackboneError::format(path, format!("parquet: {e}")))?;
    let schema = builder.schema().clone();
    // Column names contain dots, so project by root index rather than by dotted path.
    let wanted = ["episode_index", "frame_index", column.as_str()];
    let mut roots = Vec::new();
    for name in wanted {
        roots.push(schema.index_of(name).map_err(|_| BackboneError::format(path, format!("no column `{name}`")))?);
    }
    let mask = parquet::arrow::ProjectionMask::roots(builder.parquet_schema(), roots);
    let reader = builder.with_projection(mask).with_batch_size(cfg.batch.max(64)).build().map_err(|e| BackboneError::format(path, format!("parquet: {e}")))?;

    let mut row = 0usize;
    let mut plan_i = 0usize;
    let mut pending = Pending::default();
    // Expected (episode_index, frame_index) of each row, from the manifest.
    let mut expect = shard.episode_frames.iter().enumerate().flat_map(|(k, &n)| (0..n).map(move |f| (shard.first_episode_index + k as u64, f as u64)));
    for batch in reader {
        let batch = batch.map_err(|e| BackboneError::format(path, format!("parquet at row {row}: {e}")))?;
        let col = |name: &str| batch.column_by_name(name).ok_or_else(|| BackboneError::format(path, format!("no column `{name}`")));
        let ep = col("episode_index")?.as_any().downcast_ref::<Int64Array>().ok_or_else(|| BackboneError::format(path, "`episode_index` is not Int64"))?.clone();
        let fr = col("frame_index")?.as_any().downcast_ref::<Int64Array>().ok_or_else(|| BackboneError::format(path, "`frame_index` is not Int64"))?.clone();
        let img = col(&column)?.as_any().downcast_ref::<LargeBinaryArray>().ok_or_else(|| BackboneError::format(path, format!("`{column}` is not LargeBinary")))?.clone();
        for i in 0..batch.num_rows() {
            let (e, f) = (ep.value(i), fr.value(i));
            if expect.next() != Some((e as u64, f as u64)) {
                return Err(BackboneError::format(path, format!("row {row}: (episode {e}, frame {f}) does not match the manifest's episode_frames")));
            }
            let Some(p) = plans.get(plan_i) else { return Err(BackboneError::format(path, format!("row {row}: more rows than the manifest lists"))) };
            if !p.done {
                if img.is_null(i) {
                    return Err(BackboneError::format(path, format!("row {row}: `{column}` is null")));
                }
                pending.images.push(bytes::Bytes::copy_from_slice(img.value(i)));
                pending.episode.push(e);
                pending.frame.push(f);
                if pending.images.len() >= cfg.batch {
                    run_batch(cfg, model, path, &mut pending, summary)?;
                }
            }
            row += 1;
            if row == p.rows.end {
                if !p.done {
                    run_batch(cfg, model, path, &mut pending, summary)?;
                    write_chunk(&out.join(&p.entry.path), &p.entry, std::mem::take(&mut pending), fingerprint)?;
                    summary.chunks_written += 1;
                    plans[plan_i].done = true;
                }
                plan_i += 1;
            }
        }
    }
    if plan_i != plans.len() {
        return Err(BackboneError::format(path, format!("{row} rows, fewer than the manifest's {} frames", plans.last().map_or(0, |p| p.rows.end))));
    }
    Ok(())
}

/// Decodes (rayon) and preprocesses the pending images, runs the backbone, keeps the CPU features.
fn run_batch(cfg: &FeatureConfig, model: &Dinov2, path: &Path, p: &mut Pending, summary: &mut BuildSummary) -> Result<()> {
    if p.images.is_empty() {
        return Ok(());
    }
    let decoded: Vec<Result<(Vec<u8>, usize, usize)>> = p.images.par_iter().map(|b| preprocess::decode_rgb8(b)).collect();
    let mut inputs = Vec::with_capacity(decoded.len());
    for (k, d) in decoded.into_iter().enumerate() {
        // `episode`/`frame` hold the whole chunk; the images in flight are its last entries.
        let at = p.episode.len() - p.images.len() + k;
        let (px, h, w) = d.map_err(|e| BackboneError::format(path, format!("episode {} frame {}: {e}", p.episode[at], p.frame[at])))?;
        let x = preprocess::rgb8_to_tensor(&px, h, w)?;
        inputs.push(preprocess::resize_crop(&x, cfg.resolution, cfg.crop)?);
    }
    let x = preprocess::normalize_imagenet(&Tensor::f_cat(&inputs, 0).ctx(|| format!("{}: stacking frames", path.display()))?);
    let out = model.forward(&x)?;
    let kind = cfg.dtype.kind();
    p.feats.push(out.layer(cfg.layer)?.to_device(tch::Device::Cpu).to_kind(kind));
    p.cls.push(out.cls.to_device(tch::Device::Cpu).to_kind(kind));
    summary.frames_computed += p.images.len();
    p.images.clear();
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
    st_io::write(path, &[("features", &feats), ("cls", &cls), ("episode_index", &ep), ("frame_index", &fr)], meta)
}

/// Features of some frames of one episode, as f32 on the CPU.
#[derive(Debug)]
pub struct CachedFrames {
    /// [T, P, D]
    pub features: Tensor,
    /// [T, D]
    pub cls: Tensor,
}

/// Read side of the cache: features for (dataset, camera, episode, frames). Holds the last chunk it read,
/// so sequential access reads each chunk once. Not `Sync` (tch tensors); open one per thread.
pub struct FeatureCache {
    root: PathBuf,
    manifest: CacheManifest,
    /// (dataset, camera, episode) → (chunk, first row, frames)
    index: HashMap<(String, String, u64), (usize, usize, usize)>,
    current: RefCell<Option<(usize, Tensor, Tensor)>>,
}

impl FeatureCache {
    pub fn open(root: &Path) -> Result<Self> {
        let mpath = root.join(MANIFEST);
        let text = std::fs::read(&mpath).map_err(|e| BackboneError::io(&mpath, e))?;
        let manifest: CacheManifest = serde_json::from_slice(&text).map_err(|e| BackboneError::format(&mpath, e.to_string()))?;
        if manifest.format != FORMAT || manifest.format_version != FORMAT_VERSION {
            return Err(BackboneError::format(&mpath, format!("format {} v{} is not {FORMAT} v{FORMAT_VERSION}", manifest.format, manifest.format_version)));
        }
        let mut index = HashMap::new();
        for (c, chunk) in manifest.chunks.iter().enumerate() {
            let mut row = 0;
            for &[ep, n] in &chunk.episodes {
                index.insert((chunk.dataset.clone(), chunk.camera.clone(), ep), (c, row, n as usize));
                row += n as usize;
            }
        }
        Ok(Self { root: root.to_path_buf(), manifest, index, current: RefCell::new(None) })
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
        let &(chunk, start, len) = self.index.get(&key).ok_or_else(|| BackboneError::Cache {
            path: self.root.display().to_string(),
            reason: format!("no cached features for dataset `{dataset}` camera `{camera}` episode {episode}"),
        })?;
        if let Some(&f) = frames.iter().find(|&&f| f < 0 || f as usize >= len) {
            return Err(BackboneError::Cache { path: self.root.display().to_string(), reason: format!("frame {f} out of range: episode {episode} has {len} frames") });
        }
        let mut cur = self.current.borrow_mut();
        if cur.as_ref().map(|c| c.0) != Some(chunk) {
            let rel = &self.manifest.chunks[chunk].path;
            let path = self.root.join(rel);
            let mut loaded = st_io::read(&path)?;
            *cur = Some((chunk, loaded.take(&path, "features")?, loaded.take(&path, "cls")?));
        }
        let (_, feats, cls) = cur.as_ref().ok_or_else(|| BackboneError::Cache { path: self.root.display().to_string(), reason: "chunk not loaded".into() })?;
        let rows = Tensor::from_slice(&frames.iter().map(|f| start as i64 + f).collect::<Vec<_>>());
        Ok(CachedFrames { features: feats.index_select(0, &rows).to_kind(Kind::Float), cls: cls.index_select(0, &rows).to_kind(Kind::Float) })
    }
}

/// `spotlight embed`: preprocess image files and run the backbone. Returns (features [N,P,D], cls [N,D]).
pub fn embed_files(model: &Dinov2, files: &[PathBuf], resolution: i64, crop: Crop, layer: Layer) -> Result<(Tensor, Tensor)> {
    let mut inputs = Vec::with_capacity(files.len());
    for f in files {
        let bytes = std::fs::read(f).map_err(|e| BackboneError::io(f, e))?;
        let (px, h, w) = preprocess::decode_rgb8(&bytes).map_err(|e| BackboneError::format(f, e.to_string()))?;
        inputs.push(preprocess::resize_crop(&preprocess::rgb8_to_tensor(&px, h, w)?, resolution, crop)?);
    }
    if inputs.is_empty() {
        return Err(BackboneError::Input("no images given".into()));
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
