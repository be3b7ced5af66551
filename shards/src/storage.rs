//! Storage URLs → one sync facade over local files and `object_store` (GCS, S3, HTTP, in-memory).
//!
//! This is the only place that builds an `ObjectStore`. Local paths use `std::fs` directly (positional
//! reads, temp name + rename), everything else goes through `object_store` on a private tokio runtime.
//! Object-store reads are split into bounded ranges (`MAX_REQUEST_BYTES`) because object_store's
//! default 30 s timeout covers a whole request including its body.

use std::fs::File;
use std::future::Future;
use std::io::Write;
use std::ops::Range;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};

use bytes::{Bytes, BytesMut};
use futures::TryStreamExt;
use object_store::path::Path as StorePath;
use object_store::{ObjectStore, ObjectStoreExt, PutPayload, WriteMultipart};
use sha2::{Digest, Sha256};

use crate::error::{Error, Result};

/// Largest single range request sent to an object store; larger reads are split (and run concurrently).
pub const MAX_REQUEST_BYTES: u64 = 8 << 20;
/// Multipart upload part size (S3 needs ≥ 5 MiB for all but the last part).
const UPLOAD_PART_BYTES: usize = 16 << 20;
/// Parts in flight per upload; bounds a writer's upload memory to about this × part size.
const UPLOAD_CONCURRENCY: usize = 4;

/// A shard root (or any directory / bucket prefix) that relative paths are resolved against.
#[derive(Clone)]
pub struct Location {
    backend: Backend,
    url: String,
    stats: Arc<Counters>,
}

#[derive(Clone)]
enum Backend {
    Local(PathBuf),
    Store { store: Arc<dyn ObjectStore>, prefix: StorePath },
}

#[derive(Default)]
struct Counters {
    requests: AtomicU64,
    bytes: AtomicU64,
}

/// Read requests and bytes fetched through one `Location` (and its clones) so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct IoStats {
    pub requests: u64,
    pub bytes: u64,
}

/// One object found by [`Location::list`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObjectInfo {
    /// Path relative to the location root, `/`-separated.
    pub path: String,
    pub size: u64,
}

impl std::fmt::Debug for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("Location").field(&self.url).finish()
    }
}

impl Location {
    /// Parses a local path, `file://`, `gs://bucket/prefix`, `s3://bucket/prefix` or `http(s)://…` URL.
    ///
    /// GCS and S3 are anonymous (unsigned requests, for public buckets) unless credentials are configured
    /// in the environment; `SPOTLIGHT_STORAGE_ANONYMOUS=1|0` forces either way.
    pub fn parse(s: &str) -> Result<Self> {
        let trimmed = s.trim();
        if trimmed.is_empty() {
            return Err(bad(s, "empty location"));
        }
        let Some((scheme, rest)) = trimmed.split_once("://") else {
            return Self::local(trimmed);
        };
        let rest = rest.trim_end_matches('/');
        match scheme {
            "file" => {
                let url = url::Url::parse(trimmed).map_err(|e| bad(s, e.to_string()))?;
                let path = url.to_file_path().map_err(|()| bad(s, "not a local file URL"))?;
                Self::local(path)
            }
            "gs" | "s3" => {
                let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
                if bucket.is_empty() {
                    return Err(bad(s, "missing bucket name"));
                }
                let store = build_bucket_store(scheme, bucket).map_err(|e| bad(s, e.to_string()))?;
                let prefix = StorePath::parse(prefix).map_err(|e| bad(s, e.to_string()))?;
                Ok(Self::from_parts(store, prefix, format!("{scheme}://{rest}")))
            }
            "http" | "https" => {
                let url = format!("{scheme}://{rest}");
                let store = object_store::http::HttpBuilder::new()
                    .with_url(url.clone())
                    .with_retry(retry_config())
                    // An explicit http:// URL is consent to plain HTTP (object_store refuses it by default).
                    .with_client_options(client_options().with_allow_http(scheme == "http"))
                    .build()
                    .map_err(|e| bad(s, e.to_string()))?;
                Ok(Self::from_parts(Arc::new(store), StorePath::default(), url))
            }
            other => Err(bad(s, format!("unsupported scheme `{other}` (use a path, file://, gs://, s3://, http(s)://)"))),
        }
    }

