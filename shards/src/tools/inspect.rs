//! `spotlight shards inspect`: what a root holds, from its manifest plus one footer per dataset.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use crate::error::Result;
use crate::reader::ShardReader;
use crate::schema::{META_SCOPE, META_SHAPE};
use crate::storage::Location;

/// One column of a dataset's shards.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ColumnInfo {
    pub name: String,
    /// Arrow type, e.g. `FixedSizeList(7 x Float32)`.
    pub data_type: String,
    /// Per-row shape from field metadata, when recorded.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shape: Option<String>,
    /// `step` | `episode` for kept source features.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scope: Option<String>,
}

/// One dataset of the root.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetSummary {
    pub episodes: u64,
    pub frames: u64,
    pub bytes: u64,
    pub shards: usize,
    pub adapter: String,
    pub fps: f32,
    pub weight: f64,
    pub cameras: Vec<String>,
    pub masks: Vec<String>,
    pub state_dim: usize,
    /// Episodes and frames per split.
    pub splits: BTreeMap<String, SplitSummary>,
    pub source: crate::manifest::SourceInfo,
    /// Columns of the dataset's first shard.
    pub columns: Vec<ColumnInfo>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SplitSummary {
    pub episodes: u64,
    pub frames: u64,
}

/// Everything `inspect` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Inspection {
    pub url: String,
    /// False when there is no `manifest.json` yet and the summary comes from `_done` records.
    pub has_manifest: bool,
    pub episodes: u64,
    pub frames: u64,
    pub bytes: u64,
    pub datasets: BTreeMap<String, DatasetSummary>,
}

/// Summarizes the root at `root`.
pub fn inspect(root: &Location) -> Result<Inspection> {
    let (m, has_manifest) = super::load_manifest(root)?;
    let mut datasets = BTreeMap::new();
    for (name, d) in &m.datasets {
        let mut splits: BTreeMap<String, SplitSummary> = BTreeMap::new();
        for s in &d.shards {
            let e = splits.entry(s.split.clone()).or_default();
            e.episodes += s.episodes;
            e.frames += s.frames;
        }
        let columns = match d.shards.first() {
            Some(s) => columns_of(&ShardReader::open(root, &s.path)?),
            None => Vec::new(),
        };
        datasets.insert(
            name.clone(),
            DatasetSummary {
                episodes: d.episodes,
                frames: d.frames,
                bytes: d.bytes,
                shards: d.shards.len(),
                adapter: d.adapter.clone(),
                fps: d.fps,
                weight: d.weight,
                cameras: d.cameras.clone(),
                masks: d.masks.clone(),
                state_dim: d.state_dim,
                splits,
                source: d.source.clone(),
                columns,
            },
        );
    }
    Ok(Inspection { url: root.url().to_string(), has_manifest, episodes: m.episodes, frames: m.frames, bytes: m.bytes, datasets })
}

fn columns_of(r: &ShardReader) -> Vec<ColumnInfo> {
    r.schema()
        .fields()
        .iter()
        .map(|f| ColumnInfo {
            name: f.name().clone(),
            data_type: f.data_type().to_string(),
            shape: f.metadata().get(META_SHAPE).cloned(),
            scope: f.metadata().get(META_SCOPE).cloned(),
        })
        .collect()
}

fn mb(bytes: u64) -> String {
    format!("{:.1} MB", bytes as f64 / 1e6)
}

impl Inspection {
    /// Human-readable report.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "{}{}", self.url, if self.has_manifest { "" } else { "  (no manifest.json yet: from _done records)" });
        let _ = writeln!(s, "  {} datasets, {} episodes, {} frames, {}", self.datasets.len(), self.episodes, self.frames, mb(self.bytes));
        for (name, d) in &self.datasets {
            let _ = writeln!(s, "\n{name}  (adapter {}, {} fps, weight {}, source {} {})", d.adapter, d.fps, d.weight, d.source.name, d.source.version);
            let _ = writeln!(s, "  {} episodes, {} frames, {} in {} shards", d.episodes, d.frames, mb(d.bytes), d.shards);
            for (split, sp) in &d.splits {
                let _ = writeln!(s, "  split {split}: {} episodes, {} frames", sp.episodes, sp.frames);
            }
            let _ = writeln!(s, "  cameras: {}", d.cameras.join(", "));
            if !d.masks.is_empty() {
                let _ = writeln!(s, "  masks:   {}", d.masks.join(", "));
            }
            let _ = writeln!(s, "  columns:");
            for c in &d.columns {
                let extra = match (&c.scope, &c.shape) {
                    (Some(scope), Some(shape)) => format!("  [{scope}, shape {shape}]"),
                    _ => String::new(),
                };
                let _ = writeln!(s, "    {:<44} {}{extra}", c.name, c.data_type);
            }
        }
        s
    }
}
