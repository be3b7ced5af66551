//! Placeholder: replaced by the work stream that owns this subcommand.
use clap::{Args as ClapArgs, Subcommand};
#[derive(ClapArgs)] pub struct Args {}
#[derive(ClapArgs)] pub struct VizArgs {}
#[derive(ClapArgs)] pub struct BenchArgs {}
pub fn run(_: Args) -> super::Exit { anyhow::bail!("not built yet") }
pub fn run_viz(_: VizArgs) -> super::Exit { anyhow::bail!("not built yet") }
pub fn run_bench(_: BenchArgs) -> super::Exit { anyhow::bail!("not built yet") }