    /// A local directory (need not exist yet; writers create it).
    pub fn local(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let abs = std::path::absolute(dir).map_err(|e| Error::io(dir.display(), e))?;
        let url = abs.display().to_string();
        Ok(Location { backend: Backend::Local(abs), url, stats: Arc::default() })
    }

    /// Wraps any object store (tests use `object_store::memory::InMemory`); `url` is used in messages.
    pub fn from_store(store: Arc<dyn ObjectStore>, url: &str) -> Self {
        let url = if url.ends_with("://") { url } else { url.trim_end_matches('/') };
        Self::from_parts(store, StorePath::default(), url.to_string())
    }

    /// A fresh, empty in-memory store (for tests and benchmarks).
    pub fn in_memory() -> Self {
        Self::from_store(Arc::new(object_store::memory::InMemory::new()), "memory://")
    }

    fn from_parts(store: Arc<dyn ObjectStore>, prefix: StorePath, url: String) -> Self {
        Location { backend: Backend::Store { store, prefix }, url, stats: Arc::default() }
    }

    /// The root as given (absolute path for local roots, URL otherwise), without a trailing `/`.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Full URL (or absolute path) of `rel`, for messages and manifests.
    pub fn url_of(&self, rel: &str) -> String {
        if rel.is_empty() { self.url.clone() } else { format!("{}/{}", self.url, rel) }
    }

    /// The local directory, when this is a local location.
    pub fn local_dir(&self) -> Option<&Path> {
        match &self.backend {
            Backend::Local(p) => Some(p),
            Backend::Store { .. } => None,
        }
    }

    /// A location for the sub-directory `rel` (sharing the store connection and I/O counters).
    pub fn join(&self, rel: &str) -> Result<Location> {
        let rel = rel.trim_end_matches('/');
        check_rel(&self.url, rel)?;
        let backend = match &self.backend {
            Backend::Local(p) => Backend::Local(p.join(rel)),
            Backend::Store { store, prefix } => {
                Backend::Store { store: store.clone(), prefix: self.store_path(prefix, rel)? }
            }
        };
        Ok(Location { backend, url: self.url_of(rel), stats: self.stats.clone() })
    }

    /// Resolves a manifest path: relative paths against this root, absolute URLs/paths on their own.
    /// Returns the location holding the file and the file's path relative to it.
    pub fn resolve(&self, path: &str) -> Result<(Location, String)> {
        if path.contains("://") || path.starts_with('/') {
            let (dir, name) = path.rsplit_once('/').ok_or_else(|| bad(path, "no file name"))?;
            let dir = if dir.is_empty() { "/" } else { dir };
            let loc = if dir.ends_with(':') || dir.ends_with(":/") {
                return Err(bad(path, "no file name"));
            } else {
                Location::parse(dir)?
            };
            Ok((loc, name.to_string()))
        } else {
            check_rel(&self.url, path)?;
            Ok((self.clone(), path.to_string()))
        }
    }

    /// Requests and bytes read so far through this location (clones and `join`s share the counters).
    pub fn io_stats(&self) -> IoStats {
        IoStats { requests: self.stats.requests.load(Ordering::Relaxed), bytes: self.stats.bytes.load(Ordering::Relaxed) }
    }

    fn count(&self, requests: u64, bytes: u64) {
        self.stats.requests.fetch_add(requests, Ordering::Relaxed);
        self.stats.bytes.fetch_add(bytes, Ordering::Relaxed);
    }

    fn store_path(&self, prefix: &StorePath, rel: &str) -> Result<StorePath> {
        let full = if prefix.as_ref().is_empty() { rel.to_string() } else { format!("{prefix}/{rel}") };
        StorePath::parse(&full).map_err(|e| bad(&self.url_of(rel), e.to_string()))
    }

