//! `spotlight ingest` (RLDS / image folder → shard root) and `spotlight bench ingest`.
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use clap::Args as ClapArgs;
use indicatif::{ProgressBar, ProgressStyle};
use spotlight_ingest::bench::{self, BenchConfig};
use spotlight_ingest::pipeline::{self, IngestConfig, Observer, OnError, ResizeSpec};

#[derive(ClapArgs)]
pub struct Args {
    /// TFDS version directory (holding dataset_info.json) or image folder: path, file://, gs://, s3://, http(s)://.
    #[arg(long)]
    source: String,
    /// Output shard root (path or URL).
    #[arg(long)]
    out: String,
    /// Split to convert.
    #[arg(long, default_value = "train")]
    split: String,
    /// Cameras to keep, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    cameras: Option<Vec<String>>,
    /// Re-encode frames at HxW (default: frames pass through byte-for-byte).
    #[arg(long)]
    resize: Option<String>,
    /// JPEG quality for --resize.
    #[arg(long, default_value_t = 95)]
    jpeg_quality: u8,
    /// Stop after this many episodes of the split.
    #[arg(long)]
    max_episodes: Option<u64>,
    /// Worker threads (0 = one per core).
    #[arg(long, default_value_t = 0)]
    workers: usize,
    /// Job-array worker index (also from SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX).
    #[arg(long)]
    worker_index: Option<usize>,
    /// Job-array size (also from SLURM_ARRAY_TASK_COUNT or SPOTLIGHT_NUM_WORKERS).
    #[arg(long)]
    num_workers: Option<usize>,
    /// What to do with a corrupt record: fail (exit non-zero) or skip (count it and go on).
    #[arg(long, value_enum, default_value = "fail")]
    on_error: Policy,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Adapter override: droid, bridge, bridge_oxe, fractal, images (default: by dataset name).
    #[arg(long)]
    adapter: Option<String>,
    /// Image folders: dataset name (default: the folder name).
    #[arg(long)]
    dataset_name: Option<String>,
    /// Image folders: images per output shard.
    #[arg(long, default_value_t = 1000)]
    images_per_shard: usize,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Policy {
    Fail,
    Skip,
}

/// Progress bar: episodes done of planned, frames, source MB/s.
struct Bar {
    bar: ProgressBar,
    frames: AtomicU64,
    bytes: AtomicU64,
    start: Instant,
}

impl Observer for Bar {
    fn start(&self, shards: usize, episodes: u64) {
        self.bar.set_length(episodes);
        self.bar.set_message(format!("{shards} shards"));
    }
    fn episode(&self, frames: u64, bytes_in: u64) {
        let f = self.frames.fetch_add(frames, Ordering::Relaxed) + frames;
        let b = self.bytes.fetch_add(bytes_in, Ordering::Relaxed) + bytes_in;
        let mbs = b as f64 / 1e6 / self.start.elapsed().as_secs_f64().max(1e-9);
        self.bar.inc(1);
        self.bar.set_message(format!("{f} frames, {mbs:.1} MB/s"));
    }
}

pub fn run(a: Args) -> super::Exit {
    let (worker_index, num_workers) = pipeline::resolve_worker(a.worker_index, a.num_workers, |k| std::env::var(k).ok())?;
    let resize = a.resize.as_deref().map(|s| ResizeSpec::parse(s, a.jpeg_quality)).transpose()?;
    let cfg = IngestConfig {
        source: a.source,
        out: a.out,
        split: a.split,
        cameras: a.cameras,
        resize,
        max_episodes: a.max_episodes,
        workers: a.workers,
        worker_index,
        num_workers,
        on_error: match a.on_error {
            Policy::Fail => OnError::Fail,
            Policy::Skip => OnError::Skip,
        },
        adapter: a.adapter,
        dataset_name: a.dataset_name,
        images_per_shard: a.images_per_shard,
        ..IngestConfig::default()
    };
    let style = ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} episodes · {msg}").unwrap_or_else(|_| ProgressStyle::default_bar());
    let bar = Bar { bar: ProgressBar::new(0).with_style(style), frames: AtomicU64::new(0), bytes: AtomicU64::new(0), start: Instant::now() };
    let result = pipeline::run(&cfg, &bar);
    bar.bar.finish_and_clear();
    let r = result?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        let mbs = r.bytes_in as f64 / 1e6 / r.seconds.max(1e-9);
        println!(
            "{} {} ({}) split {}: {} episodes, {} frames in {} shards ({} written, {} already done) → {}/{}",
            r.dataset, r.version, r.adapter, r.split, r.episodes, r.frames, r.shards_planned, r.shards_written, r.shards_resumed, r.out, r.manifest
        );
        println!("  read {:.1} MB at {mbs:.1} MB/s, wrote {:.1} MB, {:.2} s", r.bytes_in as f64 / 1e6, r.bytes_out as f64 / 1e6, r.seconds);
        if !r.skipped.is_empty() {
            println!("  skipped {} records:", r.skipped.len());
            for s in &r.skipped {
                println!("    {} at byte {}: {}", s.file, s.offset, s.reason);
            }
        }
    }
    Ok(std::process::ExitCode::SUCCESS)
}

#[derive(ClapArgs)]
pub struct BenchArgs {
    /// Episodes in the generated benchmark dataset (bridge schema).
    #[arg(long, default_value_t = 24)]
    episodes: usize,
    /// Source frame size HxW (bridge_dataset releases are 256x256).
    #[arg(long, default_value = "256x256")]
    size: String,
    /// Resize target for the resize pass.
    #[arg(long, default_value = "224x224")]
    resize: String,
    /// Print the results as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run_bench(a: BenchArgs) -> super::Exit {
    let (h, w) = a.size.split_once('x').and_then(|(h, w)| Some((h.parse().ok()?, w.parse().ok()?))).ok_or_else(|| anyhow::anyhow!("--size `{}` is not HxW", a.size))?;
    let cfg = BenchConfig { episodes: a.episodes, height: h, width: w, resize: ResizeSpec::parse(&a.resize, 95)? };
    let r = bench::run(&cfg)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!("ingest benchmark, one core, {} frames of {}x{} ({:.1} MB of TFRecord)", r.frames, h, w, r.source_bytes as f64 / 1e6);
        println!("{:<34} {:>12} {:>10} {:>18}", "pass", "frames/s", "MB/s", "vs raw loop");
        for p in &r.passes {
            println!("{:<34} {:>12.0} {:>10.1} {:>17.2}x", p.name, p.frames_per_s, p.mb_per_s, p.ratio_to_raw);
        }
    }
    Ok(std::process::ExitCode::SUCCESS)
}
