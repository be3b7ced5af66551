//! Errors of the clip loader. Storage/Parquet/manifest failures keep the shards crate's error (with its URL
//! and reason); the loader's own variants name the dataset, shard, episode and row they are about.

/// Errors of [`ClipLoader`](super::ClipLoader).
#[derive(Debug, thiserror::Error)]
pub enum LoaderError {
    /// Reading a manifest or a shard failed (URL and reason inside).
    #[error(transparent)]
    Shards(#[from] crate::Error),
    /// A config value that cannot work (names the field).
    #[error("loader config: {0}")]
    Config(String),
    /// The config, mixture and shard roots do not fit together (unknown dataset or camera, no episodes, …).
    #[error("{0}")]
    Plan(String),
    /// A shard's rows do not match its manifest or the format (missing column, wrong episode, bad type).
    #[error("{url}: rows {rows}: {reason}")]
    BadRows { url: String, rows: String, reason: String },
    /// A frame or mask that does not decode.
    #[error("{url}: row {row} (episode {episode}, frame {frame}), column `{column}`: {reason}")]
    BadFrame { url: String, row: usize, episode: u64, frame: u64, column: String, reason: String },
    /// `restore` was given a state that belongs to another config or other shards.
    #[error("loader state does not fit: {0}")]
    State(String),
    /// The background decode thread is gone (it panicked or was stopped).
    #[error("clip loader worker stopped: {0}")]
    Worker(String),
}

pub type Result<T> = std::result::Result<T, LoaderError>;
