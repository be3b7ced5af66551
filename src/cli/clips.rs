//! `spotlight clips sample | dump` and `spotlight bench clips`: thin wrappers over `spotlight_shards::loader`.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use spotlight_shards::Location;
use spotlight_shards::loader::{self, ClipLoader, ClipStream, CropMode, LoaderConfig, OutputKind, Subset};
use spotlight_shards::mixture::Mixture;

#[derive(Subcommand)]
pub enum Command {
    /// Print the clips the loader would draw (dataset, episode, camera, frame indices), one per line.
    Sample(SampleArgs),
    /// Write clips as PNG strips (and GIFs) exactly as the trainer sees them, masks overlaid when present.
    Dump(DumpArgs),
}

/// Where the clips come from and how they are drawn (flags override `--config`).
#[derive(Args)]
pub struct LoaderArgs {
    /// Shard roots (directories or URLs holding manifest.json).
    #[arg(long, required = true, num_args = 1..)]
    shards: Vec<String>,
    /// Mixture TOML (configs/mixtures/*.toml); default: the manifests' weights.
    #[arg(long)]
    mixture: Option<PathBuf>,
    /// Loader config TOML (a `LoaderConfig`); the flags below override its fields.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Frames per clip.
    #[arg(long)]
    clip_len: Option<usize>,
    /// Target frame rate in Hz (frame-stride resampling).
    #[arg(long)]
    fps: Option<f32>,
    /// Seed of every random choice.
    #[arg(long)]
    seed: Option<u64>,
    /// Output size in pixels (square).
    #[arg(long)]
    resolution: Option<u32>,
    /// Shard split to read.
    #[arg(long)]
    split: Option<String>,
    /// Camera(s) of a dataset, `DATASET=CAM[,CAM…]` (repeatable).
    #[arg(long = "camera", value_name = "DATASET=CAMS")]
    cameras: Vec<String>,
    /// Return ground-truth masks.
    #[arg(long)]
    masks: bool,
    /// Random crops and this flip probability (training augmentation).
    #[arg(long)]
    augment: Option<f64>,
    /// Data-parallel rank and world size, `R/W`.
    #[arg(long)]
    rank: Option<String>,
    /// Decode threads (0 = one per core).
    #[arg(long)]
    threads: Option<usize>,
    /// Episodes held out (fraction) and which side to read: train, holdout or all.
    #[arg(long)]
    holdout: Option<f64>,
    #[arg(long, value_parser = ["train", "holdout", "all"])]
    subset: Option<String>,
}

#[derive(Args)]
pub struct SampleArgs {
    #[command(flatten)]
    loader: LoaderArgs,
    /// Number of clips to draw.
    #[arg(long, default_value_t = 16)]
    clips: usize,
    /// One JSON object per line instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct DumpArgs {
    #[command(flatten)]
    loader: LoaderArgs,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Number of clips to write.
    #[arg(long, default_value_t = 8)]
    clips: usize,
    /// Also write an animated GIF per clip.
    #[arg(long)]
    gif: bool,
}