    fn local_file(&self, root: &Path, rel: &str) -> Result<PathBuf> {
        check_rel(&self.url, rel)?;
        Ok(root.join(rel))
    }

    /// Size of `rel` in bytes.
    pub fn size(&self, rel: &str) -> Result<u64> {
        let url = self.url_of(rel);
        match &self.backend {
            Backend::Local(root) => {
                let p = self.local_file(root, rel)?;
                std::fs::metadata(&p).map(|m| m.len()).map_err(|e| io_err(&url, e))
            }
            Backend::Store { store, prefix } => {
                check_rel(&self.url, rel)?;
                let path = self.store_path(prefix, rel)?;
                let meta = block_on(store.head(&path))?.map_err(|e| store_err(&url, e))?;
                Ok(meta.size)
            }
        }
    }

    /// Whether `rel` exists.
    pub fn exists(&self, rel: &str) -> Result<bool> {
        match self.size(rel) {
            Ok(_) => Ok(true),
            Err(Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(e),
        }
    }

    /// The whole object (read in bounded ranges).
    pub fn get(&self, rel: &str) -> Result<Bytes> {
        let size = self.size(rel)?;
        self.get_range(rel, 0..size)
    }

    /// Bytes `range` of `rel`; an error if the object is shorter.
    pub fn get_range(&self, rel: &str, range: Range<u64>) -> Result<Bytes> {
        let mut v = self.get_ranges(rel, std::slice::from_ref(&range))?;
        v.pop().ok_or_else(|| bad(&self.url_of(rel), "range read returned nothing"))
    }

    /// Several ranges of `rel` at once (coalesced and fetched concurrently on object stores).
    pub fn get_ranges(&self, rel: &str, ranges: &[Range<u64>]) -> Result<Vec<Bytes>> {
        let url = self.url_of(rel);
        if let Some(r) = ranges.iter().find(|r| r.start > r.end) {
            return Err(bad(&url, format!("invalid byte range {}..{}", r.start, r.end)));
        }
        let total: u64 = ranges.iter().map(|r| r.end - r.start).sum();
        match &self.backend {
            Backend::Local(root) => {
                let p = self.local_file(root, rel)?;
                let file = File::open(&p).map_err(|e| io_err(&url, e))?;
                let out = ranges
                    .iter()
                    .map(|r| read_at(&file, &url, r.clone()))
                    .collect::<Result<Vec<_>>>()?;
                self.count(ranges.len() as u64, total);
                Ok(out)
            }
            Backend::Store { store, prefix } => {
                check_rel(&self.url, rel)?;
                let path = self.store_path(prefix, rel)?;
                // Split big ranges so no single request runs into the whole-request timeout.
                let mut pieces = Vec::new();
                let mut owner = Vec::new();
                for (i, r) in ranges.iter().enumerate() {
                    let mut start = r.start;
                    while start < r.end {
                        let end = (start + MAX_REQUEST_BYTES).min(r.end);
                        pieces.push(start..end);
                        owner.push(i);
                        start = end;
                    }
                }
                let fetched = block_on(store.get_ranges(&path, &pieces))?.map_err(|e| store_err(&url, e))?;
                self.count(pieces.len() as u64, total);
                let mut out: Vec<BytesMut> = ranges.iter().map(|r| BytesMut::with_capacity((r.end - r.start) as usize)).collect();
                for ((piece, bytes), i) in pieces.iter().zip(fetched).zip(owner) {
                    if bytes.len() as u64 != piece.end - piece.start {
                        return Err(bad(&url, format!("short read at byte {}: got {} of {} bytes", piece.start, bytes.len(), piece.end - piece.start)));
                    }
                    if let Some(buf) = out.get_mut(i) {
                        buf.extend_from_slice(&bytes);
                    }
                }
                Ok(out.into_iter().map(BytesMut::freeze).collect())
            }
        }
    }

    /// Streams `rel` front to back in `chunk`-sized reads (bounded memory), calling `f` on each chunk.
    /// Returns the number of bytes read.
    pub fn read_chunks(&self, rel: &str, chunk: u64, mut f: impl FnMut(&[u8])) -> Result<u64> {
        let size = self.size(rel)?;
        let chunk = chunk.max(1);
        let mut start = 0;
        while start < size {
            let end = (start + chunk).min(size);
            let bytes = self.get_range(rel, start..end)?;
            f(&bytes);
            start = end;
        }
        Ok(size)
    }

    /// Every object under `prefix` (relative to the root, recursive), sorted by path. Local listing
    /// skips dot-files: unfinished writes live under hidden temporary names.
    pub fn list(&self, prefix: &str) -> Result<Vec<ObjectInfo>> {
        let prefix = prefix.trim_end_matches('/');
        let mut out = Vec::new();
        match &self.backend {
            Backend::Local(root) => {
                let dir = if prefix.is_empty() { root.clone() } else { self.local_file(root, prefix)? };
                if dir.is_dir() {
                    walk(root, &dir, &mut out)?;
                }
            }
            Backend::Store { store, prefix: root } => {
                let p = if prefix.is_empty() { root.clone() } else { self.store_path(root, prefix)? };
                let url = self.url_of(prefix);
                let metas: Vec<_> = block_on(store.list(Some(&p)).try_collect::<Vec<_>>())?.map_err(|e| store_err(&url, e))?;
                let root_str = root.as_ref();
                for m in metas {
                    let full = m.location.as_ref();
                    let rel = if root_str.is_empty() { full } else { full.strip_prefix(root_str).map(|s| s.trim_start_matches('/')).unwrap_or(full) };
                    out.push(ObjectInfo { path: rel.to_string(), size: m.size });
                }
            }
        }
        out.sort_by(|a, b| a.path.cmp(&b.path));
        Ok(out)
    }

    /// Writes `bytes` to `rel` so that readers see either the old object or the complete new one:
    /// temp name + fsync + rename locally, a single PUT on object stores.
    pub fn put_atomic(&self, rel: &str, bytes: Bytes) -> Result<()> {
        let url = self.url_of(rel);
        match &self.backend {
            Backend::Local(root) => {
                let dest = self.local_file(root, rel)?;
                let tmp = temp_sibling(&dest, &url)?;
                let result = (|| {
                    let mut f = File::create(&tmp).map_err(|e| io_err(&url, e))?;
                    f.write_all(&bytes).map_err(|e| io_err(&url, e))?;
                    f.sync_all().map_err(|e| io_err(&url, e))?;
                    commit_rename(&tmp, &dest, &url)
                })();
                if result.is_err() {
                    let _ = std::fs::remove_file(&tmp);
                }
                result
            }
            Backend::Store { store, prefix } => {
                check_rel(&self.url, rel)?;
                let path = self.store_path(prefix, rel)?;
                block_on(store.put(&path, PutPayload::from_bytes(bytes)))?.map_err(|e| store_err(&url, e))?;
                Ok(())
            }
        }
    }

    /// Deletes `rel` (no error if it does not exist).
    pub fn delete(&self, rel: &str) -> Result<()> {
        let url = self.url_of(rel);
        match &self.backend {
            Backend::Local(root) => match std::fs::remove_file(self.local_file(root, rel)?) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(io_err(&url, e)),
                _ => Ok(()),
            },
            Backend::Store { store, prefix } => {
                check_rel(&self.url, rel)?;
                let path = self.store_path(prefix, rel)?;
                match block_on(store.delete(&path))? {
                    Err(object_store::Error::NotFound { .. }) | Ok(()) => Ok(()),
                    Err(e) => Err(store_err(&url, e)),
                }
            }
        }
    }

