//! Spotlight shards: the contract between ingest and training (docs/shards.md).
//! Knows nothing of RLDS or libtorch.
//!
//! - [`storage`]: local paths and object-store URLs behind one sync [`Location`].
//! - [`writer`]: Episode → Parquet shard, atomically; [`reader`]: selective reads and Episode round trips.
//! - [`manifest`]: `manifest.json`, `_done` records, merging; [`mixture`]: dataset sampling weights.
//! - [`image`]: JPEG/PNG decode, resize and encode shared by ingest and the loader.
//! - [`tools`]: inspect / verify / merge behind `spotlight shards`.

pub mod episode;
pub mod error;
pub mod image;
pub mod loader;
pub mod manifest;
pub mod mixture;
pub mod reader;
pub mod schema;
pub mod storage;
pub mod tools;
pub mod writer;

#[cfg(test)]
mod tests;

pub use episode::{Camera, Episode, Feature, ImageFormat, Scope, Values};
pub use error::{Error, Result};
pub use manifest::{DatasetEntry, Manifest, ShardEntry, SourceInfo};
pub use reader::ShardReader;
pub use storage::Location;
pub use writer::{ShardInfo, ShardWriter, WriterOptions};