#[derive(Args)]
pub struct BenchArgs {
    #[command(flatten)]
    loader: LoaderArgs,
    /// Clips to load (rounded up to whole batches).
    #[arg(long, default_value_t = 256)]
    clips: usize,
    /// Clips per batch.
    #[arg(long, default_value_t = 32)]
    batch_size: usize,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

impl LoaderArgs {
    fn resolve(&self) -> anyhow::Result<(LoaderConfig, Vec<Location>, Option<Mixture>)> {
        let mut c: LoaderConfig = match &self.config {
            Some(p) => LoaderConfig::load(p)?,
            None => LoaderConfig::default(),
        };
        set(&mut c.clip_len, self.clip_len);
        set(&mut c.seed, self.seed);
        set(&mut c.resolution, self.resolution);
        set(&mut c.split, self.split.clone());
        set(&mut c.threads, self.threads);
        set(&mut c.holdout_fraction, self.holdout);
        if self.fps.is_some() {
            c.fps = self.fps;
        }
        c.with_masks |= self.masks;
        if let Some(p) = self.augment {
            (c.crop, c.hflip_prob) = (CropMode::Random, p);
        }
        if let Some(rw) = &self.rank {
            let (r, w) = rw.split_once('/').and_then(|(r, w)| Some((r.parse().ok()?, w.parse().ok()?)))
                .with_context(|| format!("--rank `{rw}` is not R/W"))?;
            (c.rank, c.world_size) = (r, w);
        }
        if let Some(s) = &self.subset {
            c.subset = match s.as_str() { "holdout" => Subset::Holdout, "all" => Subset::All, _ => Subset::Train };
        }
        for spec in &self.cameras {
            let (d, cams) = spec.split_once('=').with_context(|| format!("--camera `{spec}` is not DATASET=CAM[,CAM…]"))?;
            c.cameras.insert(d.to_string(), cams.split(',').map(str::to_string).collect());
        }
        let roots = self.shards.iter().map(|s| Location::parse(s).with_context(|| format!("opening {s}"))).collect::<anyhow::Result<_>>()?;
        let mixture = self.mixture.as_ref().map(Mixture::load).transpose()?;
        Ok((c, roots, mixture))
    }
}

fn set<T>(field: &mut T, value: Option<T>) {
    if let Some(v) = value {
        *field = v;
    }
}

/// Prints to stdout; a closed pipe (`| head`) ends output quietly.
fn emit(text: &str) -> anyhow::Result<bool> {
    match writeln!(std::io::stdout().lock(), "{text}") {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(false),
        other => other.map(|_| true).map_err(Into::into),
    }
}

fn describe(plans: &[loader::DatasetPlan]) {
    for p in plans {
        let note = p.note.as_deref().map(|n| format!(" ({n})")).unwrap_or_default();
        eprintln!(
            "{}: p={:.4} {} episodes, stride {} → {} Hz{note}, cameras {}",
            p.name, p.probability, p.episodes, p.stride, p.fps, p.cameras.join(",")
        );
    }
}

pub fn run(cmd: Command) -> super::Exit {
    match cmd {
        Command::Sample(a) => {
            let (cfg, roots, mixture) = a.loader.resolve()?;
            let mut stream = ClipStream::new(&cfg, &roots, mixture.as_ref(), None)?;
            describe(stream.datasets());
            for _ in 0..a.clips {
                let c = stream.next_clip();
                let line = if a.json {
                    serde_json::to_string(&c)?
                } else {
                    let frames: Vec<String> = c.frame_indices.iter().map(u64::to_string).collect();
                    format!("{}\t{}\t{}\t{}", c.dataset, c.episode_index, c.camera, frames.join(","))
                };
                if !emit(&line)? {
                    break;
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Dump(a) => {
            let (mut cfg, roots, mixture) = a.loader.resolve()?;
            cfg.output = OutputKind::U8;
            cfg.batch_size = a.clips.max(1);
            let mut loader = ClipLoader::new(cfg, &roots, mixture.as_ref())?;
            describe(loader.datasets());
            let batch = loader.next_batch().context("the loader produced no batch")??;
            let written = loader::dump::write_batch(&batch, &a.out, a.gif)?;
            for (m, chunk) in batch.meta.iter().zip(written.chunks(if a.gif { 2 } else { 1 })) {
                let frames: Vec<String> = m.frame_indices.iter().map(u64::to_string).collect();
                emit(&format!("{}\t{} episode {} {} frames {}", chunk[0].display(), m.dataset, m.episode_index, m.camera, frames.join(",")))?;
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Peak resident memory of this process (VmHWM), Linux only.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 = status.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

pub fn run_bench(a: BenchArgs) -> super::Exit {
    let (mut cfg, roots, mixture) = a.loader.resolve()?;
    cfg.batch_size = a.batch_size;
    let r = loader::bench::bench(&cfg, &roots, mixture.as_ref(), a.clips)?;
    let rss = peak_rss_mib();
    if a.json {
        let mut v = serde_json::to_value(&r)?;
        v["peak_rss_mib"] = serde_json::json!(rss);
        emit(&serde_json::to_string_pretty(&v)?)?;
    } else {
        emit(&format!("clip loader: {} clips × {} frames at {}², {} threads", r.clips, r.frames / r.clips.max(1), r.resolution, r.threads))?;
        emit(&format!("  loader: {:8.1} clips/s  {:8.1} frames/s  {:8.1} frames/s/core", r.loader_clips_per_s, r.loader_frames_per_s, r.loader_frames_per_s_per_core))?;
        emit(&format!("  floor (decode+resize, 1 thread, frames in memory): {:8.1} frames/s", r.floor_frames_per_s))?;
        emit(&format!("  ratio loader/core ÷ floor: {:.2}", r.ratio_to_floor))?;
        emit(&format!("  read {:.1} MB from storage for {:.1} MB of encoded frames", r.loader_bytes_read as f64 / 1e6, r.encoded_bytes as f64 / 1e6))?;
        emit(&format!("  peak RSS: {}", rss.map_or("n/a".into(), |m| format!("{m:.0} MiB"))))?;
    }
    Ok(ExitCode::SUCCESS)
}
