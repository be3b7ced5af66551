//! Temporal DINOSAUR on libtorch (tch): DINOv2 backbone, slot model, trainer, export.
//! The module tree mirrors the checkpoint key tree.

pub mod error;
pub use error::{Error, Result};

pub mod backbone;
pub mod export;
pub mod features;
pub mod losses;
pub mod metrics;
pub mod model;
pub mod optim;
pub mod train;
pub mod viz;
