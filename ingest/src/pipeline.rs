//! The ingest job: an RLDS (TFDS) version directory or an image folder → a Spotlight shard root.
//!
//! Source shard `i` of `N` becomes output shard `i` of `N` (docs/shards.md), which makes everything
//! else simple and deterministic: shards run in parallel on a rayon pool, a job-array worker takes the
//! shards with `i % num_workers == worker_index`, and a rerun skips every shard whose `_done` record
//! exists (the shard writer writes it only after the Parquet file is in place).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use spotlight_shards::image::Resizer;
use spotlight_shards::manifest::{done_path, MANIFEST_FILE};
use spotlight_shards::{Episode, Location, Manifest, ShardEntry, ShardInfo, ShardWriter, SourceInfo, WriterOptions};

use crate::adapters::images::{image_episode, is_image_path};
use crate::adapters::{Adapter, AdapterKind};
use crate::error::{DecodeError, Error, Result};
use crate::example::Example;
use crate::tfds::{DatasetInfo, FeaturesSpec, RawEpisode};
use crate::tfrecord::RecordReader;

/// What to do with a record that cannot be read or converted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnError {
    /// Stop and exit non-zero, naming file, offset and reason.
    #[default]
    Fail,
    /// Skip that record, count it in the report and go on.
    Skip,
}

/// `--resize HxW`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResizeSpec {
    /// Output height in pixels.
    pub height: u32,
    /// Output width in pixels.
    pub width: u32,
    /// JPEG quality of re-encoded frames (1–100).
    pub quality: u8,
}

impl ResizeSpec {
    /// Parses `HxW` (e.g. `224x224`).
    pub fn parse(s: &str, quality: u8) -> Result<Self> {
        let bad = |m: String| Error::Config(m);
        let (h, w) = s.split_once(['x', 'X']).ok_or_else(|| bad(format!("size `{s}` is not HxW (e.g. 224x224)")))?;
        let p = |v: &str| v.trim().parse::<u32>().ok().filter(|n| (1..=8192).contains(n)).ok_or_else(|| bad(format!("size `{s}`: `{v}` is not a number in 1..=8192")));
        if !(1..=100).contains(&quality) {
            return Err(bad(format!("JPEG quality {quality} is not in 1..=100")));
        }
        Ok(ResizeSpec { height: p(h)?, width: p(w)?, quality })
    }
}

/// The ingest job's configuration (the CLI fills it from flags and the environment).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IngestConfig {
    /// TFDS version directory (holding dataset_info.json) or image folder: a path or a URL.
    pub source: String,
    /// Output shard root: a path or a URL.
    pub out: String,
    /// Split to convert.
    pub split: String,
    /// Cameras to keep (all when absent).
    pub cameras: Option<Vec<String>>,
    /// Re-encode frames at this size (frames pass through byte-for-byte when absent).
    pub resize: Option<ResizeSpec>,
    /// Stop after this many episodes of the split (in source order).
    pub max_episodes: Option<u64>,
    /// Worker threads (0 = one per core).
    pub workers: usize,
    /// This job-array worker's index in `0..num_workers`.
    pub worker_index: usize,
    /// Job-array size (1 = the whole dataset in this process).
    pub num_workers: usize,
    /// Record-level error policy.
    pub on_error: OnError,
    /// Adapter override (otherwise chosen by the dataset name in dataset_info.json).
    pub adapter: Option<String>,
    /// Image folders: dataset name (default: the folder name).
    pub dataset_name: Option<String>,
    /// Image folders: images per output shard.
    pub images_per_shard: usize,
    /// Default mixture weight recorded in the manifest.
    pub weight: f64,
}

impl Default for IngestConfig {
    fn default() -> Self {
        IngestConfig {
            source: String::new(),
            out: String::new(),
            split: "train".into(),
            cameras: None,
            resize: None,
            max_episodes: None,
            workers: 0,
            worker_index: 0,
            num_workers: 1,
            on_error: OnError::Fail,
            adapter: None,
            dataset_name: None,
            images_per_shard: 1000,
            weight: 1.0,
        }
    }
}

