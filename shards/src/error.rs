//! The one error type of the shards crate. Every variant names where it happened (URL/file, row, column,
//! manifest key) and why, so a failed job over thousands of shards points at the byte that broke it.

/// Errors of `spotlight-shards`.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A storage URL or relative path that cannot be used.
    #[error("invalid location `{url}`: {reason}")]
    BadLocation { url: String, reason: String },
    /// An object-store request failed (network, permissions, missing object).
    #[error("{url}: {source}")]
    Store {
        url: String,
        #[source]
        source: object_store::Error,
    },
    /// A local file-system operation failed.
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// The object does not exist.
    #[error("{url}: not found")]
    NotFound { url: String },
    /// Parquet encoding/decoding failed.
    #[error("{url}: parquet: {source}")]
    Parquet {
        url: String,
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// Arrow array construction failed.
    #[error("{url}: arrow: {source}")]
    Arrow {
        url: String,
        #[source]
        source: arrow::error::ArrowError,
    },
    /// An episode handed to the writer is internally inconsistent.
    #[error("episode {episode} of `{dataset}`: {reason}")]
    BadEpisode { dataset: String, episode: u64, reason: String },
    /// An episode does not fit the schema the shard took from its first episode.
    #[error("{url}: episode {episode}: column `{column}` does not match the shard schema: {reason}")]
    SchemaMismatch { url: String, episode: u64, column: String, reason: String },
    /// A shard file that is readable Parquet but violates docs/shards.md.
    #[error("{url}: {reason}")]
    BadShard { url: String, reason: String },
    /// A manifest (or `_done` record) that is malformed or inconsistent.
    #[error("{url}: `{key}`: {reason}")]
    BadManifest { url: String, key: String, reason: String },
    /// JSON that does not parse.
    #[error("{url}: invalid JSON at line {line}, column {column}: {reason}")]
    Json { url: String, line: usize, column: usize, reason: String },
    /// A mixture config that is malformed or does not fit the shard roots.
    #[error("mixture {path}: {reason}")]
    Mixture { path: String, reason: String },
    /// An image that cannot be decoded, resized or encoded.
    #[error("image: {reason}")]
    Image { reason: String },
    /// The writer was asked to finish a shard without episodes (there is no schema to write).
    #[error("{url}: a shard needs at least one episode")]
    EmptyShard { url: String },
    /// The sync storage facade was called from inside a tokio runtime (it would deadlock).
    #[error("shards storage: the synchronous API was called from inside an async runtime")]
    AsyncContext,
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub(crate) fn json(url: &str, e: &serde_json::Error) -> Self {
        Error::Json { url: url.to_string(), line: e.line(), column: e.column(), reason: e.to_string() }
    }
    pub(crate) fn io(path: impl std::fmt::Display, source: std::io::Error) -> Self {
        Error::Io { path: path.to_string(), source }
    }
    pub(crate) fn parquet(url: &str, source: parquet::errors::ParquetError) -> Self {
        Error::Parquet { url: url.to_string(), source }
    }
    pub(crate) fn arrow(url: &str, source: arrow::error::ArrowError) -> Self {
        Error::Arrow { url: url.to_string(), source }
    }
    pub(crate) fn shard(url: &str, reason: impl Into<String>) -> Self {
        Error::BadShard { url: url.to_string(), reason: reason.into() }
    }
}
