//! `spotlight export` (run → export directory) and `spotlight encode` (pixels → slots + masks).
use anyhow::Context;
use clap::Args as ClapArgs;
use spotlight_pretrain::export::{self, Encoder, inputs};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(ClapArgs)]
pub struct Args {
    /// Run directory (its newest checkpoint is exported) or one checkpoint directory.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Export directory to write (encoder.safetensors, config.json, README.md).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing export directory.
    #[arg(long)]
    pub overwrite: bool,
}

pub fn run(a: Args) -> super::Exit {
    let s = export::export_run(&a.checkpoint, &a.out, a.overwrite).with_context(|| format!("exporting {}", a.checkpoint.display()))?;
    println!("wrote {} ({} tensors, {:.1} MB, step {}, sha256 {})", s.dir.display(), s.tensors, s.bytes as f64 / 1e6, s.steps, &s.sha256[..12]);
    println!("python: import spotlight_encoder; slots, masks = spotlight_encoder.load(\"{}\").encode(frames)", s.dir.display());
    Ok(ExitCode::SUCCESS)
}

#[derive(ClapArgs)]
#[command(group = clap::ArgGroup::new("input").required(true).args(["images", "video", "shards"]))]
pub struct EncodeArgs {
    /// A run directory, checkpoint directory, or export directory.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Single images (each one clip of T = 1).
    #[arg(long, num_args = 1..)]
    pub images: Vec<PathBuf>,
    /// The frames of one video, in order (one clip of T = number of files).
    #[arg(long, num_args = 1..)]
    pub video: Vec<PathBuf>,
    /// A shard root: the first --clip-len frames of up to --max-clips episodes.
    #[arg(long)]
    pub shards: Option<String>,
    /// Camera to read from shards (default: the first camera of each episode).
    #[arg(long)]
    pub camera: Option<String>,
    /// Frames per clip for --shards.
    #[arg(long, default_value_t = 4)]
    pub clip_len: usize,
    /// Episodes to encode for --shards.
    #[arg(long, default_value_t = 8)]
    pub max_clips: usize,
    /// Output safetensors: slots (B,T,K,D), masks and sa_masks (B,T,K,h,w), init_noise (B,K,D).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of slots K (default: the trained K).
    #[arg(long)]
    pub num_slots: Option<i64>,
    /// Seed of the initial-slot noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also write mask overlays (encode.png, encode.gif) into this directory.
    #[arg(long)]
    pub overlays: Option<PathBuf>,
    /// Clips per forward pass (memory bound; results do not depend on it beyond float rounding).
    #[arg(long, default_value_t = 8)]
    pub batch: i64,
    /// `cpu` or `cuda`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

pub fn run_encode(a: EncodeArgs) -> super::Exit {
    let device = super::pretrain::parse_device(&a.device)?;
    let encoder = Encoder::open(&a.checkpoint, device).with_context(|| format!("loading {}", a.checkpoint.display()))?;
    let spec = encoder.spec();
    let res = spec.input.resolution;
    let (frames, labels) = if !a.images.is_empty() {
        (inputs::load_images(&a.images, res)?.unsqueeze(1), a.images.iter().map(|p| p.display().to_string()).collect())
    } else if !a.video.is_empty() {
        (inputs::load_images(&a.video, res)?.unsqueeze(0), vec![a.video.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(",")])
    } else {
        let root = a.shards.as_deref().unwrap_or_default();
        inputs::load_shard_clips(root, a.camera.as_deref(), a.clip_len, a.max_clips, res)?
    };
    let k = a.num_slots.unwrap_or(spec.slots.num_slots);
    anyhow::ensure!(k >= 1, "--num-slots must be ≥ 1");
    let b = frames.size()[0];
    let noise = inputs::slot_noise(a.seed, b, k, spec.slots.dim);
    let enc = encoder.encode_batched(&frames, &noise, a.batch)?;
    let meta = serde_json::json!({
        "checkpoint": a.checkpoint.display().to_string(), "num_slots": k, "seed": a.seed, "clips": labels,
        "resolution": res, "training": encoder.training(),
    });
    inputs::write_encoded(&a.out, &enc, &noise, &meta)?;
    let s = enc.slots.size();
    println!("wrote {}: slots {:?}, masks {:?}", a.out.display(), s, enc.masks.size());
    if let Some(dir) = &a.overlays {
        inputs::write_overlays(dir, &frames, &enc)?;
        println!("overlays: {}", dir.join("encode.png").display());
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(ClapArgs)]
pub struct BenchArgs {
    /// Run or export directory; default: random weights of `ExportModel::bench_preset` (ViT-S/14 at 224,
    /// VideoSAUR slot model), exported to a temp directory for the PyTorch reference.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Clips per call.
    #[arg(long, default_value_t = 2)]
    pub batch: i64,
    /// Frames per clip.
    #[arg(long, default_value_t = 4)]
    pub frames: i64,
    /// Timed calls (after one warm-up call).
    #[arg(long, default_value_t = 3)]
    pub iters: u32,
    /// `cpu` or `cuda`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Python with spotlight_encoder installed, for the PyTorch-eager reference (CPU only); `none` skips it.
    #[arg(long, default_value = "python")]
    pub python: String,
}

/// `spotlight bench encode`: frames/s of the tch encoder next to plain PyTorch on the same export.
pub fn run_bench(a: BenchArgs) -> super::Exit {
    let device = super::pretrain::parse_device(&a.device)?;
    let tmp = std::env::temp_dir().join(format!("spotlight-bench-encode-{}", std::process::id()));
    let dir = match &a.checkpoint {
        Some(d) => d.clone(),
        None => {
            let parts = export::Parts::random(export::ExportModel::bench_preset(), 0)?;
            export::write::write_export(&parts, &tmp, true)?;
            tmp.clone()
        }
    };
    let encoder = Encoder::open(&dir, device)?;
    let spec = encoder.spec();
    let [h, w] = spec.input.resolution;
    let clips = spotlight_pretrain::seeded(0, || tch::Tensor::rand([a.batch, a.frames, 3, h, w], (tch::Kind::Float, tch::Device::Cpu)));
    let noise = inputs::slot_noise(0, a.batch, spec.slots.num_slots, spec.slots.dim);
    encoder.encode(&clips, &noise)?; // warm-up
    let t0 = std::time::Instant::now();
    for _ in 0..a.iters {
        encoder.encode(&clips, &noise)?;
    }
    let dt = t0.elapsed().as_secs_f64() / a.iters.max(1) as f64;
    let fps = (a.batch * a.frames) as f64 / dt;
    let threads = tch::get_num_threads();
    println!("encode {}×{} px, B={} T={} K={} on {:?} ({threads} threads): {fps:.2} frames/s ({dt:.3} s/call)", h, w, a.batch, a.frames, spec.slots.num_slots, device);
    if a.python != "none" && device == tch::Device::Cpu {
        let out = std::process::Command::new(&a.python)
            .args(["-m", "spotlight_encoder.bench", &dir.display().to_string(), "--batch", &a.batch.to_string(), "--frames", &a.frames.to_string(), "--iters", &a.iters.to_string(), "--threads", &threads.to_string()])
            .output()
            .with_context(|| format!("running {} -m spotlight_encoder.bench", a.python))?;
        anyhow::ensure!(out.status.success(), "PyTorch reference failed: {}", String::from_utf8_lossy(&out.stderr));
        let r: serde_json::Value = serde_json::from_slice(&out.stdout).context("PyTorch reference output")?;
        let ref_fps = r["frames_per_s"].as_f64().unwrap_or(f64::NAN);
        println!("pytorch eager (spotlight_encoder, same export, {threads} threads): {ref_fps:.2} frames/s; ratio tch / pytorch = {:.2}", fps / ref_fps);
    }
    if a.checkpoint.is_none() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    Ok(ExitCode::SUCCESS)
}
