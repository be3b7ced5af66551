//! Selective reads of one shard: the footer and offset index are read once in [`ShardReader::open`];
//! [`ShardReader::read_rows`] then fetches only the pages of the requested rows and columns (the clip
//! loader reads one episode × one camera at a time). Sync, driven by parquet's push decoder, so local
//! reads never touch an async runtime.

use std::collections::HashMap;
use std::ops::Range;
use std::sync::Arc;

use arrow::array::RecordBatch;
use arrow::datatypes::SchemaRef;
use parquet::DecodeResult;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{ArrowReaderMetadata, ArrowReaderOptions, RowSelection, RowSelector};
use parquet::arrow::push_decoder::{ParquetPushDecoder, ParquetPushDecoderBuilder, RowGroupSelection};
use parquet::file::metadata::{PageIndexPolicy, ParquetMetaData, ParquetMetaDataPushDecoder};

use crate::episode::Episode;
use crate::error::{Error, Result};
use crate::storage::Location;
use crate::writer;

/// First speculative read at the end of the file: usually footer + metadata + offset index in one request.
const FOOTER_GUESS: u64 = 256 << 10;

/// An open shard.
#[derive(Clone)]
pub struct ShardReader {
    location: Location,
    rel: String,
    url: String,
    size: u64,
    meta: ArrowReaderMetadata,
    /// First row of each row group, plus the total at the end.
    row_group_starts: Vec<usize>,
    kv: HashMap<String, String>,
}

impl std::fmt::Debug for ShardReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShardReader").field("url", &self.url).field("rows", &self.num_rows()).finish()
    }
}

impl ShardReader {
    /// Opens `rel` under `location` (absolute URLs from merged manifests are resolved too).
    pub fn open(location: &Location, rel: &str) -> Result<Self> {
        let (location, rel) = location.resolve(rel)?;
        let url = location.url_of(&rel);
        let size = location.size(&rel)?;
        let metadata = read_metadata(&location, &rel, &url, size)?;
        let meta = ArrowReaderMetadata::try_new(Arc::new(metadata), ArrowReaderOptions::new()).map_err(|e| Error::parquet(&url, e))?;
        let mut row_group_starts = vec![0usize];
        for rg in meta.metadata().row_groups() {
            let last = row_group_starts.last().copied().unwrap_or(0);
            row_group_starts.push(last + usize::try_from(rg.num_rows()).map_err(|_| Error::shard(&url, "negative row count"))?);
        }
        let kv = writer::key_values(meta.metadata().file_metadata().key_value_metadata());
        crate::schema::check_standard(&url, meta.schema())?;
        Ok(ShardReader { location, rel, url, size, meta, row_group_starts, kv })
    }

    /// URL (or absolute path) of the file.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// File size in bytes.
    pub fn size(&self) -> u64 {
        self.size
    }

    /// Arrow schema (with field metadata and the file key-value metadata).
    pub fn schema(&self) -> SchemaRef {
        self.meta.schema().clone()
    }

    /// Parquet metadata (row groups, offset index).
    pub fn parquet_metadata(&self) -> &Arc<ParquetMetaData> {
        self.meta.metadata()
    }

    /// Rows (= frames) in the file.
    pub fn num_rows(&self) -> usize {
        self.row_group_starts.last().copied().unwrap_or(0)
    }

    /// Row count of each row group.
    pub fn row_group_rows(&self) -> Vec<usize> {
        self.row_group_starts.windows(2).map(|w| w[1] - w[0]).collect()
    }

    /// A file key-value metadata entry (`spotlight.fps`, `huggingface`, …).
    pub fn key_value(&self, key: &str) -> Option<&str> {
        self.kv.get(key).map(String::as_str)
    }

    /// `spotlight.fps` of the file.
    pub fn fps(&self) -> Result<f32> {
        let raw = self.key_value(writer::KV_FPS).ok_or_else(|| Error::shard(&self.url, format!("no `{}` key-value metadata", writer::KV_FPS)))?;
        raw.parse().map_err(|_| Error::shard(&self.url, format!("`{}` = {raw:?} is not a number", writer::KV_FPS)))
    }

    /// Camera names from `spotlight.cameras`.
    pub fn cameras(&self) -> Result<Vec<String>> {
        let raw = self.key_value(writer::KV_CAMERAS).unwrap_or("[]");
        serde_json::from_str(raw).map_err(|e| Error::json(&format!("{} ({})", self.url, writer::KV_CAMERAS), &e))
    }

    fn projection(&self, columns: &[&str]) -> Result<(ProjectionMask, Vec<usize>)> {
        let schema = self.meta.schema();
        let mut roots = Vec::with_capacity(columns.len());
        for c in columns {
            let i = schema.index_of(c).map_err(|_| {
                let names: Vec<_> = schema.fields().iter().map(|f| f.name().as_str()).collect();
                Error::shard(&self.url, format!("no column `{c}`; columns: {}", names.join(", ")))
            })?;
            roots.push(i);
        }
        // Root indices, not dotted paths: our column names contain dots.
        roots.sort_unstable();
        roots.dedup();
        Ok((ProjectionMask::roots(self.meta.metadata().file_metadata().schema_descr(), roots.iter().copied()), roots))
    }

    /// Rows `rows` of `columns` (in schema order), fetching only the pages that hold them.
    pub fn read_rows(&self, rows: Range<usize>, columns: &[&str]) -> Result<RecordBatch> {
        let (mask, roots) = self.projection(columns)?;
        self.read_selected(rows, mask, Some(&roots))
    }