/// Resolves the job-array position: explicit flags win, then Slurm (`SLURM_ARRAY_TASK_ID` /
/// `SLURM_ARRAY_TASK_COUNT`, offset by `SLURM_ARRAY_TASK_MIN`), then Kubernetes Indexed Jobs
/// (`JOB_COMPLETION_INDEX` with the count in `SPOTLIGHT_NUM_WORKERS`). Returns `(index, count)`.
pub fn resolve_worker(index: Option<usize>, count: Option<usize>, env: impl Fn(&str) -> Option<String>) -> Result<(usize, usize)> {
    let num = |var: &str| -> Result<Option<usize>> {
        env(var).map(|v| v.trim().parse::<usize>().map_err(|_| Error::Config(format!("environment variable {var}={v:?} is not a non-negative integer")))).transpose()
    };
    let (i, n) = match (index, count) {
        (Some(i), Some(n)) => (i, n),
        (None, None) => {
            if let (Some(id), Some(n)) = (num("SLURM_ARRAY_TASK_ID")?, num("SLURM_ARRAY_TASK_COUNT")?) {
                let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
                (id.checked_sub(min).ok_or_else(|| Error::Config(format!("SLURM_ARRAY_TASK_ID {id} < SLURM_ARRAY_TASK_MIN {min}")))?, n)
            } else if let Some(id) = num("JOB_COMPLETION_INDEX")? {
                let n = num("SPOTLIGHT_NUM_WORKERS")?.ok_or_else(|| Error::Config("JOB_COMPLETION_INDEX is set but SPOTLIGHT_NUM_WORKERS (the job's completions) is not".into()))?;
                (id, n)
            } else {
                (0, 1)
            }
        }
        _ => return Err(Error::Config("--worker-index and --num-workers go together".into())),
    };
    if n == 0 || i >= n {
        return Err(Error::Config(format!("worker index {i} is not in 0..{n}")));
    }
    Ok((i, n))
}

/// A record that was skipped under `--on-error skip`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Skipped {
    pub file: String,
    pub offset: u64,
    pub reason: String,
}

/// What a run did (`--json` prints this).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IngestReport {
    pub dataset: String,
    pub version: String,
    pub adapter: String,
    pub split: String,
    pub source: String,
    pub out: String,
    pub worker_index: usize,
    pub num_workers: usize,
    /// Shards this worker was responsible for.
    pub shards_planned: usize,
    /// Shards written by this run.
    pub shards_written: usize,
    /// Shards found finished (their `_done` record exists) and left alone.
    pub shards_resumed: usize,
    /// Episodes / frames / output bytes over the planned shards (written + resumed).
    pub episodes: u64,
    pub frames: u64,
    pub bytes_out: u64,
    /// Source bytes read by this run.
    pub bytes_in: u64,
    pub skipped: Vec<Skipped>,
    pub seconds: f64,
    /// The manifest written (relative to `out`).
    pub manifest: String,
}

/// Progress callbacks (the CLI drives a progress bar with them). Called from worker threads.
pub trait Observer: Sync {
    fn start(&self, _shards: usize, _episodes: u64) {}
    fn episode(&self, _frames: u64, _bytes_in: u64) {}
    fn shard_done(&self, _resumed: bool) {}
}

/// No progress output.
pub struct Quiet;
impl Observer for Quiet {}

/// One output shard to produce.
struct Job {
    index: usize,
    rel: String,
    source_file: String,
    first_index: u64,
    /// Episodes (records / images) to take from it.
    take: u64,
    /// Records the source claims (RLDS) — checked when the whole shard is read.
    expected: u64,
    items: Items,
}

enum Items {
    Rlds,
    Images(Vec<String>),
}

/// Everything a worker thread needs, shared.
struct Ctx<'a> {
    cfg: &'a IngestConfig,
    src: Location,
    out: Location,
    info: ShardInfo,
    spec: Option<FeaturesSpec>,
    adapter: Option<Adapter>,
    observer: &'a dyn Observer,
    cancel: AtomicBool,
    skipped: Mutex<Vec<Skipped>>,
    bytes_in: std::sync::atomic::AtomicU64,
}

struct ShardResult {
    entry: Option<ShardEntry>,
    resumed: bool,
}

