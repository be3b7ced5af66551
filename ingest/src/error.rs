//! The crate's one error type. Every variant names where the problem is (file or URL, byte offset,
//! feature key) and why, so a failed ingest of a 2048-shard dataset points at the exact record.

use std::path::PathBuf;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// I/O failure on a local file.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Failure talking to an object store (range read, list, put).
    #[error("{url}: {reason}")]
    Store { url: String, reason: String },
    /// A TFRecord framing problem: bad CRC, truncation, impossible length.
    #[error("{file} at byte {offset}: {reason}")]
    Record { file: String, offset: u64, reason: String },
    /// A record whose framing is fine but whose content is not a valid episode: bad protobuf, a key missing,
    /// a shape mismatch, an undecodable image.
    #[error("{file} record at byte {offset}: {reason}")]
    Episode { file: String, offset: u64, reason: String },
    /// `features.json` / `dataset_info.json` unreadable or not what TFDS writes.
    #[error("{file}: {reason}")]
    Metadata { file: String, reason: String },
    /// Bad user configuration (flags, adapter name, camera list).
    #[error("{0}")]
    Config(String),
    /// Failure in shard storage, the shard writer or manifest code.
    #[error(transparent)]
    Shards(#[from] spotlight_shards::Error),
    /// The job was stopped because another worker failed (fail policy).
    #[error("cancelled after an earlier error")]
    Cancelled,
}

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
    pub(crate) fn metadata(file: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Metadata { file: file.into(), reason: reason.into() }
    }

    /// Whether the `skip` policy may skip the affected record and go on (as opposed to a problem with the
    /// job as a whole: metadata, configuration, output storage).
    pub fn is_record_level(&self) -> bool {
        matches!(self, Self::Record { .. } | Self::Episode { .. })
    }
}

/// A record-scoped problem before the file name and offset are attached (the decoders below the reader
/// don't know where their bytes came from).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct DecodeError(pub String);

impl DecodeError {
    pub fn at(self, file: &str, offset: u64) -> Error {
        Error::Episode { file: file.to_string(), offset, reason: self.0 }
    }
}

macro_rules! decode_bail {
    ($($arg:tt)*) => { return Err($crate::error::DecodeError(format!($($arg)*))) };
}
pub(crate) use decode_bail;
