//! One file per subcommand. Each exposes clap `Args`/`Command` types and a `run` that returns the
//! process exit code (so `verify` can fail without an error message of its own).

pub mod bench;
pub mod clips;
pub mod eval;
pub mod export;
pub mod features;
pub mod fixtures;
pub mod ingest;
pub mod pretrain;
pub mod shards;

/// Logs go to stderr so `--json` output on stdout stays machine-readable.
pub fn init_logging(filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_new(filter)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
}

pub type Exit = anyhow::Result<std::process::ExitCode>;