/// Runs the job.
pub fn run(cfg: &IngestConfig, observer: &dyn Observer) -> Result<IngestReport> {
    let started = Instant::now();
    if cfg.num_workers == 0 || cfg.worker_index >= cfg.num_workers {
        return Err(Error::Config(format!("worker index {} is not in 0..{}", cfg.worker_index, cfg.num_workers)));
    }
    let src = Location::parse(&cfg.source)?;
    let out = Location::parse(&cfg.out)?;
    let forced = cfg.adapter.as_deref().map(AdapterKind::parse).transpose()?;
    let is_rlds = forced != Some(AdapterKind::Images) && src.exists("dataset_info.json")?;
    let (ctx, jobs) = if is_rlds { plan_rlds(cfg, src, out, forced, observer)? } else { plan_images(cfg, src, out, forced, observer)? };
    let mine: Vec<Job> = jobs.into_iter().filter(|j| j.index % cfg.num_workers == cfg.worker_index).collect();
    observer.start(mine.len(), mine.iter().map(|j| j.take).sum());
    let pool = rayon::ThreadPoolBuilder::new().num_threads(cfg.workers).build().map_err(|e| Error::Config(format!("thread pool: {e}")))?;
    let results: Vec<Result<ShardResult>> = pool.install(|| mine.par_iter().map(|job| run_job(&ctx, job)).collect());
    // Report the first real failure in shard order (others may only have been cancelled because of it).
    let mut entries = Vec::new();
    let (mut written, mut resumed) = (0, 0);
    let mut first_err = None;
    for r in results {
        match r {
            Ok(ShardResult { entry, resumed: was_resumed }) => {
                if let Some(e) = entry {
                    if was_resumed { resumed += 1 } else { written += 1 }
                    entries.push(e);
                }
            }
            Err(Error::Cancelled) => {}
            Err(e) => {
                first_err.get_or_insert(e);
            }
        }
    }
    if let Some(e) = first_err {
        return Err(e);
    }
    let manifest = write_manifest(&ctx, &entries)?;
    Ok(IngestReport {
        dataset: ctx.info.dataset.clone(),
        version: ctx.info.source.version.clone(),
        adapter: ctx.info.adapter.clone(),
        split: ctx.info.split.clone(),
        source: ctx.src.url().to_string(),
        out: ctx.out.url().to_string(),
        worker_index: cfg.worker_index,
        num_workers: cfg.num_workers,
        shards_planned: mine.len(),
        shards_written: written,
        shards_resumed: resumed,
        episodes: entries.iter().map(|e| e.episodes).sum(),
        frames: entries.iter().map(|e| e.frames).sum(),
        bytes_out: entries.iter().map(|e| e.bytes).sum(),
        bytes_in: ctx.bytes_in.load(Ordering::Relaxed),
        skipped: ctx.skipped.into_inner().unwrap_or_else(|p| p.into_inner()),
        seconds: started.elapsed().as_secs_f64(),
        manifest,
    })
}

fn out_rel(dataset: &str, split: &str, i: usize, n: usize) -> String {
    format!("{dataset}/{split}/{dataset}-{split}-{i:05}-of-{n:05}.parquet")
}

fn plan_rlds<'a>(cfg: &'a IngestConfig, src: Location, out: Location, forced: Option<AdapterKind>, observer: &'a dyn Observer) -> Result<(Ctx<'a>, Vec<Job>)> {
    let info_url = src.url_of("dataset_info.json");
    let info = DatasetInfo::parse(&info_url, &src.get("dataset_info.json")?)?;
    let features_url = src.url_of("features.json");
    let spec = FeaturesSpec::parse(&features_url, &src.get("features.json")?)?;
    let kind = match forced {
        Some(k) => k,
        None => AdapterKind::for_dataset(&info.name).ok_or_else(|| {
            Error::Config(format!("{info_url}: no adapter knows dataset `{}`; pass --adapter droid|bridge|bridge_oxe|fractal", info.name))
        })?,
    };
    let adapter = Adapter::new(kind, &info.name, &spec, &features_url, cfg.cameras.as_deref())?;
    let split = info.split(&cfg.split).ok_or_else(|| {
        let names: Vec<&str> = info.splits.iter().map(|s| s.name.as_str()).collect();
        Error::Config(format!("{info_url}: no split `{}` (splits: {})", cfg.split, names.join(", ")))
    })?;
    let files = info.shard_files(split).map_err(|e| Error::metadata(&info_url, e))?;
    let n = files.len();
    let mut jobs = Vec::new();
    let mut first = 0u64;
    for (i, (file, &len)) in files.into_iter().zip(&split.shard_lengths).enumerate() {
        let take = match cfg.max_episodes {
            Some(max) => len.min(max.saturating_sub(first)),
            None => len,
        };
        if take > 0 {
            jobs.push(Job { index: i, rel: out_rel(&info.name, &split.name, i, n), source_file: file, first_index: first, take, expected: len, items: Items::Rlds });
        }
        first += len;
    }
    let shard_info = ShardInfo {
        dataset: info.name.clone(),
        split: split.name.clone(),
        adapter: kind.name().into(),
        fps: kind.fps(),
        source: SourceInfo { url: src.url().to_string(), name: info.name.clone(), version: info.version.clone() },
        source_file: String::new(),
        weight: cfg.weight,
    };
    Ok((ctx(cfg, src, out, shard_info, Some(spec), Some(adapter), observer), jobs))
}

