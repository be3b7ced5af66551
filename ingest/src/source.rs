//! Opening a source shard as a `Read`: local files through a buffered `File`, object stores (gs://,
//! s3://, http(s)://) through bounded range requests, so a multi-GB shard never sits in memory and no
//! single request runs into the store's whole-request timeout.

use std::io::{self, BufReader, Read};

use bytes::{Buf, Bytes};
use spotlight_shards::Location;

use crate::error::{Error, Result};

/// Bytes fetched per range request round (split further, and fetched concurrently, by the storage layer).
pub const RANGE_CHUNK: u64 = 32 << 20;
/// Local read buffer.
const LOCAL_BUFFER: usize = 1 << 20;

/// A `Read` over `rel` in `loc`, fetching `chunk` bytes at a time.
pub struct RangeReader {
    loc: Location,
    rel: String,
    size: u64,
    pos: u64,
    chunk: u64,
    buf: Bytes,
}

impl RangeReader {
    pub fn new(loc: Location, rel: &str, size: u64, chunk: u64) -> Self {
        RangeReader { loc, rel: rel.to_string(), size, pos: 0, chunk: chunk.max(1), buf: Bytes::new() }
    }
}

impl Read for RangeReader {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        if !self.buf.has_remaining() {
            if self.pos >= self.size || out.is_empty() {
                return Ok(0);
            }
            let end = (self.pos + self.chunk).min(self.size);
            self.buf = self.loc.get_range(&self.rel, self.pos..end).map_err(io::Error::other)?;
            self.pos = end;
        }
        let n = out.len().min(self.buf.remaining());
        self.buf.copy_to_slice(&mut out[..n]);
        Ok(n)
    }
}

/// An open source file: its reader, its size and its URL (for messages).
pub struct SourceFile {
    pub reader: Box<dyn Read + Send>,
    pub size: u64,
    pub url: String,
}

/// Opens `rel` under `loc` for streaming.
pub fn open(loc: &Location, rel: &str) -> Result<SourceFile> {
    let url = loc.url_of(rel);
    if let Some(dir) = loc.local_dir() {
        let path = dir.join(rel);
        let file = std::fs::File::open(&path).map_err(|e| Error::io(&path, e))?;
        let size = file.metadata().map_err(|e| Error::io(&path, e))?.len();
        return Ok(SourceFile { reader: Box::new(BufReader::with_capacity(LOCAL_BUFFER, file)), size, url });
    }
    let size = loc.size(rel)?;
    Ok(SourceFile { reader: Box::new(RangeReader::new(loc.clone(), rel, size, RANGE_CHUNK)), size, url })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tfrecord::{encode_records, RecordReader};

    #[test]
    fn range_reads_through_an_object_store_match_local_reads() {
        let payloads: Vec<Vec<u8>> = (0..50).map(|i| vec![i as u8; 1000 + i * 37]).collect();
        let file = encode_records(payloads.iter().map(|p| p.as_slice()));
        let loc = Location::in_memory();
        loc.put_atomic("a/shard.tfrecord", Bytes::from(file.clone())).unwrap();
        // A tiny chunk makes records straddle many range requests.
        let reader = RangeReader::new(loc.clone(), "a/shard.tfrecord", file.len() as u64, 777);
        let got: Vec<Vec<u8>> = RecordReader::new(reader, "mem", Some(file.len() as u64)).map(|r| r.unwrap().data.to_vec()).collect();
        assert_eq!(got, payloads);
        let stats = loc.io_stats();
        assert_eq!(stats.bytes, file.len() as u64);
        assert_eq!(stats.requests, (file.len() as u64).div_ceil(777));
    }
}
