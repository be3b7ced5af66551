//! `spotlight bench <area>`: each area's flags live next to its subcommand.
use clap::Subcommand;

#[derive(Subcommand)]
pub enum Command {
    /// RLDS → shard ingest: frames/s and MB/s per core, passthrough and resize, vs a raw decode+resize+encode loop.
    Ingest(super::ingest::BenchArgs),
    /// Clip loader: clips/s and frames/s per core and peak memory, vs a plain decode+resize loop.
    Clips(super::clips::BenchArgs),
    /// DINOv2 backbone: images/s vs PyTorch eager in the same conditions.
    Backbone(super::features::BenchArgs),
    /// Training step: steps/s and clips/s vs an equivalent PyTorch step.
    Train(super::pretrain::BenchArgs),
    /// Encoder (pixels → slots): frames/s vs plain PyTorch (spotlight_encoder) on the same export.
    Encode(super::export::BenchArgs),
}

pub fn run(cmd: Command) -> super::Exit {
    match cmd {
        Command::Ingest(a) => super::ingest::run_bench(a),
        Command::Clips(a) => super::clips::run_bench(a),
        Command::Backbone(a) => super::features::run_bench(a),
        Command::Train(a) => super::pretrain::run_bench(a),
        Command::Encode(a) => super::export::run_bench(a),
    }
}
