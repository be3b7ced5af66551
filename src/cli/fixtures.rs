//! `spotlight fixtures rlds`: write an RLDS dataset exactly as TFDS does, with rendered scenes and masks.
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args as ClapArgs, Subcommand};
use spotlight_ingest::fixtures::{self, FixtureConfig, Schema};

#[derive(Subcommand)]
pub enum Command {
    /// TFRecord shards + features.json + dataset_info.json of a DROID / Bridge / Fractal-shaped dataset.
    Rlds(RldsArgs),
}

#[derive(ClapArgs)]
pub struct RldsArgs {
    /// Release to imitate: droid (droid_101 1.0.1), droid_100 (r2d2_faceblur 1.0.0), bridge (bridge_dataset 1.0.0),
    /// bridge_oxe (bridge 0.1.0), fractal (fractal20220817_data 0.1.0).
    #[arg(long)]
    schema: String,
    /// Output directory: becomes the TFDS version directory (pass it to `spotlight ingest --source`).
    #[arg(long)]
    out: PathBuf,
    /// Episodes per split.
    #[arg(long, default_value_t = 8)]
    episodes: usize,
    /// Shortest episode in steps.
    #[arg(long, default_value_t = 10)]
    steps_min: usize,
    /// Longest episode in steps.
    #[arg(long, default_value_t = 20)]
    steps_max: usize,
    /// TFRecord shards per split.
    #[arg(long, default_value_t = 2)]
    shards: usize,
    /// Seed of every random choice (same seed → byte-identical files).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Frame size HxW.
    #[arg(long, default_value = "96x96")]
    size: String,
    /// Splits to write, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "train")]
    splits: Vec<String>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: Command) -> super::Exit {
    let Command::Rlds(a) = cmd;
    let schema = Schema::parse(&a.schema).with_context(|| {
        let names: Vec<&str> = Schema::ALL.iter().map(|s| s.name()).collect();
        format!("unknown --schema `{}` (one of: {})", a.schema, names.join(", "))
    })?;
    let (h, w) = a.size.split_once(['x', 'X']).and_then(|(h, w)| Some((h.parse().ok()?, w.parse().ok()?))).with_context(|| format!("--size `{}` is not HxW", a.size))?;
    let cfg = FixtureConfig { schema, episodes: a.episodes, steps_min: a.steps_min, steps_max: a.steps_max, shards: a.shards, seed: a.seed, height: h, width: w, splits: a.splits };
    let s = fixtures::write(&cfg, &a.out)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        println!("wrote {} {} to {}: {} episodes, {} steps, {:.1} MB", s.dataset, s.version, s.dir.display(), s.episodes, s.steps, s.bytes as f64 / 1e6);
        for (split, files) in &s.splits {
            println!("  {split}: {} shards ({})", files.len(), files.iter().map(|(_, n)| n.to_string()).collect::<Vec<_>>().join(", "));
        }
    }
    Ok(std::process::ExitCode::SUCCESS)
}
