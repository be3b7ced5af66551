//! Episode → Parquet shard, atomically (docs/shards.md).
//!
//! The schema comes from the first episode; later ones must match it. Row groups are cut between
//! episodes once they reach `WriterOptions::row_group_bytes` (an episode is split only if it alone is
//! bigger). The file is written under a hidden temporary name (or as a multipart upload) and appears
//! under its real name in [`ShardWriter::finish`], followed by its `_done` record.

use std::collections::HashMap;
use std::sync::Arc;

use arrow::array::RecordBatch;
use arrow::datatypes::{Schema, SchemaRef};
use bytes::Bytes;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use serde::{Deserialize, Serialize};

use crate::episode::Episode;
use crate::error::{Error, Result};
use crate::manifest::{DatasetEntry, Manifest, ShardEntry, SourceInfo};
use crate::schema::{self, IMAGE_PREFIX, MASK_PREFIX};
use crate::storage::{Location, Sink};

/// File key-value metadata keys (docs/shards.md).
pub const KV_FORMAT: &str = "spotlight.format";
pub const KV_FORMAT_VERSION: &str = "spotlight.format_version";
pub const KV_DATASET: &str = "spotlight.dataset";
pub const KV_SPLIT: &str = "spotlight.split";
pub const KV_FPS: &str = "spotlight.fps";
pub const KV_SOURCE: &str = "spotlight.source";
pub const KV_CAMERAS: &str = "spotlight.cameras";
pub const KV_ADAPTER: &str = "spotlight.adapter";
pub const KV_HUGGINGFACE: &str = "huggingface";
/// Rows per data page of image/mask columns: a clip read fetches at most a few frames it does not need.
const FRAMES_PER_IMAGE_PAGE: usize = 4;

/// How shards are encoded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WriterOptions {
    /// Target row-group size in bytes (in-memory estimate); row groups close between episodes once reached.
    pub row_group_bytes: usize,
    /// zstd level of the non-image columns.
    pub zstd_level: i32,
    /// Data page size limit in bytes (the unit a selective read fetches).
    pub page_bytes: usize,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions { row_group_bytes: 64 << 20, zstd_level: 3, page_bytes: 1 << 20 }
    }
}

/// What a shard holds, known before its first episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardInfo {
    /// Dataset name (`dataset` column; every episode must carry it).
    pub dataset: String,
    /// Split name.
    pub split: String,
    /// Adapter that produced the episodes (`droid`, `bridge`, …).
    pub adapter: String,
    /// Native control rate (every episode must carry it).
    pub fps: f32,
    /// Source dataset.
    pub source: SourceInfo,
    /// Source file this shard is converted from (1:1), empty if none.
    pub source_file: String,
    /// Default mixture weight recorded in the manifest.
    pub weight: f64,
}

/// Streams episodes into one shard. Dropping it before [`finish`](Self::finish) leaves nothing visible.
pub struct ShardWriter {
    location: Location,
    rel: String,
    url: String,
    info: ShardInfo,
    opts: WriterOptions,
    sink: Option<Sink>,
    writer: Option<ArrowWriter<Sink>>,
    schema: Option<SchemaRef>,
    cameras: Vec<String>,
    masks: Vec<String>,
    state_dim: usize,
    episode_frames: Vec<u64>,
    episode_indices: Vec<u64>,
}

impl std::fmt::Debug for ShardWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShardWriter").field("url", &self.url).field("episodes", &self.episode_frames.len()).finish()
    }
}

impl ShardWriter {
    /// Starts shard `rel_path` (e.g. `bridge_dataset/train/bridge_dataset-train-00000-of-00001.parquet`).
    pub fn create(location: &Location, rel_path: &str, info: ShardInfo, opts: WriterOptions) -> Result<Self> {
        let url = location.url_of(rel_path);
        if opts.row_group_bytes == 0 || opts.page_bytes == 0 {
            return Err(Error::shard(&url, "row_group_bytes and page_bytes must be positive"));
        }
        if ZstdLevel::try_new(opts.zstd_level).is_err() {
            return Err(Error::shard(&url, format!("zstd_level must be 1..=22, got {}", opts.zstd_level)));
        }
        if !(info.fps.is_finite() && info.fps > 0.0) {
            return Err(Error::shard(&url, format!("fps must be positive, got {}", info.fps)));
        }
        let sink = location.create_sink(rel_path)?;
        Ok(ShardWriter {
            location: location.clone(),
            rel: rel_path.to_string(),
            url,
            info,
            opts,
            sink: Some(sink),
            writer: None,
            schema: None,
            cameras: Vec::new(),
            masks: Vec::new(),
            state_dim: 0,
            episode_frames: Vec::new(),
            episode_indices: Vec::new(),
        })
    }