    /// Opens a streaming, hashing sink for `rel` that becomes visible only on [`Sink::commit`].
    pub(crate) fn create_sink(&self, rel: &str) -> Result<Sink> {
        let url = self.url_of(rel);
        let kind = match &self.backend {
            Backend::Local(root) => {
                let dest = self.local_file(root, rel)?;
                let tmp = temp_sibling(&dest, &url)?;
                let file = File::create(&tmp).map_err(|e| io_err(&url, e))?;
                SinkKind::Local { file: Some(std::io::BufWriter::with_capacity(1 << 20, file)), tmp, dest }
            }
            Backend::Store { store, prefix } => {
                check_rel(&self.url, rel)?;
                let path = self.store_path(prefix, rel)?;
                let upload = block_on(store.put_multipart(&path))?.map_err(|e| store_err(&url, e))?;
                SinkKind::Upload(Some(WriteMultipart::new_with_chunk_size(upload, UPLOAD_PART_BYTES)))
            }
        };
        Ok(Sink { kind, url, hasher: Sha256::new(), bytes: 0 })
    }
}

/// A write in progress: hashes and counts what passes through; invisible until committed, removed
/// (temp file deleted / multipart upload aborted) when dropped uncommitted.
pub(crate) struct Sink {
    kind: SinkKind,
    url: String,
    hasher: Sha256,
    bytes: u64,
}

