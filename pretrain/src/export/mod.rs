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

pub use crate::error::{Error, Result};
