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
    let enc = encoder.encode(&frames, &noise)?;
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
