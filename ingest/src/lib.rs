//! TensorFlow-free RLDS (TFDS TFRecord) ingest into Spotlight shards.
