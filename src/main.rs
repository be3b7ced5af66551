//! `spotlight`: one thin CLI over the library crates. Each subcommand lives in `cli/<name>.rs`,
//! parses flags into a library config and calls the library; no logic lives here.

mod cli;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "spotlight", version, about = "Object-centric visual pre-training for robot manipulation")]
struct Cli {
    /// Log filter (tracing EnvFilter syntax), e.g. `info`, `spotlight_ingest=debug`.
    #[arg(long, global = true, env = "SPOTLIGHT_LOG", default_value = "warn")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate test/demo data (RLDS TFRecord datasets written exactly as TFDS does).
    #[command(subcommand)]
    Fixtures(cli::fixtures::Command),
    /// Convert an RLDS (TFDS) dataset into Spotlight Parquet shards.
    Ingest(cli::ingest::Args),
    /// Inspect, verify and merge shard roots.
    #[command(subcommand)]
    Shards(cli::shards::Command),
    /// Sample and dump training clips through the clip loader.
    #[command(subcommand)]
    Clips(cli::clips::Command),
    /// Compute and cache frozen DINOv2 features for every frame of a shard root.
    Features(cli::features::Args),
    /// Run the DINOv2 backbone on single images and write features to safetensors.
    Embed(cli::features::EmbedArgs),
    /// Train temporal DINOSAUR.
    Pretrain(cli::pretrain::Args),
    /// Evaluate a trained model.
    #[command(subcommand)]
    Eval(cli::eval::Command),
    /// Write slot-mask pictures for a checkpoint.
    Viz(cli::pretrain::VizArgs),
    /// Export the frozen slot encoder for other projects (safetensors + config + model card).
    Export(cli::export::Args),
    /// Encode images / videos / shards into slots and masks with a checkpoint or export.
    Encode(cli::export::EncodeArgs),
    /// Throughput benchmarks of the hot paths, each printed next to its floor or reference.
    #[command(subcommand)]
    Bench(cli::bench::Command),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    cli::init_logging(&cli.log);
    let result = match cli.command {
        Command::Fixtures(c) => cli::fixtures::run(c),
        Command::Ingest(a) => cli::ingest::run(a),
        Command::Shards(c) => cli::shards::run(c),
        Command::Clips(c) => cli::clips::run(c),
        Command::Features(a) => cli::features::run(a),
        Command::Embed(a) => cli::features::run_embed(a),
        Command::Pretrain(a) => cli::pretrain::run(a),
        Command::Eval(c) => cli::eval::run(c),
        Command::Viz(a) => cli::pretrain::run_viz(a),
        Command::Export(a) => cli::export::run(a),
        Command::Encode(a) => cli::export::run_encode(a),
        Command::Bench(c) => cli::bench::run(c),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
