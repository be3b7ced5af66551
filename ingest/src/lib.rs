//! TensorFlow-free RLDS (TFDS TFRecord) ingest into Spotlight shards.
//!
//! - [`tfrecord`]: record framing with both masked CRC32C checks, bounded memory.
//! - [`example`]: `tf.train.Example` as hand-derived prost messages (zero-copy image bytes).
//! - [`tfds`]: `features.json` / `dataset_info.json` and shape-checked episode decoding.
//! - [`adapters`]: DROID, Bridge (two releases), Fractal and plain image folders → [`spotlight_shards::Episode`].
//! - [`fixtures`]: writes RLDS datasets exactly as TFDS does, with rendered scenes and instance masks.
//! - [`pipeline`]: the ingest job (parallel, resumable, job-array partitioned, fail/skip policy).

pub mod adapters;
pub mod bench;
pub mod error;
pub mod example;
pub mod fixtures;
pub mod pipeline;
pub mod source;
pub mod tfds;
pub mod tfrecord;

pub use error::{Error, Result};
