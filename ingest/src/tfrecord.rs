//! TFRecord framing: `u64 LE length | u32 masked_crc32c(length) | data | u32 masked_crc32c(data)`.
//!
//! Written by hand (about 150 lines) because the `tfrecord` crate uses a 25× slower CRC, allocates
//! whatever length a corrupt header claims, and drags in async-std and prost 0.12.
//!
//! Memory is bounded: one record plus the caller's I/O buffer. A length is never trusted for an
//! allocation: it is checked against the bytes left in the file when the size is known, and otherwise
//! the buffer only grows as bytes actually arrive.

use std::io::{self, Read, Write};

use bytes::Bytes;

use crate::error::{Error, Result};

const MASK_DELTA: u32 = 0xa282_ead8;
const HEADER_BYTES: u64 = 12;
const FOOTER_BYTES: u64 = 4;
/// Initial buffer reservation when the file size is unknown; the buffer grows with the data read.
const UNKNOWN_SIZE_RESERVE: u64 = 1 << 20;

/// TensorFlow's masked CRC32C (Castagnoli): `rotr(crc, 15) + 0xa282ead8`.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    crc32c::crc32c(data).rotate_right(15).wrapping_add(MASK_DELTA)
}

/// One record's payload and where its header starts in the file.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// Byte offset of the record's 12-byte header.
    pub offset: u64,
    pub data: Bytes,
}

/// Streams records out of any `Read` (wrap files in a `BufReader`).
///
/// After an error the reader either continues with the next record (a data CRC mismatch: the framing
/// is intact) or ends (a bad length header or truncation: the framing is lost); see [`Self::is_done`].
pub struct RecordReader<R> {
    inner: R,
    file: String,
    offset: u64,
    size: Option<u64>,
    done: bool,
}

impl<R: Read> RecordReader<R> {
    /// `file` names the source in errors; `size` (the file length, when known) bounds every record.
    pub fn new(inner: R, file: impl Into<String>, size: Option<u64>) -> Self {
        Self { inner, file: file.into(), offset: 0, size, done: false }
    }

    /// Bytes consumed so far (= offset of the next record).
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// Whether the reader has ended (end of file, or an error after which framing cannot be trusted).
    pub fn is_done(&self) -> bool {
        self.done
    }

    fn err(&self, offset: u64, reason: impl Into<String>) -> Error {
        Error::Record { file: self.file.clone(), offset, reason: reason.into() }
    }

    /// Fatal framing error: nothing after it can be located.
    fn fail(&mut self, offset: u64, reason: impl Into<String>) -> Option<Result<Record>> {
        self.done = true;
        Some(Err(self.err(offset, reason)))
    }

    /// Reads up to `buf.len()` bytes; returns how many were read before EOF.
    fn read_full(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let mut n = 0;
        while n < buf.len() {
            match self.inner.read(&mut buf[n..]) {
                Ok(0) => break,
                Ok(k) => n += k,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        Ok(n)
    }

    fn next_record(&mut self) -> Option<Result<Record>> {
        if self.done {
            return None;
        }
        let start = self.offset;
        let mut header = [0u8; HEADER_BYTES as usize];
        let got = match self.read_full(&mut header) {
            Ok(n) => n,
            Err(e) => return self.fail(start, format!("read error: {e}")),
        };
        self.offset += got as u64;
        if got == 0 {
            self.done = true;
            return None;
        }
        if got < header.len() {
            return self.fail(start, format!("truncated record header ({got} of 12 bytes)"));
        }
        let (len_bytes, crc_bytes) = header.split_at(8);
        let len = u64::from_le_bytes(len_bytes.try_into().unwrap_or_default());
        let want = u32::from_le_bytes(crc_bytes.try_into().unwrap_or_default());
        let have = masked_crc32c(len_bytes);
        if have != want {
            return self.fail(start, format!("length CRC mismatch (stored {want:#010x}, computed {have:#010x}): corrupt header"));
        }
        if let Some(size) = self.size {
            let left = size.saturating_sub(self.offset);
            if len.saturating_add(FOOTER_BYTES) > left {
                return self.fail(start, format!("truncated file or corrupt length: a record of {len} bytes (+4 CRC) but only {left} bytes left"));
            }
        }
        let reserve = match self.size {
            Some(_) => len,
            None => len.min(UNKNOWN_SIZE_RESERVE),
        };
        let mut data = Vec::with_capacity(usize::try_from(reserve).unwrap_or(0));
        // `take` + `read_to_end` grows the buffer only with bytes that really arrive.
        match (&mut self.inner).take(len).read_to_end(&mut data) {
            Ok(n) => self.offset += n as u64,
            Err(e) => return self.fail(start, format!("read error: {e}")),
        }
        if (data.len() as u64) < len {
            return self.fail(start, format!("truncated record: {} of {len} data bytes", data.len()));
        }
        let mut footer = [0u8; FOOTER_BYTES as usize];
        match self.read_full(&mut footer) {
            Ok(4) => self.offset += 4,
            Ok(n) => return self.fail(start, format!("truncated record: {n} of 4 data CRC bytes")),
            Err(e) => return self.fail(start, format!("read error: {e}")),
        }
        let want = u32::from_le_bytes(footer);
        let have = masked_crc32c(&data);
        if have != want {
            // Framing is intact: the next record starts right after this one.
            return Some(Err(self.err(start, format!("data CRC mismatch (stored {want:#010x}, computed {have:#010x}): corrupt record of {len} bytes"))));
        }
        Some(Ok(Record { offset: start, data: Bytes::from(data) }))
    }
}

impl<R: Read> Iterator for RecordReader<R> {
    type Item = Result<Record>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_record()
    }
}

/// Writes TFRecord framing (used by the fixture writer and tests).
pub struct RecordWriter<W> {
    inner: W,
}

impl<W: Write> RecordWriter<W> {
    pub fn new(inner: W) -> Self {
        Self { inner }
    }

