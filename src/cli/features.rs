//! `spotlight features` (frozen-feature cache), `spotlight embed` (single images) and
//! `spotlight bench backbone`.
use anyhow::Context;
use clap::Args as ClapArgs;
use spotlight_pretrain::backbone::preprocess::Crop;
use spotlight_pretrain::backbone::{Dinov2, Interpolation, Layer, LoadOptions, st_io};
use spotlight_pretrain::features::{self, CacheDtype, FeatureConfig};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Flags shared by every command that loads a backbone.
#[derive(ClapArgs, Debug, Clone)]
pub struct BackboneFlags {
    /// Checkpoint: a `.pth` / `.safetensors` file, a `save_pretrained` directory, or an HF hub id
    /// (`facebook/dinov2-base[@rev]`) found in the local HF cache.
    #[arg(long)]
    backbone: String,
    /// `cpu`, `cuda`, `cuda:N`; default: CUDA when available.
    #[arg(long)]
    device: Option<String>,
    /// Weight/activation dtype: `f32`, or `bf16` (CUDA only).
    #[arg(long, default_value = "f32")]
    precision: String,
    /// Position-embedding rule off the native 518 px grid: `official` (+0.1 offset, no antialias),
    /// `antialias` (timm / videosaur / register models), `bicubic` (HF Dinov2Model). Default: the
    /// official rule for the checkpoint (antialias for register models).
    #[arg(long)]
    interpolation: Option<String>,
}

impl BackboneFlags {
    fn load(&self) -> anyhow::Result<Dinov2> {
        let device = parse_device(self.device.as_deref())?;
        let kind = match self.precision.as_str() {
            "f32" => tch::Kind::Float,
            "bf16" => tch::Kind::BFloat16,
            p => anyhow::bail!("--precision {p}: expected f32 | bf16"),
        };
        let interpolation = self.interpolation.as_deref().map(str::parse::<Interpolation>).transpose()?;
        let opts = LoadOptions { device, kind, config: None, interpolation };
        Dinov2::load_with(&self.backbone, &opts).with_context(|| format!("loading backbone `{}`", self.backbone))
    }
}

fn parse_device(s: Option<&str>) -> anyhow::Result<tch::Device> {
    Ok(match s {
        None => tch::Device::cuda_if_available(),
        Some("cpu") => tch::Device::Cpu,
        Some("cuda") => tch::Device::Cuda(0),
        Some(d) => match d.strip_prefix("cuda:").and_then(|n| n.parse().ok()) {
            Some(n) => tch::Device::Cuda(n),
            None => anyhow::bail!("--device {d}: expected cpu | cuda | cuda:N"),
        },
    })
}

fn parse_crop(s: &str) -> anyhow::Result<Crop> {
    Ok(match s {
        "center" => Crop::Center,
        "hf-center" => Crop::HfCenter,
        "stretch" => Crop::Stretch,
        _ => anyhow::bail!("--crop {s}: expected center | hf-center | stretch"),
    })
}

#[derive(ClapArgs)]
pub struct Args {
    #[command(flatten)]
    model: BackboneFlags,
    /// Shard root holding manifest.json: a path, file://, gs://, s3:// or http(s):// URL.
    #[arg(long)]
    shards: String,
    /// Output cache root (features.json + safetensors chunks); rerunning resumes.
    #[arg(long)]
    out: PathBuf,
    /// Square input size in pixels.
    #[arg(long, default_value_t = 224)]
    resolution: i64,
    /// `prenorm` (what DINOSAUR reconstructs) or `normed`.
    #[arg(long, default_value = "prenorm")]
    layer: String,
    /// Stored dtype: `f16` or `f32`.
    #[arg(long, default_value = "f16")]
    dtype: String,
    /// Frames per backbone forward.
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// Resize/crop: `center` (short side → resolution, central crop), `hf-center`, `stretch`.
    #[arg(long, default_value = "center")]
    crop: String,
    /// Target frames per chunk file (whole episodes).
    #[arg(long, default_value_t = 256)]
    chunk_frames: usize,
    /// Only these cameras (repeatable); default all.
    #[arg(long = "camera")]
    cameras: Vec<String>,
    /// Also store the last block's attention keys (to train with the temporal-similarity loss from the cache).
    #[arg(long)]
    keys: bool,
}

