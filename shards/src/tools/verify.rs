//! `spotlight shards verify`: re-read every byte of every shard and compare with the manifest.
//!
//! Per shard: size and sha256 (streamed in bounded chunks), then a decode of every column row group by
//! row group (bounded memory) checking the schema, key-value metadata, row count, sort order
//! (`episode_index`, then `frame_index` 0..n) and per-episode frame counts. Shards run in parallel;
//! problems are collected (not fail-fast) and reported in manifest order.

use arrow::array::{Array, Int64Array};
use rayon::prelude::*;
use serde::Serialize;
use sha2::{Digest, Sha256};

use crate::error::{Error, Result};
use crate::manifest::{DatasetEntry, ShardEntry};
use crate::reader::ShardReader;
use crate::schema::{self, EPISODE_INDEX, FRAME_INDEX};
use crate::storage::Location;
use crate::writer;

/// Outcome of a verify run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct VerifyReport {
    pub url: String,
    pub shards: usize,
    pub episodes: u64,
    pub frames: u64,
    pub bytes: u64,
    /// Each mismatch, prefixed by the shard it concerns. Empty = verified.
    pub problems: Vec<String>,
}

impl VerifyReport {
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

/// Verifies the root at `root` against its `manifest.json` (an unreadable manifest is an `Err`).
pub fn verify(root: &Location) -> Result<VerifyReport> {
    let manifest = crate::manifest::Manifest::read(root, crate::manifest::MANIFEST_FILE)?;
    let jobs: Vec<(&str, &DatasetEntry, &ShardEntry)> =
        manifest.datasets.iter().flat_map(|(n, d)| d.shards.iter().map(move |s| (n.as_str(), d, s))).collect();
    let results: Vec<Vec<String>> = jobs.par_iter().map(|(name, d, s)| verify_shard(root, name, d, s)).collect();
    let mut problems: Vec<String> = results.into_iter().flatten().collect();
    problems.extend(unlisted_files(root, &manifest));
    Ok(VerifyReport {
        url: root.url().to_string(),
        shards: jobs.len(),
        episodes: manifest.episodes,
        frames: manifest.frames,
        bytes: manifest.bytes,
        problems,
    })
}

/// `.parquet` files under the root that the manifest does not list (only where the store can list).
fn unlisted_files(root: &Location, m: &crate::manifest::Manifest) -> Vec<String> {
    let Ok(objects) = root.list("") else { return Vec::new() };
    let listed: std::collections::HashSet<&str> = m.shards().map(|(_, s)| s.path.as_str()).collect();
    objects
        .iter()
        .filter(|o| o.path.ends_with(".parquet") && !listed.contains(o.path.as_str()))
        .map(|o| format!("{}: a .parquet file not listed in the manifest", root.url_of(&o.path)))
        .collect()
}

fn verify_shard(root: &Location, dataset: &str, d: &DatasetEntry, s: &ShardEntry) -> Vec<String> {
    let url = root.url_of(&s.path);
    let mut problems = Vec::new();
    if let Err(e) = check_bytes(root, s, &mut problems) {
        problems.push(e.to_string());
        return problems.into_iter().map(|p| format!("{url}: {p}")).collect();
    }
    if let Err(e) = check_contents(root, dataset, d, s, &mut problems) {
        problems.push(e.to_string());
    }
    problems.into_iter().map(|p| if p.starts_with(&url) { p } else { format!("{url}: {p}") }).collect()
}

fn check_bytes(root: &Location, s: &ShardEntry, problems: &mut Vec<String>) -> Result<()> {
    let (loc, rel) = root.resolve(&s.path)?;
    let mut hasher = Sha256::new();
    let size = loc.read_chunks(&rel, crate::storage::MAX_REQUEST_BYTES, |c| hasher.update(c))?;
    if size != s.bytes {
        problems.push(format!("size is {size} bytes, manifest says {}", s.bytes));
    }
    let sha = hex::encode(hasher.finalize());
    if sha != s.sha256 {
        problems.push(format!("sha256 is {sha}, manifest says {}", s.sha256));
    }
    Ok(())
}

fn check_contents(root: &Location, dataset: &str, d: &DatasetEntry, s: &ShardEntry, problems: &mut Vec<String>) -> Result<()> {
    let r = ShardReader::open(root, &s.path)?;
    let mut expect = |what: &str, got: String, want: String| {
        if got != want {
            problems.push(format!("{what} is {got}, manifest says {want}"));
        }
    };
    expect("`spotlight.dataset`", format!("{:?}", r.key_value(writer::KV_DATASET).unwrap_or("")), format!("{dataset:?}"));
    expect("`spotlight.split`", format!("{:?}", r.key_value(writer::KV_SPLIT).unwrap_or("")), format!("{:?}", s.split));
    expect("fps", r.fps().map(|f| f.to_string()).unwrap_or_else(|e| e.to_string()), d.fps.to_string());
    let schema = r.schema();
    let columns = |prefix: &str| -> Vec<String> {
        schema.fields().iter().filter(|f| !f.metadata().contains_key(schema::META_SCOPE)).filter_map(|f| f.name().strip_prefix(prefix).map(str::to_string)).collect()
    };
    expect("cameras", format!("{:?}", columns(schema::IMAGE_PREFIX)), format!("{:?}", d.cameras));
    expect("masks", format!("{:?}", columns(schema::MASK_PREFIX)), format!("{:?}", d.masks));
    let state_dim = schema.field_with_name(schema::STATE).ok().map(|f| match f.data_type() {
        arrow::datatypes::DataType::FixedSizeList(_, n) => *n as usize,
        _ => 0,
    });
    expect("state_dim", format!("{state_dim:?}"), format!("{:?}", Some(d.state_dim)));
    expect("rows", r.num_rows().to_string(), s.frames.to_string());

    // Decode everything (row group at a time) and check the episode/frame order on the way.
    let mut order = OrderCheck::default();
    for batch in r.scan(None)? {
        let batch = batch?;
        let col = |name: &str| -> Result<Int64Array> {
            let a = batch.column_by_name(name).ok_or_else(|| Error::shard(r.url(), format!("missing `{name}`")))?;
            a.as_any().downcast_ref::<Int64Array>().cloned().ok_or_else(|| Error::shard(r.url(), format!("`{name}` is not int64")))
        };
        let (ep, fr) = (col(EPISODE_INDEX)?, col(FRAME_INDEX)?);
        for i in 0..ep.len() {
            order.push(ep.value(i), fr.value(i), problems);
        }
    }
    let want: Vec<(u64, u64)> = (0..s.episode_frames.len()).filter_map(|k| Some((s.episode_index(k)?, s.episode_frames[k]))).collect();
    if order.episodes != want {
        let first_diff = order.episodes.iter().zip(&want).position(|(a, b)| a != b).unwrap_or(order.episodes.len().min(want.len()));
        problems.push(format!(
            "episodes (episode_index, frames) differ from the manifest at episode {first_diff}: file has {:?}, manifest {:?} ({} vs {} episodes)",
            order.episodes.get(first_diff),
            want.get(first_diff),
            order.episodes.len(),
            want.len()
        ));
    }
    Ok(())
}

/// Tracks (episode_index, frame count) runs and reports order violations (first few only).
#[derive(Default)]
struct OrderCheck {
    episodes: Vec<(u64, u64)>,
    current: Option<(i64, i64)>,
    reported: usize,
    row: u64,
}

impl OrderCheck {
    fn push(&mut self, ep: i64, frame: i64, problems: &mut Vec<String>) {
        let mut complain = |msg: String, reported: &mut usize| {
            if *reported < 3 {
                problems.push(msg);
            }
            *reported += 1;
        };
        match self.current {
            Some((e, f)) if e == ep => {
                if frame != f + 1 {
                    complain(format!("row {}: episode {ep} frame_index {frame} follows {f}", self.row), &mut self.reported);
                }
                self.current = Some((ep, frame));
                if let Some(last) = self.episodes.last_mut() {
                    last.1 += 1;
                }
            }
            prev => {
                if let Some((e, _)) = prev.filter(|(e, _)| ep < *e) {
                    complain(format!("row {}: episode_index {ep} after {e} (not sorted)", self.row), &mut self.reported);
                }
                if frame != 0 {
                    complain(format!("row {}: episode {ep} starts at frame_index {frame}", self.row), &mut self.reported);
                }
                self.current = Some((ep, frame));
                self.episodes.push((u64::try_from(ep).unwrap_or(u64::MAX), 1));
            }
        }
        self.row += 1;
    }
}
