//! `spotlight eval slots`.
use clap::{Args, Subcommand};
use spotlight_pretrain::train::eval::{EvalOptions, evaluate};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum Command {
    /// FG-ARI, mBO and video FG-ARI of the decoder masks on held-out clips vs ground-truth masks.
    Slots(SlotsArgs),
}

#[derive(Args)]
pub struct SlotsArgs {
    /// Run directory (newest checkpoint) or one checkpoint directory.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Shard roots to evaluate on instead of the held-out part of the training data.
    #[arg(long, num_args = 1..)]
    pub shards: Vec<String>,
    /// Number of slots K (default: the trained K).
    #[arg(long)]
    pub num_slots: Option<i64>,
    /// Held-out batches to score.
    #[arg(long, default_value_t = 4)]
    pub batches: usize,
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(c: Command) -> super::Exit {
    let Command::Slots(a) = c;
    let opts = EvalOptions { checkpoint: a.checkpoint, shards: a.shards, num_slots: a.num_slots, batches: a.batches, device: super::pretrain::parse_device(&a.device)? };
    let r = evaluate(&opts)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(std::process::ExitCode::SUCCESS);
    }
    println!("checkpoint {} (step {}), K = {}, {} held-out clips", r.checkpoint.display(), r.step, r.num_slots, r.model.clips);
    println!("{:<32} {:>8} {:>8} {:>12}", "", "FG-ARI", "mBO", "video FG-ARI");
    for (name, m) in [("model (decoder masks)", &r.model), ("model (slot attention)", &r.slot_attention), ("untrained model", &r.untrained), ("K vertical stripes", &r.stripes), ("truth pooled to the patch grid", &r.patch_oracle)] {
        println!("{name:<32} {:>8.4} {:>8.4} {:>12.4}", m.fg_ari, m.mbo, m.video_fg_ari);
    }
    Ok(std::process::ExitCode::SUCCESS)
}