fn plan_images<'a>(cfg: &'a IngestConfig, src: Location, out: Location, forced: Option<AdapterKind>, observer: &'a dyn Observer) -> Result<(Ctx<'a>, Vec<Job>)> {
    if forced.is_some_and(|k| k != AdapterKind::Images) {
        return Err(Error::Config(format!("{}: no dataset_info.json here, so not a TFDS version directory", src.url())));
    }
    if let Some(c) = &cfg.cameras {
        crate::adapters::select_cameras(&[crate::adapters::images::CAMERA.to_string()], Some(c))?;
    }
    let files: Vec<String> = src.list("")?.into_iter().map(|o| o.path).filter(|p| is_image_path(p)).collect();
    if files.is_empty() {
        return Err(Error::Config(format!("{}: neither a TFDS version directory (no dataset_info.json) nor a folder of .jpg/.png images", src.url())));
    }
    let dataset = match &cfg.dataset_name {
        Some(d) => d.clone(),
        None => src.url().trim_end_matches('/').rsplit('/').next().unwrap_or("images").to_string(),
    };
    if dataset.is_empty() || dataset.contains(['/', '\\']) {
        return Err(Error::Config(format!("bad dataset name `{dataset}` (use --dataset-name)")));
    }
    let per = cfg.images_per_shard.max(1);
    let total = match cfg.max_episodes {
        Some(m) => files.len().min(usize::try_from(m).unwrap_or(usize::MAX)),
        None => files.len(),
    };
    let chunks: Vec<&[String]> = files[..total].chunks(per).collect();
    let n = files.len().div_ceil(per);
    let jobs = chunks
        .into_iter()
        .enumerate()
        .map(|(i, c)| Job {
            index: i,
            rel: out_rel(&dataset, &cfg.split, i, n),
            source_file: c.first().cloned().unwrap_or_default(),
            first_index: (i * per) as u64,
            take: c.len() as u64,
            expected: c.len() as u64,
            items: Items::Images(c.to_vec()),
        })
        .collect();
    let shard_info = ShardInfo {
        dataset: dataset.clone(),
        split: cfg.split.clone(),
        adapter: AdapterKind::Images.name().into(),
        fps: AdapterKind::Images.fps(),
        source: SourceInfo { url: src.url().to_string(), name: dataset, version: String::new() },
        source_file: String::new(),
        weight: cfg.weight,
    };
    Ok((ctx(cfg, src, out, shard_info, None, None, observer), jobs))
}

fn ctx<'a>(cfg: &'a IngestConfig, src: Location, out: Location, info: ShardInfo, spec: Option<FeaturesSpec>, adapter: Option<Adapter>, observer: &'a dyn Observer) -> Ctx<'a> {
    Ctx { cfg, src, out, info, spec, adapter, observer, cancel: AtomicBool::new(false), skipped: Mutex::new(Vec::new()), bytes_in: Default::default() }
}

fn run_job(ctx: &Ctx, job: &Job) -> Result<ShardResult> {
    if ctx.cancel.load(Ordering::Relaxed) {
        return Err(Error::Cancelled);
    }
    let done = done_path(&job.rel);
    if ctx.out.exists(&done)? && ctx.out.exists(&job.rel)? {
        let record = Manifest::read(&ctx.out, &done)?;
        let entry = record.shards().find(|(_, s)| s.path == job.rel).map(|(_, s)| s.clone());
        ctx.observer.shard_done(true);
        return Ok(ShardResult { entry, resumed: true });
    }
    remove_stale_temps(&ctx.out, &job.rel);
    let result = write_shard(ctx, job);
    if matches!(&result, Err(e) if !matches!(e, Error::Cancelled)) && ctx.cfg.on_error == OnError::Fail {
        ctx.cancel.store(true, Ordering::Relaxed);
    }
    ctx.observer.shard_done(false);
    result.map(|entry| ShardResult { entry, resumed: false })
}

