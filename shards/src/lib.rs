//! Spotlight shards: the contract between ingest and training (docs/shards.md).
//! Knows nothing of RLDS or libtorch.

pub mod episode;

pub use episode::{Camera, Episode, Feature, ImageFormat, Scope, Values};
