//! Export of the frozen slot encoder for other projects, and the encoder behind `spotlight encode`.
//!
//! An export directory (format version 1, docs/export.md) holds `encoder.safetensors` (pixels → slots:
//! backbone, feature MLP, initializer, corrector, predictor, decoder; keys = the slot model's key tree),
//! `config.json` ([`format::ExportDoc`]) and a `README.md` model card. The plain-PyTorch package
//! `python/spotlight_encoder` reads the same directory.
//!
//! A training run and an export go through the same [`Parts`] (spec + tensors), so encoding from a run
//! directory and from its export is the same computation.
pub mod encoder;
pub mod format;
pub mod inputs;
mod parts;
pub mod write;
#[cfg(test)]
mod tests;

pub use encoder::{Encoded, Encoder};
pub use format::{ExportDoc, ExportModel, FORMAT, FORMAT_VERSION};
pub use parts::Parts;
pub use write::{ExportSummary, export_run};

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file that is not a valid export / checkpoint: wrong version, bad JSON, checksum or key mismatch.
    #[error("{path}: {reason}")]
    Format { path: PathBuf, reason: String },
    #[error(transparent)]
    Train(#[from] crate::train::TrainError),
    #[error(transparent)]
    Backbone(#[from] crate::backbone::BackboneError),
    #[error("libtorch: {context}: {source}")]
    Torch {
        context: String,
        #[source]
        source: tch::TchError,
    },
    /// Bad user input (image files, flags).
    #[error("{0}")]
    Input(String),
}

pub type Result<T, E = ExportError> = std::result::Result<T, E>;

impl ExportError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
    pub(crate) fn format(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::Format { path: path.into(), reason: reason.into() }
    }
}

crate::torch_context!(ExportError);