enum SinkKind {
    Local { file: Option<std::io::BufWriter<File>>, tmp: PathBuf, dest: PathBuf },
    Upload(Option<WriteMultipart>),
}

impl Sink {
    /// Makes the object visible under its final name; returns (sha256 hex, size).
    pub(crate) fn commit(mut self) -> Result<(String, u64)> {
        let url = self.url.clone();
        match &mut self.kind {
            SinkKind::Local { file, tmp, dest } => {
                let f = file.take().ok_or_else(|| bad(&url, "sink already closed"))?;
                let f = f.into_inner().map_err(|e| io_err(&url, e.into_error()))?;
                f.sync_all().map_err(|e| io_err(&url, e))?;
                drop(f);
                commit_rename(tmp, dest, &url)?;
            }
            SinkKind::Upload(up) => {
                let up = up.take().ok_or_else(|| bad(&url, "sink already closed"))?;
                block_on(up.finish())?.map_err(|e| store_err(&url, e))?;
            }
        }
        let digest = std::mem::take(&mut self.hasher).finalize();
        Ok((hex::encode(digest), self.bytes))
    }
}

impl Write for Sink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match &mut self.kind {
            SinkKind::Local { file: Some(f), .. } => {
                let n = f.write(buf)?;
                self.hasher.update(&buf[..n]);
                self.bytes += n as u64;
                Ok(n)
            }
            SinkKind::Upload(Some(up)) => {
                let rt = runtime().map_err(std::io::Error::other)?;
                if tokio::runtime::Handle::try_current().is_ok() {
                    return Err(std::io::Error::other(Error::AsyncContext));
                }
                // Back-pressure: at most UPLOAD_CONCURRENCY parts in flight.
                rt.block_on(up.wait_for_capacity(UPLOAD_CONCURRENCY)).map_err(std::io::Error::other)?;
                let _guard = rt.enter(); // `write` spawns part uploads onto the runtime
                up.write(buf);
                self.hasher.update(buf);
                self.bytes += buf.len() as u64;
                Ok(buf.len())
            }
            _ => Err(std::io::Error::other("write after close")),
        }
    }
    fn flush(&mut self) -> std::io::Result<()> {
        match &mut self.kind {
            SinkKind::Local { file: Some(f), .. } => f.flush(),
            _ => Ok(()),
        }
    }
}

impl Drop for Sink {
    fn drop(&mut self) {
        match &mut self.kind {
            SinkKind::Local { file, tmp, .. } => {
                if file.take().is_some() {
                    let _ = std::fs::remove_file(&*tmp);
                }
            }
            SinkKind::Upload(up) => {
                if let Some(up) = up.take() {
                    // Best effort: an unfinished multipart upload is never visible; abort frees its parts.
                    if let Err(e) = block_on(up.abort()).and_then(|r| r.map_err(|e| store_err(&self.url, e))) {
                        tracing::warn!("{}: aborting unfinished upload: {e}", self.url);
                    }
                }
            }
        }
    }
}