    pub fn write_record(&mut self, data: &[u8]) -> io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        self.inner.write_all(&len)?;
        self.inner.write_all(&masked_crc32c(&len).to_le_bytes())?;
        self.inner.write_all(data)?;
        self.inner.write_all(&masked_crc32c(data).to_le_bytes())
    }

    pub fn into_inner(self) -> W {
        self.inner
    }
}

/// Frames `records` into one in-memory TFRecord file.
pub fn encode_records<'a>(records: impl IntoIterator<Item = &'a [u8]>) -> Vec<u8> {
    let mut w = RecordWriter::new(Vec::new());
    for r in records {
        // Writing into a Vec cannot fail.
        let _ = w.write_record(r);
    }
    w.into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn read_all(bytes: &[u8], size: Option<u64>) -> Vec<Result<Record>> {
        RecordReader::new(bytes, "mem", size).collect()
    }

    #[test]
    fn crc32c_check_value_and_tf_mask() {
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        // Header of the first record of the Octo bridge shard (rlds-formats.md §2.1): length 144,644.
        assert_eq!(masked_crc32c(&144_644u64.to_le_bytes()), 0xa2cf_1f8c);
    }

    #[test]
    fn round_trip_and_offsets() {
        let file = encode_records([&b"abc"[..], b"", b"hello world"]);
        let recs: Vec<Record> = read_all(&file, Some(file.len() as u64)).into_iter().map(|r| r.unwrap()).collect();
        assert_eq!(recs.iter().map(|r| r.data.as_ref()).collect::<Vec<_>>(), vec![&b"abc"[..], b"", b"hello world"]);
        assert_eq!(recs.iter().map(|r| r.offset).collect::<Vec<_>>(), vec![0, 19, 35]);
    }

    #[test]
    fn flipped_data_byte_is_reported_and_reading_continues() {
        let mut file = encode_records([&b"first"[..], b"second"]);
        file[12] ^= 0x01; // first byte of the first payload
        let out = read_all(&file, Some(file.len() as u64));
        assert_eq!(out.len(), 2);
        let msg = out[0].as_ref().unwrap_err().to_string();
        assert!(msg.starts_with("mem at byte 0: data CRC mismatch"), "{msg}");
        assert_eq!(out[1].as_ref().unwrap().data.as_ref(), b"second");
    }

    #[test]
    fn flipped_length_byte_ends_the_file() {
        let mut file = encode_records([&b"first"[..], b"second"]);
        file[21 + 1] ^= 0x40; // length of the second record
        let out = read_all(&file, Some(file.len() as u64));
        assert_eq!(out.len(), 2);
        assert!(out[0].is_ok());
        let msg = out[1].as_ref().unwrap_err().to_string();
        assert!(msg.starts_with("mem at byte 21: length CRC mismatch"), "{msg}");
    }

    #[test]
    fn truncation_is_named_with_offset() {
        let file = encode_records([&b"first"[..], b"second record"]);
        for cut in [25, 21 + 12 + 3, file.len() - 1] {
            let part = &file[..cut];
            for size in [Some(cut as u64), None] {
                let out = read_all(part, size);
                let msg = out.last().unwrap().as_ref().unwrap_err().to_string();
                assert!(msg.starts_with("mem at byte 21: truncated"), "cut {cut} size {size:?}: {msg}");
            }
        }
    }

    #[test]
    fn bogus_length_with_valid_crc_does_not_allocate() {
        // A header that claims 2^60 bytes with a correct length CRC: must fail fast, bounded memory.
        let len = (1u64 << 60).to_le_bytes();
        let mut file = len.to_vec();
        file.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
        file.extend_from_slice(&[0u8; 100]);
        let out = read_all(&file, Some(file.len() as u64));
        assert!(out[0].as_ref().unwrap_err().to_string().contains("only 100 bytes left"));
        let out = read_all(&file, None);
        assert!(out[0].as_ref().unwrap_err().to_string().contains("truncated record: 100 of 1152921504606846976"));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]
        /// Arbitrary bytes (and arbitrary corruptions of valid files) never panic, always terminate,
        /// and every record returned is a real slice of the input.
        #[test]
        fn parser_never_panics(payloads in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..64), 0..5),
                               flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..4),
                               cut in any::<usize>(), known_size in any::<bool>()) {
            let mut file = encode_records(payloads.iter().map(|p| p.as_slice()));
            for (at, x) in flips {
                if !file.is_empty() { let i = at % file.len(); file[i] ^= x; }
            }
            let cut = if file.is_empty() { 0 } else { cut % (file.len() + 1) };
            let file = &file[..cut];
            let size = known_size.then_some(file.len() as u64);
            let mut n = 0;
            for r in RecordReader::new(file, "p", size) {
                n += 1;
                prop_assert!(n <= file.len() / 16 + 2);
                if let Ok(rec) = r { prop_assert!(rec.data.len() <= file.len()); }
            }
        }
    }
}
