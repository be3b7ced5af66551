//! Placeholder: replaced by the work stream that owns this subcommand.
use clap::{Args as ClapArgs, Subcommand};
#[derive(ClapArgs)] pub struct Args {}
#[derive(ClapArgs)] pub struct EncodeArgs {}
pub fn run(_: Args) -> super::Exit { anyhow::bail!("not built yet") }
pub fn run_encode(_: EncodeArgs) -> super::Exit { anyhow::bail!("not built yet") }