fn bad(url: &str, reason: impl Into<String>) -> Error {
    Error::BadLocation { url: url.to_string(), reason: reason.into() }
}

fn io_err(url: &str, e: std::io::Error) -> Error {
    if e.kind() == std::io::ErrorKind::NotFound { Error::NotFound { url: url.to_string() } } else { Error::io(url, e) }
}

fn store_err(url: &str, e: object_store::Error) -> Error {
    match e {
        object_store::Error::NotFound { .. } => Error::NotFound { url: url.to_string() },
        source => Error::Store { url: url.to_string(), source },
    }
}

/// Relative paths are `/`-separated, non-empty segments, no `.`/`..` (a manifest must not escape its root).
fn check_rel(root: &str, rel: &str) -> Result<()> {
    if rel.is_empty() {
        return Err(bad(root, "empty relative path"));
    }
    if rel.starts_with('/') || rel.contains('\\') || rel.split('/').any(|s| s.is_empty() || s == "." || s == "..") {
        return Err(bad(&format!("{root}/{rel}"), "relative paths must be plain `a/b/c` segments (no `..`, `.`, `//`, leading `/`)"));
    }
    Ok(())
}

fn read_at(file: &File, url: &str, r: Range<u64>) -> Result<Bytes> {
    let len = usize::try_from(r.end - r.start).map_err(|_| bad(url, "range too large"))?;
    let mut buf = vec![0u8; len];
    file.read_exact_at(&mut buf, r.start).map_err(|e| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            bad(url, format!("byte range {}..{} is past the end of the file", r.start, r.end))
        } else {
            Error::io(url, e)
        }
    })?;
    Ok(Bytes::from(buf))
}

fn walk(root: &Path, dir: &Path, out: &mut Vec<ObjectInfo>) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir.display(), e))?;
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir.display(), e))?;
        let name = entry.file_name();
        if name.to_string_lossy().starts_with('.') {
            continue;
        }
        let path = entry.path();
        let ft = entry.file_type().map_err(|e| Error::io(path.display(), e))?;
        if ft.is_dir() {
            walk(root, &path, out)?;
        } else if ft.is_file() {
            let size = entry.metadata().map_err(|e| Error::io(path.display(), e))?.len();
            let rel = path.strip_prefix(root).unwrap_or(&path);
            let rel = rel.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join("/");
            out.push(ObjectInfo { path: rel, size });
        }
    }
    Ok(())
}

/// `.<name>.tmp-<pid>-<n>` next to `dest`; creates the parent directory.
fn temp_sibling(dest: &Path, url: &str) -> Result<PathBuf> {
    static SEQ: AtomicU64 = AtomicU64::new(0);
    let parent = dest.parent().ok_or_else(|| bad(url, "no parent directory"))?;
    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent.display(), e))?;
    let name = dest.file_name().ok_or_else(|| bad(url, "no file name"))?.to_string_lossy();
    let n = SEQ.fetch_add(1, Ordering::Relaxed);
    Ok(parent.join(format!(".{name}.tmp-{}-{n}", std::process::id())))
}

fn commit_rename(tmp: &Path, dest: &Path, url: &str) -> Result<()> {
    std::fs::rename(tmp, dest).map_err(|e| io_err(url, e))?;
    // Make the rename itself durable (best effort: not every file system supports fsync on directories).
    if let Some(d) = dest.parent().and_then(|p| File::open(p).ok()) {
        let _ = d.sync_all();
    }
    Ok(())
}

fn runtime() -> Result<&'static tokio::runtime::Runtime> {
    static RT: OnceLock<std::result::Result<tokio::runtime::Runtime, String>> = OnceLock::new();
    RT.get_or_init(|| {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(4)
            .thread_name("shards-io")
            .enable_all()
            .build()
            .map_err(|e| e.to_string())
    })
    .as_ref()
    .map_err(|e| Error::io("tokio runtime", std::io::Error::other(e.clone())))
}