pub fn run(a: Args) -> super::Exit {
    let cfg = FeatureConfig {
        backbone: a.model.backbone.clone(),
        resolution: a.resolution,
        layer: a.layer.parse()?,
        dtype: a.dtype.parse::<CacheDtype>()?,
        batch: a.batch,
        crop: parse_crop(&a.crop)?,
        chunk_frames: a.chunk_frames,
        cameras: a.cameras,
        keys: a.keys,
    };
    let shards = spotlight_shards::Location::parse(&a.shards)?;
    let model = a.model.load()?;
    let t0 = Instant::now();
    let s = features::build(&cfg, &model, &shards, &a.out).with_context(|| format!("feature cache {}", a.out.display()))?;
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "features: {} frames in {} chunks ({} written, {} already done) → {}; computed {} frames in {secs:.1}s ({:.1} frames/s)",
        s.frames_total,
        s.chunks_written + s.chunks_skipped,
        s.chunks_written,
        s.chunks_skipped,
        a.out.display(),
        s.frames_computed,
        s.frames_computed as f64 / secs.max(1e-9)
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(ClapArgs)]
pub struct EmbedArgs {
    #[command(flatten)]
    model: BackboneFlags,
    /// Image files (JPEG/PNG).
    #[arg(long, num_args = 1.., required = true)]
    images: Vec<PathBuf>,
    /// Output safetensors: `features` [N, P, D] and `cls` [N, D] (f32).
    #[arg(long)]
    out: PathBuf,
    /// Square input size in pixels (518 = native grid, no interpolation).
    #[arg(long, default_value_t = 224)]
    resolution: i64,
    /// `prenorm` or `normed`.
    #[arg(long, default_value = "prenorm")]
    layer: String,
    /// Resize/crop: `center`, `hf-center`, `stretch`.
    #[arg(long, default_value = "center")]
    crop: String,
}

pub fn run_embed(a: EmbedArgs) -> super::Exit {
    let layer: Layer = a.layer.parse()?;
    let model = a.model.load()?;
    let (feats, cls) = features::embed_files(&model, &a.images, a.resolution, parse_crop(&a.crop)?, layer)?;
    let meta = std::collections::HashMap::from([
        ("backbone".to_string(), a.model.backbone.clone()),
        ("resolution".to_string(), a.resolution.to_string()),
        ("layer".to_string(), a.layer.clone()),
        ("interpolation".to_string(), format!("{:?}", model.config().interpolation).to_lowercase()),
    ]);
    st_io::write(&a.out, &[("features", &feats), ("cls", &cls)], meta)?;
    println!("embed: {} images → {} features {:?}, cls {:?}", a.images.len(), a.out.display(), feats.size(), cls.size());
    Ok(ExitCode::SUCCESS)
}

#[derive(ClapArgs)]
pub struct BenchArgs {
    /// Models to time: presets `vits14`, `vitb14` (random weights; speed does not depend on values).
    #[arg(long, num_args = 1.., default_values_t = ["vits14".to_string(), "vitb14".to_string()])]
    models: Vec<String>,
    /// Input size in pixels.
    #[arg(long, default_value_t = 224)]
    resolution: i64,
    /// Images per forward.
    #[arg(long, default_value_t = 8)]
    batch: i64,
    /// Timed forwards per model (after one warm-up).
    #[arg(long, default_value_t = 3)]
    iters: usize,
    /// `cpu` or `cuda[:N]`.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// `f32` or `bf16` (CUDA).
    #[arg(long, default_value = "f32")]
    precision: String,
    /// Peak FLOP/s of the device in TFLOP/s (e.g. 989 for H100 SXM dense bf16): adds an MFU column.
    #[arg(long)]
    peak_tflops: Option<f64>,
    /// Python with torch for the PyTorch-eager reference run (default: $VIRTUAL_ENV/bin/python or
    /// .venv/bin/python); `none` skips the reference.
    #[arg(long)]
    python: Option<String>,
}

pub fn run_bench(a: BenchArgs) -> super::Exit {
    let device = parse_device(Some(&a.device))?;
    let bf16 = match a.precision.as_str() {
        "f32" => false,
        "bf16" => true,
        p => anyhow::bail!("--precision {p}: expected f32 | bf16"),
    };
    let threads = tch::get_num_threads();
    let opts = spotlight_pretrain::backbone::bench::BenchOptions {
        resolution: a.resolution,
        batch: a.batch,
        iters: a.iters,
        device,
        bf16,
        threads,
    };
    let python = a.python.clone().or_else(default_python);
    println!("bench backbone: {}px, batch {}, {} iters, device {:?}, {} threads, {}", a.resolution, a.batch, a.iters, device, threads, a.precision);
    println!("{:<8} {:>12} {:>15} {:>8} {:>10} {:>6}", "model", "spotlight/s", "pytorch-eager/s", "ratio", "GFLOP/s", "MFU");
    for name in &a.models {
        let r = spotlight_pretrain::backbone::bench::run(name, &opts, python.as_deref().filter(|p| *p != "none"))?;
        let reference = r.reference_images_per_s.map_or("-".to_string(), |v| format!("{v:.2}"));
        let ratio = r.reference_images_per_s.map_or("-".to_string(), |v| format!("{:.2}", r.images_per_s / v));
        let mfu = a.peak_tflops.map_or("-".to_string(), |p| format!("{:.1}%", 100.0 * r.gflops_per_s / (p * 1e3)));
        println!("{name:<8} {:>12.2} {reference:>15} {ratio:>8} {:>10.1} {mfu:>6}", r.images_per_s, r.gflops_per_s);
    }
    Ok(ExitCode::SUCCESS)
}

fn default_python() -> Option<String> {
    let venv = std::env::var_os("VIRTUAL_ENV").map(PathBuf::from).unwrap_or_else(|| PathBuf::from(".venv"));
    let p = venv.join("bin").join("python");
    p.is_file().then(|| p.display().to_string())
}
