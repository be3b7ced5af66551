//! Placeholder: replaced by the work stream that owns this subcommand.
use clap::{Args as ClapArgs, Subcommand};
#[derive(Subcommand)] pub enum Command { #[command(hide = true)] Todo }
pub fn run(_: Command) -> super::Exit { anyhow::bail!("not built yet") }
