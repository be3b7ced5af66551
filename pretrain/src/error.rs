//! The one error type of `spotlight-pretrain` (backbone, feature cache, trainer, eval, export). Every
//! variant names the file, key, URL or step it is about.
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file that is not what it claims: wrong version, bad JSON / safetensors, checksum or key mismatch.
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
    /// A config file or table (`path` names it) with a bad value.
    #[error("{path}: {reason}")]
    Config { path: PathBuf, reason: String },
    /// A bad setting given in code or flags (backbone architecture, cache dtype, …).
    #[error("invalid setting: {0}")]
    Invalid(String),
    /// A hub id that is not in the local Hugging Face cache.
    #[error("{0}")]
    Hub(String),
    /// Bad user input (image files, flags).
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
    /// Reading a shard root (manifest, storage, Parquet); the message names the URL.
    #[error(transparent)]
    Shards(#[from] spotlight_shards::Error),
    #[error("checkpoint {path}: {reason}")]
    Checkpoint { path: PathBuf, reason: String },
    #[error("data: {0}")]
    Data(String),
    /// Loss or gradient became NaN/Inf; the last good checkpoint is kept untouched.
    #[error("step {step}: {what} is not finite ({value}); stopped. Last good checkpoint: {last_good}")]
    NonFinite { step: u64, what: &'static str, value: f64, last_good: String },
    #[error("{0}")]
    Other(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
    pub(crate) fn format(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::Format { path: path.into(), reason: reason.into() }
    }
    pub(crate) fn ckpt(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::Checkpoint { path: path.into(), reason: reason.into() }
    }
}

/// `.ctx(|| "what")` on tch's fallible (`f_*`) calls.
pub(crate) trait TorchContext<T> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T>;
}

impl<T> TorchContext<T> for std::result::Result<T, tch::TchError> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|source| Error::Torch { context: context(), source })
    }
}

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
