//! `spotlight shards inspect | verify | merge`: thin wrappers over `spotlight_shards::tools`.

use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use spotlight_shards::{Location, tools};

#[derive(Subcommand)]
pub enum Command {
    /// Datasets, episodes, frames, bytes, cameras and columns of a shard root.
    Inspect(InspectArgs),
    /// Re-read every shard and compare with manifest.json (sha256, counts, order, schema); exit 1 on any mismatch.
    Verify(VerifyArgs),
    /// Combine job-array worker manifests (one root) or several roots into one manifest.json.
    Merge(MergeArgs),
}

#[derive(Args)]
pub struct InspectArgs {
    /// Shard root: a directory or URL (file://, gs://, s3://, http(s)://).
    pub root: String,
    /// Print JSON (`episodes`, `frames`, `bytes`, `datasets: {name: {episodes, frames, …}}`).
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct VerifyArgs {
    /// Shard root: a directory or URL.
    pub root: String,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct MergeArgs {
    /// Shard roots whose manifests (manifest.json, manifest.worker-*.json, _done records) are combined.
    #[arg(required = true)]
    pub roots: Vec<String>,
    /// Where to write manifest.json (default: the root, when only one is given).
    #[arg(long)]
    pub out: Option<String>,
}

/// Prints a line to stdout; a closed pipe (`| head`) ends output quietly instead of panicking.
fn emit(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    match writeln!(std::io::stdout().lock(), "{text}") {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}

fn location(s: &str) -> anyhow::Result<Location> {
    Location::parse(s).with_context(|| format!("opening {s}"))
}

pub fn run(cmd: Command) -> super::Exit {
    match cmd {
        Command::Inspect(a) => {
            let report = tools::inspect(&location(&a.root)?)?;
            if a.json {
                emit(&serde_json::to_string_pretty(&report)?)?;
            } else {
                emit(report.to_text().trim_end())?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Verify(a) => {
            let report = tools::verify(&location(&a.root)?)?;
            if a.json {
                emit(&serde_json::to_string_pretty(&report)?)?;
            } else if report.ok() {
                emit(&format!("ok: {} shards, {} episodes, {} frames, {} bytes match {}/manifest.json", report.shards, report.episodes, report.frames, report.bytes, report.url))?;
            } else {
                for p in &report.problems {
                    eprintln!("mismatch: {p}");
                }
                eprintln!("verify failed: {} problem(s) in {}", report.problems.len(), report.url);
            }
            Ok(if report.ok() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
        }
        Command::Merge(a) => {
            let roots = a.roots.iter().map(|r| location(r)).collect::<anyhow::Result<Vec<_>>>()?;
            let out = match (&a.out, roots.as_slice()) {
                (Some(o), _) => location(o)?,
                (None, [one]) => one.clone(),
                (None, _) => anyhow::bail!("merging several roots needs --out DIR"),
            };
            let m = tools::merge_roots(&roots, &out)?;
            emit(&format!("wrote {}/manifest.json: {} datasets, {} shards, {} episodes, {} frames", out.url(), m.datasets.len(), m.shards().count(), m.episodes, m.frames))?;
            Ok(ExitCode::SUCCESS)
        }
    }
}