    /// Episodes written so far.
    pub fn episodes(&self) -> usize {
        self.episode_frames.len()
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.episode_frames.iter().sum()
    }

    /// Appends one episode (episode indices must increase).
    pub fn write_episode(&mut self, ep: &Episode) -> Result<()> {
        schema::validate(ep)?;
        let bad = |reason: String| Error::BadEpisode { dataset: ep.dataset.clone(), episode: ep.episode_index, reason };
        if ep.dataset != self.info.dataset {
            return Err(bad(format!("dataset `{}` in a shard of `{}`", ep.dataset, self.info.dataset)));
        }
        if ep.fps != self.info.fps {
            return Err(bad(format!("fps {} in a shard at {} fps", ep.fps, self.info.fps)));
        }
        if let Some(&last) = self.episode_indices.last().filter(|&&last| ep.episode_index <= last) {
            return Err(bad(format!("episode_index must increase within a shard (previous {last})")));
        }
        let ep_schema = schema::episode_schema(ep)?;
        let schema = match &self.schema {
            Some(s) => {
                schema::check_same_schema(&self.url, s, ep, &ep_schema)?;
                s.clone()
            }
            None => self.start(ep, ep_schema)?,
        };
        schema::check_frame_formats(&self.url, &schema, ep)?;
        let batch = schema::episode_batch(&self.url, &schema, ep)?;
        self.write_batch(&batch)?;
        self.episode_frames.push(ep.len() as u64);
        self.episode_indices.push(ep.episode_index);
        Ok(())
    }

    /// Sets up the Parquet writer from the first episode.
    fn start(&mut self, ep: &Episode, ep_schema: Schema) -> Result<SchemaRef> {
        self.cameras = ep.cameras.iter().map(|c| c.name.clone()).collect();
        self.masks = ep.masks.iter().map(|c| c.name.clone()).collect();
        self.state_dim = ep.state_dim;
        let kv = self.key_values(&ep_schema);
        // Key-value pairs go both into the file footer and into the embedded Arrow schema: pyarrow (and
        // so `datasets`) only shows the latter's metadata when an Arrow schema is embedded.
        let schema = Arc::new(ep_schema.with_metadata(kv.iter().cloned().collect::<HashMap<_, _>>()));
        let props = self.properties(&schema, kv);
        let sink = self.sink.take().ok_or_else(|| Error::shard(&self.url, "writer already started"))?;
        let writer = ArrowWriter::try_new(sink, schema.clone(), Some(props)).map_err(|e| Error::parquet(&self.url, e))?;
        self.writer = Some(writer);
        self.schema = Some(schema.clone());
        Ok(schema)
    }

    fn key_values(&self, schema: &Schema) -> Vec<(String, String)> {
        let source = serde_json::json!({
            "url": self.info.source.url,
            "name": self.info.source.name,
            "version": self.info.source.version,
            "split": self.info.split,
            "source_file": self.info.source_file,
        });
        let kv = [
            (KV_FORMAT, crate::manifest::FORMAT.to_string()),
            (KV_FORMAT_VERSION, crate::manifest::FORMAT_VERSION.to_string()),
            (KV_DATASET, self.info.dataset.clone()),
            (KV_SPLIT, self.info.split.clone()),
            (KV_FPS, self.info.fps.to_string()),
            (KV_ADAPTER, self.info.adapter.clone()),
            (KV_SOURCE, source.to_string()),
            (KV_CAMERAS, serde_json::Value::from(self.cameras.clone()).to_string()),
            (KV_HUGGINGFACE, schema::hf_features(schema).to_string()),
        ];
        kv.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
    }

