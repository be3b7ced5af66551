//! `spotlight bench clips`: the loader end to end (I/O, sampling, decode, resize, layout, f32 conversion)
//! against its floor, a plain one-thread decode + resize loop over the very same encoded frames (read
//! beforehand, so the floor does no I/O at all).

use std::time::Instant;

use super::assemble::Assembler;
use super::config::LoaderConfig;
use super::error::Result;
use super::preprocess::{CropBox, resize_crop_rgb};
use super::stream::ClipStream;
use super::{ClipLoader, open};
use crate::mixture::Mixture;
use crate::storage::Location;

/// Measured throughput of the loader and of the floor on the same frames.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchReport {
    pub clips: usize,
    pub frames: usize,
    pub threads: usize,
    pub resolution: u32,
    pub loader_seconds: f64,
    pub loader_clips_per_s: f64,
    pub loader_frames_per_s: f64,
    pub loader_frames_per_s_per_core: f64,
    /// Decode + resize only, one thread, frames already in memory.
    pub floor_frames_per_s: f64,
    /// Loader frames/s per core ÷ floor frames/s (1.0 = the loader costs nothing beyond decode + resize).
    pub ratio_to_floor: f64,
    /// Bytes of encoded frames decoded.
    pub encoded_bytes: u64,
    /// Bytes the loader fetched from storage (footers, offset indexes, the pages of its clips' rows).
    pub loader_bytes_read: u64,
}

/// Runs `clips` clips through a fresh loader (rounded up to whole batches), then the floor over the same frames.
pub fn bench(config: &LoaderConfig, roots: &[Location], mixture: Option<&Mixture>, clips: usize) -> Result<BenchReport> {
    let batches = clips.div_ceil(config.batch_size).max(1);
    let clips = batches * config.batch_size;

    let io_before: u64 = roots.iter().map(|r| r.io_stats().bytes).sum();
    let start = Instant::now();
    let mut loader = ClipLoader::new(config.clone(), roots, mixture)?;
    for _ in 0..batches {
        if let Some(r) = loader.next_batch() {
            r?;
        }
    }
    let loader_seconds = start.elapsed().as_secs_f64();
    drop(loader);
    let loader_bytes_read = roots.iter().map(|r| r.io_stats().bytes).sum::<u64>() - io_before;

    // The same clips again, encoded bytes only (the stream is deterministic).
    let o = open::open_roots(config, roots, mixture)?;
    let mut stream = ClipStream::from_sources(config, o.sources, &o.weights, None)?;
    let specs: Vec<_> = (0..clips).map(|_| stream.next_spec()).collect();
    let asm = Assembler::new(config, stream.datasets.clone(), o.rows);
    let encoded: Vec<bytes::Bytes> = specs.iter().map(|s| asm.read_rows(s).map(|c| c.frames)).collect::<Result<Vec<_>>>()?.concat();

    let start = Instant::now();
    let (r, short) = (config.resolution, config.short_side());
    for bytes in &encoded {
        let px = crate::image::decode_rgb(bytes)?;
        let cb = CropBox::new(px.width, px.height, short, r, (0.5, 0.5));
        std::hint::black_box(resize_crop_rgb(&px, &cb, r, config.filter).map_err(|e| crate::Error::Image { reason: e })?);
    }
    let floor_seconds = start.elapsed().as_secs_f64().max(1e-9);

    let threads = if config.threads == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { config.threads };
    let frames = clips * config.clip_len;
    let loader_frames_per_s = frames as f64 / loader_seconds.max(1e-9);
    let floor_frames_per_s = encoded.len() as f64 / floor_seconds;
    let per_core = loader_frames_per_s / threads as f64;
    Ok(BenchReport {
        clips,
        frames,
        threads,
        resolution: r,
        loader_seconds,
        loader_clips_per_s: clips as f64 / loader_seconds.max(1e-9),
        loader_frames_per_s,
        loader_frames_per_s_per_core: per_core,
        floor_frames_per_s,
        ratio_to_floor: per_core / floor_frames_per_s,
        encoded_bytes: encoded.iter().map(|b| b.len() as u64).sum(),
        loader_bytes_read,
    })
}