    /// Rows `rows` of every column.
    pub fn read_rows_all(&self, rows: Range<usize>) -> Result<RecordBatch> {
        self.read_selected(rows, ProjectionMask::all(), None)
    }

    /// `roots`: the projected column indices (sorted), `None` for all columns.
    fn read_selected(&self, rows: Range<usize>, mask: ProjectionMask, roots: Option<&[usize]>) -> Result<RecordBatch> {
        if rows.start > rows.end || rows.end > self.num_rows() {
            return Err(Error::shard(&self.url, format!("rows {}..{} out of range (file has {})", rows.start, rows.end, self.num_rows())));
        }
        let mut selections = Vec::new();
        for (rg, w) in self.row_group_starts.windows(2).enumerate() {
            let (a, b) = (w[0], w[1]);
            if b <= rows.start || a >= rows.end || rows.is_empty() {
                continue;
            }
            let skip = rows.start.saturating_sub(a);
            let take = rows.end.min(b) - a.max(rows.start);
            let sel = if skip == 0 && take == b - a {
                None
            } else {
                Some(RowSelection::from(vec![RowSelector::skip(skip), RowSelector::select(take)]))
            };
            selections.push(RowGroupSelection::new(rg, sel));
        }
        let decoder = ParquetPushDecoderBuilder::new_with_metadata(self.meta.clone())
            .with_projection(mask)
            .with_batch_size(rows.len().max(1))
            .with_row_group_selections(selections)
            .build()
            .map_err(|e| Error::parquet(&self.url, e))?;
        let batches = self.drain(decoder)?;
        let schema = match (batches.first(), roots) {
            (Some(b), _) => b.schema(),
            (None, Some(r)) => Arc::new(self.schema().project(r).map_err(|e| Error::arrow(&self.url, e))?),
            (None, None) => self.schema(),
        };
        arrow::compute::concat_batches(&schema, &batches).map_err(|e| Error::arrow(&self.url, e))
    }

    fn drain(&self, mut decoder: ParquetPushDecoder) -> Result<Vec<RecordBatch>> {
        let mut out = Vec::new();
        loop {
            match decoder.try_decode().map_err(|e| Error::parquet(&self.url, e))? {
                DecodeResult::NeedsData(ranges) => {
                    let data = self.location.get_ranges(&self.rel, &ranges)?;
                    decoder.push_ranges(ranges, data).map_err(|e| Error::parquet(&self.url, e))?;
                }
                DecodeResult::Data(b) => out.push(b),
                DecodeResult::Finished => return Ok(out),
            }
        }
    }

    /// Streams the whole file row group by row group (bounded memory: one row group at a time).
    pub fn scan(&self, columns: Option<&[&str]>) -> Result<Scan<'_>> {
        let (mask, roots) = match columns {
            Some(c) => {
                let (m, r) = self.projection(c)?;
                (m, Some(r))
            }
            None => (ProjectionMask::all(), None),
        };
        Ok(Scan { reader: self, mask, roots, next: 0 })
    }

    /// Episodes whose rows are `rows` (must start and end on episode boundaries).
    pub fn read_episodes(&self, rows: Range<usize>) -> Result<Vec<Episode>> {
        let batch = self.read_rows_all(rows)?;
        crate::schema::batch_to_episodes(&self.url, &batch, self.fps()?)
    }

    /// Every episode of the file.
    pub fn read_all_episodes(&self) -> Result<Vec<Episode>> {
        self.read_episodes(0..self.num_rows())
    }
}

/// Row-group-at-a-time iterator from [`ShardReader::scan`].
pub struct Scan<'a> {
    reader: &'a ShardReader,
    mask: ProjectionMask,
    roots: Option<Vec<usize>>,
    next: usize,
}

impl Iterator for Scan<'_> {
    type Item = Result<RecordBatch>;
    fn next(&mut self) -> Option<Self::Item> {
        let r = self.reader;
        let (a, b) = (*r.row_group_starts.get(self.next)?, *r.row_group_starts.get(self.next + 1)?);
        self.next += 1;
        Some(r.read_selected(a..b, self.mask.clone(), self.roots.as_deref()))
    }
}

/// Footer + metadata + offset index through the metadata push decoder, starting with one suffix guess.
fn read_metadata(location: &Location, rel: &str, url: &str, size: u64) -> Result<ParquetMetaData> {
    let mut decoder = ParquetMetaDataPushDecoder::try_new(size)
        .map_err(|e| Error::parquet(url, e))?
        .with_column_index_policy(PageIndexPolicy::Skip)
        .with_offset_index_policy(PageIndexPolicy::Optional);
    let guess = size.saturating_sub(FOOTER_GUESS)..size;
    let bytes = location.get_range(rel, guess.clone())?;
    decoder.push_range(guess, bytes).map_err(|e| Error::parquet(url, e))?;
    loop {
        match decoder.try_decode().map_err(|e| Error::parquet(url, e))? {
            DecodeResult::NeedsData(ranges) => {
                let data = location.get_ranges(rel, &ranges)?;
                decoder.push_ranges(ranges, data).map_err(|e| Error::parquet(url, e))?;
            }
            DecodeResult::Data(m) => return Ok(m),
            DecodeResult::Finished => return Err(Error::shard(url, "no Parquet metadata")),
        }
    }
}