    fn properties(&self, schema: &Schema, kv: Vec<(String, String)>) -> WriterProperties {
        let zstd = ZstdLevel::try_new(self.opts.zstd_level).unwrap_or_default(); // validated in create()
        let mut b = WriterProperties::builder()
            .set_created_by(format!("spotlight {}", env!("CARGO_PKG_VERSION")))
            .set_compression(Compression::ZSTD(zstd))
            .set_max_row_group_row_count(None) // row groups are cut by `write_batch`, between episodes
            .set_max_row_group_bytes(None)
            .set_data_page_size_limit(self.opts.page_bytes)
            // Page limits are only checked between write batches; a small batch lets image pages end every
            // few frames, so the loader's row selection fetches a clip's frames, not ~1 MiB pages around them.
            .set_write_batch_size(FRAMES_PER_IMAGE_PAGE)
            .set_offset_index_disabled(false)
            .set_key_value_metadata(Some(kv.into_iter().map(|(k, v)| KeyValue::new(k, v)).collect()));
        for f in schema.fields() {
            if f.name().starts_with(IMAGE_PREFIX) || f.name().starts_with(MASK_PREFIX) {
                // Encoded frames: compression gains ~4% at 6× the cost; dictionaries and min/max are useless.
                let col = ColumnPath::new(vec![f.name().clone()]);
                b = b
                    .set_column_compression(col.clone(), Compression::UNCOMPRESSED)
                    .set_column_dictionary_enabled(col.clone(), false)
                    .set_column_data_page_row_count_limit(col.clone(), FRAMES_PER_IMAGE_PAGE)
                    .set_column_statistics_enabled(col, EnabledStatistics::None);
            }
        }
        b.build()
    }

    /// Writes one episode's rows, cutting row groups at episode boundaries by size.
    fn write_batch(&mut self, batch: &RecordBatch) -> Result<()> {
        let url = self.url.clone();
        let target = self.opts.row_group_bytes;
        let w = self.writer.as_mut().ok_or_else(|| Error::shard(&url, "writer not started"))?;
        let size = batch.get_array_memory_size();
        if w.in_progress_rows() > 0 && w.in_progress_size() + size > target {
            w.flush().map_err(|e| Error::parquet(&url, e))?;
        }
        if size <= target {
            return w.write(batch).map_err(|e| Error::parquet(&url, e));
        }
        // One episode bigger than a row group: split it into about-target-sized row groups.
        let rows = batch.num_rows();
        let pieces = size.div_ceil(target).min(rows).max(1);
        let step = rows.div_ceil(pieces);
        let mut start = 0;
        while start < rows {
            let len = step.min(rows - start);
            w.write(&batch.slice(start, len)).map_err(|e| Error::parquet(&url, e))?;
            w.flush().map_err(|e| Error::parquet(&url, e))?;
            start += len;
        }
        Ok(())
    }

    /// Closes the file, makes it visible, writes its `_done` record and returns its manifest entry.
    pub fn finish(mut self) -> Result<ShardEntry> {
        let writer = self.writer.take().ok_or_else(|| Error::EmptyShard { url: self.url.clone() })?;
        let sink = writer.into_inner().map_err(|e| Error::parquet(&self.url, e))?;
        let (sha256, bytes) = sink.commit()?;
        let first = self.episode_indices.first().copied().unwrap_or(0);
        let contiguous = self.episode_indices.iter().enumerate().all(|(k, &i)| i == first + k as u64);
        let entry = ShardEntry {
            path: self.rel.clone(),
            split: self.info.split.clone(),
            source_file: self.info.source_file.clone(),
            episodes: self.episode_frames.len() as u64,
            frames: self.frames(),
            bytes,
            sha256,
            first_episode_index: first,
            episode_frames: std::mem::take(&mut self.episode_frames),
            episode_indices: if contiguous { Vec::new() } else { std::mem::take(&mut self.episode_indices) },
        };
        let record = Manifest::single(&self.info.dataset, self.dataset_entry(), entry.clone());
        let mut json = record.to_json();
        json.push('\n');
        self.location.put_atomic(&entry.done_path(), Bytes::from(json))?;
        Ok(entry)
    }

    /// The dataset-level manifest fields this shard implies (no shards, zero totals).
    pub fn dataset_entry(&self) -> DatasetEntry {
        DatasetEntry {
            adapter: self.info.adapter.clone(),
            fps: self.info.fps,
            cameras: self.cameras.clone(),
            masks: self.masks.clone(),
            state_dim: self.state_dim,
            weight: self.info.weight,
            episodes: 0,
            frames: 0,
            bytes: 0,
            source: self.info.source.clone(),
            shards: Vec::new(),
        }
    }
}

/// The file key-value metadata of a shard, parsed (what the writer recorded).
pub fn key_values(kv: Option<&Vec<KeyValue>>) -> HashMap<String, String> {
    kv.into_iter().flatten().filter_map(|k| k.value.clone().map(|v| (k.key.clone(), v))).collect()
}