/// Handles a record-level failure per policy: `Ok(())` means "skipped, go on".
fn policy(ctx: &Ctx, e: Error) -> Result<()> {
    if ctx.cfg.on_error == OnError::Skip && e.is_record_level() {
        let (file, offset, reason) = match &e {
            Error::Record { file, offset, reason } | Error::Episode { file, offset, reason } => (file.clone(), *offset, reason.clone()),
            other => (String::new(), 0, other.to_string()),
        };
        tracing::warn!("skipped: {e}");
        ctx.skipped.lock().unwrap_or_else(|p| p.into_inner()).push(Skipped { file, offset, reason });
        return Ok(());
    }
    Err(e)
}

fn write_shard(ctx: &Ctx, job: &Job) -> Result<Option<ShardEntry>> {
    let info = ShardInfo { source_file: job.source_file.clone(), ..ctx.info.clone() };
    let mut writer = ShardWriter::create(&ctx.out, &job.rel, info, WriterOptions::default())?;
    let mut resizer = Resizer::new();
    let mut emit = |ep: std::result::Result<Episode, DecodeError>, file: &str, offset: u64, bytes: u64| -> Result<()> {
        ctx.bytes_in.fetch_add(bytes, Ordering::Relaxed);
        let ep = ep.and_then(|ep| resize(ep, ctx.cfg.resize.as_ref(), &mut resizer)).map_err(|e| e.at(file, offset));
        match ep {
            Ok(ep) => {
                ctx.observer.episode(ep.len() as u64, bytes);
                match writer.write_episode(&ep) {
                    Ok(()) => Ok(()),
                    // An episode the shard cannot take (e.g. a camera missing) is that record's problem.
                    Err(e @ (spotlight_shards::Error::BadEpisode { .. } | spotlight_shards::Error::SchemaMismatch { .. })) => {
                        policy(ctx, Error::Episode { file: file.to_string(), offset, reason: e.to_string() })
                    }
                    Err(e) => Err(e.into()),
                }
            }
            Err(e) => policy(ctx, e),
        }
    };
    match &job.items {
        Items::Rlds => {
            let (spec, adapter) = match (&ctx.spec, &ctx.adapter) {
                (Some(s), Some(a)) => (s, a),
                _ => return Err(Error::Config("internal: RLDS job without features".into())),
            };
            let file = crate::source::open(&ctx.src, &job.source_file)?;
            let mut reader = RecordReader::new(file.reader, file.url.clone(), Some(file.size));
            let mut position = 0u64;
            let mut framing_lost = false;
            while position < job.take {
                if ctx.cancel.load(Ordering::Relaxed) {
                    return Err(Error::Cancelled);
                }
                let Some(rec) = reader.next() else { break };
                let index = job.first_index + position;
                position += 1;
                let rec = match rec {
                    Ok(r) => r,
                    Err(e) => {
                        framing_lost = reader.is_done();
                        policy(ctx, e)?;
                        continue;
                    }
                };
                let bytes = rec.data.len() as u64;
                let ep = Example::parse(rec.data).and_then(|ex| RawEpisode::decode(spec, ex.into_map())).and_then(|raw| adapter.episode(raw, index));
                emit(ep, &file.url, rec.offset, bytes)?;
            }
            // A clean end of file before shardLengths is reached: a truncated shard or wrong metadata.
            if position < job.take && !framing_lost {
                let reason = format!("file ends after {position} records; dataset_info.json shardLengths says {}", job.expected);
                policy(ctx, Error::Record { file: file.url.clone(), offset: reader.offset(), reason })?;
            }
        }
        Items::Images(files) => {
            for (k, path) in files.iter().enumerate() {
                if ctx.cancel.load(Ordering::Relaxed) {
                    return Err(Error::Cancelled);
                }
                let url = ctx.src.url_of(path);
                let bytes = ctx.src.get(path)?;
                let n = bytes.len() as u64;
                emit(image_episode(&ctx.info.dataset, job.first_index + k as u64, path, bytes), &url, 0, n)?;
            }
        }
    }
    if writer.episodes() == 0 {
        // Everything was skipped: there is no schema to write, and dropping the writer leaves nothing.
        tracing::warn!("{}: every record was skipped; no shard written", job.rel);
        return Ok(None);
    }
    Ok(Some(writer.finish()?))
}

