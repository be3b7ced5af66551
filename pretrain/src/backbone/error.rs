//! Errors of the backbone and the feature cache. Every variant names the file / key it is about.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum BackboneError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Format { path: PathBuf, reason: String },
    /// The weights do not fit the architecture (inferred or given): every offending key is listed.
    #[error("{path}: weights do not match {arch}: {}", list_mismatch(missing, unexpected, shapes))]
    KeyMismatch {
        path: PathBuf,
        arch: String,
        missing: Vec<String>,
        unexpected: Vec<String>,
        /// `name: file shape vs model shape`.
        shapes: Vec<String>,
    },
    #[error("invalid backbone config: {0}")]
    Config(String),
    /// A hub id that is not in the local Hugging Face cache.
    #[error("{0}")]
    Hub(String),
    #[error("input: {0}")]
    Input(String),
    #[error("libtorch: {context}: {source}")]
    Torch {
        context: String,
        #[source]
        source: tch::TchError,
    },
    #[error("{path}: {reason}")]
    Cache { path: String, reason: String },
    /// Reading the source shard root (manifest, storage, Parquet); the message names the URL.
    #[error(transparent)]
    Shards(#[from] spotlight_shards::Error),
}

pub type Result<T, E = BackboneError> = std::result::Result<T, E>;

fn list_mismatch(missing: &[String], unexpected: &[String], shapes: &[String]) -> String {
    let mut parts = Vec::new();
    let show = |v: &[String]| {
        let head: Vec<&str> = v.iter().take(12).map(String::as_str).collect();
        let more = if v.len() > 12 { format!(" … and {} more", v.len() - 12) } else { String::new() };
        format!("{}{more}", head.join(", "))
    };
    if !missing.is_empty() {
        parts.push(format!("missing keys [{}]", show(missing)));
    }
    if !unexpected.is_empty() {
        parts.push(format!("unexpected keys [{}]", show(unexpected)));
    }
    if !shapes.is_empty() {
        parts.push(format!("shape mismatches [{}]", show(shapes)));
    }
    parts.join("; ")
}

impl BackboneError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
    pub(crate) fn format(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::Format { path: path.into(), reason: reason.into() }
    }
}

crate::torch_context!(BackboneError);