/// Runs `f` to completion on the storage runtime; refuses (instead of panicking) inside another runtime.
fn block_on<F: Future>(f: F) -> Result<F::Output> {
    if tokio::runtime::Handle::try_current().is_ok() {
        return Err(Error::AsyncContext);
    }
    Ok(runtime()?.block_on(f))
}

fn env_flag(name: &str) -> Option<bool> {
    match std::env::var(name).ok()?.to_ascii_lowercase().as_str() {
        "1" | "true" | "yes" => Some(true),
        "0" | "false" | "no" => Some(false),
        _ => None,
    }
}

fn any_env(names: &[&str]) -> bool {
    names.iter().any(|n| std::env::var_os(n).is_some_and(|v| !v.is_empty()))
}

fn retry_config() -> object_store::RetryConfig {
    object_store::RetryConfig::default()
}

fn client_options() -> object_store::ClientOptions {
    object_store::ClientOptions::new().with_connect_timeout(std::time::Duration::from_secs(10))
}

fn build_bucket_store(scheme: &str, bucket: &str) -> std::result::Result<Arc<dyn ObjectStore>, object_store::Error> {
    let forced = env_flag("SPOTLIGHT_STORAGE_ANONYMOUS");
    if scheme == "gs" {
        let adc = std::env::var_os("HOME")
            .map(|h| Path::new(&h).join(".config/gcloud/application_default_credentials.json").is_file())
            .unwrap_or(false);
        let has_creds = adc
            || any_env(&["GOOGLE_APPLICATION_CREDENTIALS", "GOOGLE_SERVICE_ACCOUNT", "GOOGLE_SERVICE_ACCOUNT_PATH", "GOOGLE_SERVICE_ACCOUNT_KEY", "SERVICE_ACCOUNT"]);
        let store = object_store::gcp::GoogleCloudStorageBuilder::from_env()
            .with_bucket_name(bucket)
            .with_skip_signature(forced.unwrap_or(!has_creds))
            .with_retry(retry_config())
            .with_client_options(client_options())
            .build()?;
        Ok(Arc::new(store))
    } else {
        let has_creds = any_env(&["AWS_ACCESS_KEY_ID", "AWS_WEB_IDENTITY_TOKEN_FILE", "AWS_CONTAINER_CREDENTIALS_RELATIVE_URI", "AWS_CONTAINER_CREDENTIALS_FULL_URI"]);
        let mut b = object_store::aws::AmazonS3Builder::from_env()
            .with_bucket_name(bucket)
            .with_skip_signature(forced.unwrap_or(!has_creds))
            .with_retry(retry_config())
            .with_client_options(client_options());
        if !any_env(&["AWS_REGION", "AWS_DEFAULT_REGION"]) {
            b = b.with_region("us-east-1");
        }
        Ok(Arc::new(b.build()?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exercise(loc: &Location) {
        loc.put_atomic("a/b/x.bin", Bytes::from_static(b"hello world")).unwrap();
        loc.put_atomic("a/y.bin", Bytes::from_static(b"0123456789")).unwrap();
        assert_eq!(loc.size("a/b/x.bin").unwrap(), 11);
        assert!(loc.exists("a/y.bin").unwrap());
        assert!(!loc.exists("a/none.bin").unwrap());
        assert!(matches!(loc.size("a/none.bin"), Err(Error::NotFound { .. })));
        assert_eq!(&loc.get("a/b/x.bin").unwrap()[..], b"hello world");
        assert_eq!(&loc.get_range("a/b/x.bin", 6..11).unwrap()[..], b"world");
        let r = loc.get_ranges("a/y.bin", &[0..2, 8..10, 3..3]).unwrap();
        assert_eq!(r.iter().map(|b| b.to_vec()).collect::<Vec<_>>(), vec![b"01".to_vec(), b"89".to_vec(), vec![]]);
        assert!(loc.get_range("a/y.bin", 5..20).is_err(), "a range past the end is an error");
        let listed = loc.list("a").unwrap();
        assert_eq!(listed, vec![ObjectInfo { path: "a/b/x.bin".into(), size: 11 }, ObjectInfo { path: "a/y.bin".into(), size: 10 }]);
        let sub = loc.join("a").unwrap();
        assert_eq!(&sub.get("b/x.bin").unwrap()[..], b"hello world");
        assert_eq!(sub.list("").unwrap().len(), 2);
        let mut seen = Vec::new();
        assert_eq!(loc.read_chunks("a/b/x.bin", 4, |c| seen.push(c.to_vec())).unwrap(), 11);
        assert_eq!(seen, vec![b"hell".to_vec(), b"o wo".to_vec(), b"rld".to_vec()]);
        loc.delete("a/y.bin").unwrap();
        loc.delete("a/y.bin").unwrap();
        assert!(!loc.exists("a/y.bin").unwrap());
        for bad in ["../x", "a//b", "/abs", "a/./b", ""] {
            assert!(matches!(loc.size(bad), Err(Error::BadLocation { .. })), "{bad:?} must be rejected");
        }
    }

    #[test]
    fn in_memory_store() {
        exercise(&Location::in_memory());
    }

    #[test]
    fn local_dir() {
        let dir = tempfile::tempdir().unwrap();
        let loc = Location::parse(dir.path().to_str().unwrap()).unwrap();
        exercise(&loc);
        let url = format!("file://{}", dir.path().display());
        let via_url = Location::parse(&url).unwrap();
        assert_eq!(via_url.url(), loc.url());
    }

    #[test]
    fn big_object_reads_are_split_into_bounded_requests() {
        let loc = Location::in_memory();
        let data: Vec<u8> = (0..(MAX_REQUEST_BYTES as usize * 2 + 123)).map(|i| (i % 251) as u8).collect();
        loc.put_atomic("big", Bytes::from(data.clone())).unwrap();
        let before = loc.io_stats();
        let got = loc.get("big").unwrap();
        assert_eq!(got.len(), data.len());
        assert!(got == data);
        assert_eq!(loc.io_stats().requests - before.requests, 3, "2 full 8 MiB pieces + the tail");
    }

    #[test]
    fn uncommitted_sinks_leave_nothing() {
        let dir = tempfile::tempdir().unwrap();
        for loc in [Location::local(dir.path()).unwrap(), Location::in_memory()] {
            let mut s = loc.create_sink("d/x.parquet").unwrap();
            s.write_all(&[7u8; 1000]).unwrap();
            drop(s);
            assert!(loc.list("").unwrap().is_empty(), "{loc:?}");
            let mut s = loc.create_sink("d/x.parquet").unwrap();
            s.write_all(b"abc").unwrap();
            let (sha, n) = s.commit().unwrap();
            assert_eq!(n, 3);
            assert_eq!(sha, "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
            assert_eq!(&loc.get("d/x.parquet").unwrap()[..], b"abc");
        }
        // nothing hidden left behind either
        let names: Vec<_> = std::fs::read_dir(dir.path().join("d")).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 1);
    }

    #[test]
    fn parse_rejects_unknown_schemes_and_resolves_paths() {
        assert!(matches!(Location::parse("ftp://x/y"), Err(Error::BadLocation { .. })));
        assert!(matches!(Location::parse("gs:///nobucket"), Err(Error::BadLocation { .. })));
        let loc = Location::in_memory();
        let (l, rel) = loc.resolve("ds/train/a.parquet").unwrap();
        assert_eq!((l.url(), rel.as_str()), ("memory://", "ds/train/a.parquet"));
        let (l, rel) = loc.resolve("/tmp/root/ds/a.parquet").unwrap();
        assert_eq!((l.url(), rel.as_str()), ("/tmp/root/ds", "a.parquet"));
        assert!(loc.resolve("../a").is_err());
    }
}
