//! `spotlight bench ingest`: the ingest job on one core over a generated Bridge-shaped dataset,
//! passthrough and resize, next to a raw decode + resize + encode loop over the same frames (the floor
//! the resize pass cannot beat; the gap is framing, protobuf, Parquet and bookkeeping).

use std::time::Instant;

use serde::Serialize;
use spotlight_shards::image::{resize_encoded, resize_mask, Resizer};

use crate::adapters::MASK_SUFFIX;
use crate::error::{Error, Result};
use crate::example::{Example, Kind};
use crate::fixtures::{self, FixtureConfig, Schema};
use crate::pipeline::{self, IngestConfig, Quiet, ResizeSpec};
use crate::tfrecord::RecordReader;

/// Benchmark input.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchConfig {
    /// Episodes of the generated dataset.
    pub episodes: usize,
    /// Source frame height.
    pub height: usize,
    /// Source frame width.
    pub width: usize,
    /// Target of the resize pass.
    pub resize: ResizeSpec,
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchPass {
    pub name: String,
    pub seconds: f64,
    pub frames_per_s: f64,
    /// Source (TFRecord) megabytes per second.
    pub mb_per_s: f64,
    /// frames/s of this pass ÷ frames/s of the raw decode+resize+encode loop.
    pub ratio_to_raw: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Camera frames (plus mask frames) processed per pass.
    pub frames: u64,
    pub source_bytes: u64,
    pub passes: Vec<BenchPass>,
}

pub fn run(cfg: &BenchConfig) -> Result<BenchReport> {
    let dir = tempfile::tempdir().map_err(|e| Error::io(std::env::temp_dir(), e))?;
    let src = dir.path().join("src");
    let fx = FixtureConfig { schema: Schema::Bridge, episodes: cfg.episodes, steps_min: 10, steps_max: 20, shards: 1, seed: 1, height: cfg.height, width: cfg.width, splits: vec!["train".into()] };
    fixtures::write(&fx, &src)?;
    let shard = src.join("bridge_dataset-train.tfrecord-00000-of-00001");
    let bytes = std::fs::read(&shard).map_err(|e| Error::io(&shard, e))?;
    let source_bytes = bytes.len() as u64;
    // The frames the ingest passes see, decoded from the records up front (not timed).
    let mut frames = Vec::new();
    let mut masks = Vec::new();
    for rec in RecordReader::new(&bytes[..], "bench", Some(source_bytes)) {
        let ex = Example::parse(rec?.data).map_err(|e| e.at("bench", 0))?;
        for (key, f) in ex.into_map() {
            if let Some(Kind::BytesList(l)) = f.kind {
                if key.ends_with(MASK_SUFFIX) {
                    masks.extend(l.value);
                } else if key.starts_with("steps/observation/image_") {
                    frames.extend(l.value);
                }
            }
        }
    }
    let n = (frames.len() + masks.len()) as u64;
    let r = cfg.resize;
    let t0 = Instant::now();
    let mut resizer = Resizer::new();
    for f in &frames {
        resize_encoded(&mut resizer, f, r.width, r.height, r.quality)?;
    }
    for m in &masks {
        resize_mask(&mut resizer, m, r.width, r.height)?;
    }
    let raw = t0.elapsed().as_secs_f64();
    let pass = |name: &str, resize: Option<ResizeSpec>| -> Result<f64> {
        let out = dir.path().join(name);
        let cfg = IngestConfig { source: src.display().to_string(), out: out.display().to_string(), workers: 1, resize, ..IngestConfig::default() };
        let t = Instant::now();
        pipeline::run(&cfg, &Quiet)?;
        Ok(t.elapsed().as_secs_f64())
    };
    let passthrough = pass("passthrough", None)?;
    let resized = pass("resize", Some(r))?;
    let mk = |name: String, s: f64| BenchPass { name, seconds: s, frames_per_s: n as f64 / s, mb_per_s: source_bytes as f64 / 1e6 / s, ratio_to_raw: raw / s };
    Ok(BenchReport {
        frames: n,
        source_bytes,
        passes: vec![
            mk("ingest passthrough".into(), passthrough),
            mk(format!("ingest --resize {}x{}", r.height, r.width), resized),
            mk("raw decode+resize+encode loop".into(), raw),
        ],
    })
}