/// `--resize`: every camera frame re-encoded at the target size (frames of one episode in parallel),
/// masks with nearest neighbour.
fn resize(mut ep: Episode, spec: Option<&ResizeSpec>, resizer: &mut Resizer) -> std::result::Result<Episode, DecodeError> {
    let Some(spec) = spec else { return Ok(ep) };
    for cam in &mut ep.cameras {
        let name = cam.name.clone();
        cam.frames = cam
            .frames
            .par_iter()
            .enumerate()
            .map_init(Resizer::new, |r, (i, f)| {
                spotlight_shards::image::resize_encoded(r, f, spec.width, spec.height, spec.quality)
                    .map(bytes::Bytes::from)
                    .map_err(|e| DecodeError(format!("camera `{name}` step {i}: {e}")))
            })
            .collect::<std::result::Result<_, _>>()?;
    }
    for cam in &mut ep.masks {
        for (i, f) in cam.frames.iter_mut().enumerate() {
            let small = spotlight_shards::image::resize_mask(resizer, f, spec.width, spec.height).map_err(|e| DecodeError(format!("mask `{}` step {i}: {e}", cam.name)))?;
            *f = bytes::Bytes::from(small);
        }
    }
    Ok(ep)
}

/// Temporary files of a previous, killed run of this shard (`.<name>.tmp-<pid>`): nobody else writes
/// this shard (the partition is 1:1), so they are garbage.
fn remove_stale_temps(out: &Location, rel: &str) {
    let Some(dir) = out.local_dir() else { return };
    let path = dir.join(rel);
    let (Some(parent), Some(name)) = (path.parent(), path.file_name().map(|n| n.to_string_lossy().into_owned())) else { return };
    let prefix = format!(".{name}.tmp-");
    let Ok(entries) = std::fs::read_dir(parent) else { return };
    for e in entries.flatten() {
        if e.file_name().to_string_lossy().starts_with(&prefix) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Writes `manifest.json` (single worker: rebuilt from every `_done` record under the root, so earlier
/// runs of other datasets/splits stay listed) or `manifest.worker-I-of-N.json` (this worker's shards).
fn write_manifest(ctx: &Ctx, entries: &[ShardEntry]) -> Result<String> {
    if ctx.cfg.num_workers == 1 {
        let m = Manifest::from_done_records(&ctx.out)?;
        m.write(&ctx.out, MANIFEST_FILE)?;
        return Ok(MANIFEST_FILE.to_string());
    }
    let parts = entries
        .iter()
        .map(|e| {
            let p = done_path(&e.path);
            Ok((ctx.out.url_of(&p), Manifest::read(&ctx.out, &p)?))
        })
        .collect::<Result<Vec<_>>>()?;
    let m = Manifest::merge(parts)?;
    let name = format!("manifest.worker-{}-of-{}.json", ctx.cfg.worker_index, ctx.cfg.num_workers);
    m.write(&ctx.out, &name)?;
    Ok(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let m: std::collections::HashMap<String, String> = pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn worker_position_from_flags_and_schedulers() {
        assert_eq!(resolve_worker(Some(2), Some(4), env(&[("SLURM_ARRAY_TASK_ID", "1")])).unwrap(), (2, 4));
        assert_eq!(resolve_worker(None, None, env(&[])).unwrap(), (0, 1));
        assert_eq!(resolve_worker(None, None, env(&[("SLURM_ARRAY_TASK_ID", "5"), ("SLURM_ARRAY_TASK_COUNT", "4"), ("SLURM_ARRAY_TASK_MIN", "3")])).unwrap(), (2, 4));
        assert_eq!(resolve_worker(None, None, env(&[("JOB_COMPLETION_INDEX", "3"), ("SPOTLIGHT_NUM_WORKERS", "8")])).unwrap(), (3, 8));
        assert!(resolve_worker(None, None, env(&[("JOB_COMPLETION_INDEX", "3")])).unwrap_err().to_string().contains("SPOTLIGHT_NUM_WORKERS"));
        assert!(resolve_worker(Some(4), Some(4), env(&[])).unwrap_err().to_string().contains("not in 0..4"));
        assert!(resolve_worker(Some(1), None, env(&[])).is_err());
    }

    #[test]
    fn resize_spec_parsing() {
        assert_eq!(ResizeSpec::parse("224x160", 90).unwrap(), ResizeSpec { height: 224, width: 160, quality: 90 });
        assert!(ResizeSpec::parse("224", 90).unwrap_err().to_string().contains("not HxW"));
        assert!(ResizeSpec::parse("0x5", 90).is_err());
    }
}
