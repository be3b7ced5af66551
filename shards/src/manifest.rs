//! `manifest.json`: what a shard root holds (docs/shards.md "manifest.json"), plus merging and validation.
//!
//! The per-shard commit record `<dataset>/<split>/_done/<file>.json` is itself a manifest holding exactly
//! that shard, so rebuilding a root's manifest after a crash, combining job-array workers and combining
//! whole roots are all the same operation: [`Manifest::merge`].

use std::collections::BTreeMap;

use bytes::Bytes;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::storage::Location;

/// `format` of every manifest and shard.
pub const FORMAT: &str = "spotlight-shards";
/// Current `format_version`.
pub const FORMAT_VERSION: u32 = 1;
/// File name of a root's manifest.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Directory (next to the shards) holding per-shard commit records.
pub const DONE_DIR: &str = "_done";

fn default_weight() -> f64 {
    1.0
}

fn created_by() -> String {
    format!("spotlight {}", env!("CARGO_PKG_VERSION"))
}

/// Where a dataset came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SourceInfo {
    /// URL (or absolute path) of the TFDS version directory that was read.
    pub url: String,
    /// Dataset name from `dataset_info.json`.
    pub name: String,
    /// Dataset version from `dataset_info.json`.
    pub version: String,
}

/// One Parquet shard.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardEntry {
    /// Path relative to the root (a merged manifest may hold absolute URLs).
    pub path: String,
    /// Split (`train`, `val`, `test`).
    pub split: String,
    /// Source file this shard was converted from (1:1 mapping), empty if none.
    #[serde(default)]
    pub source_file: String,
    /// Episodes in this shard.
    pub episodes: u64,
    /// Rows (= frames = steps) in this shard.
    pub frames: u64,
    /// File size in bytes.
    pub bytes: u64,
    /// Hex SHA-256 of the whole file.
    pub sha256: String,
    /// `episode_index` of the shard's first episode.
    pub first_episode_index: u64,
    /// Frame count of each episode, in order; episode `k` starts at row `sum(episode_frames[..k])`.
    pub episode_frames: Vec<u64>,
    /// Every episode's `episode_index`, only present when they are not `first_episode_index + k`
    /// (records skipped with `--on-error skip` leave gaps).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub episode_indices: Vec<u64>,
}

impl ShardEntry {
    /// `episode_index` of the shard's `k`-th episode.
    pub fn episode_index(&self, k: usize) -> Option<u64> {
        if self.episode_indices.is_empty() {
            (k < self.episode_frames.len()).then(|| self.first_episode_index + k as u64)
        } else {
            self.episode_indices.get(k).copied()
        }
    }

    /// Row range of the shard's `k`-th episode.
    pub fn episode_rows(&self, k: usize) -> Option<std::ops::Range<usize>> {
        let len = *self.episode_frames.get(k)? as usize;
        let start: u64 = self.episode_frames.iter().take(k).sum();
        Some(start as usize..start as usize + len)
    }

    /// Path of this shard's commit record.
    pub fn done_path(&self) -> String {
        done_path(&self.path)
    }

    fn check(&self, url: &str) -> Result<()> {
        let err = |reason: String| Error::BadManifest { url: url.to_string(), key: format!("shards[{}]", self.path), reason };
        if self.episodes != self.episode_frames.len() as u64 {
            return Err(err(format!("episodes = {} but episode_frames has {} entries", self.episodes, self.episode_frames.len())));
        }
        let sum: u64 = self.episode_frames.iter().sum();
        if self.frames != sum {
            return Err(err(format!("frames = {} but episode_frames sums to {sum}", self.frames)));
        }
        if !self.episode_indices.is_empty() {
            if self.episode_indices.len() != self.episode_frames.len() {
                return Err(err("episode_indices and episode_frames differ in length".into()));
            }
            if self.episode_indices.windows(2).any(|w| w[0] >= w[1]) || self.episode_indices.first() != Some(&self.first_episode_index) {
                return Err(err("episode_indices must increase and start at first_episode_index".into()));
            }
        }
        if self.sha256.len() != 64 || !self.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(err(format!("sha256 {:?} is not 64 hex digits", self.sha256)));
        }
        Ok(())
    }
}

/// `<dir>/_done/<name>.json` for shard `<dir>/<name>`.
pub fn done_path(shard_path: &str) -> String {
    match shard_path.rsplit_once('/') {
        Some((dir, name)) => format!("{dir}/{DONE_DIR}/{name}.json"),
        None => format!("{DONE_DIR}/{shard_path}.json"),
    }
}

/// One dataset of a root.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetEntry {
    /// Adapter that standardized it (`droid`, `bridge`, `bridge_oxe`, `fractal`, `images`).
    pub adapter: String,
    /// Native control rate.
    pub fps: f32,
    /// Camera names (columns `observation.images.<camera>`), in column order.
    pub cameras: Vec<String>,
    /// Cameras with ground-truth masks (columns `observation.masks.<camera>`).
    #[serde(default)]
    pub masks: Vec<String>,
    /// Width of `observation.state`.
    pub state_dim: usize,
    /// Default mixture weight (configs/mixtures/*.toml override it).
    #[serde(default = "default_weight")]
    pub weight: f64,
    /// Episodes over all shards.
    pub episodes: u64,
    /// Frames over all shards.
    pub frames: u64,
    /// Bytes over all shards.
    pub bytes: u64,
    /// Where the data came from.
    pub source: SourceInfo,
    /// The shards, sorted by split then path.
    pub shards: Vec<ShardEntry>,
}

impl DatasetEntry {
    fn same_kind(&self, other: &DatasetEntry) -> std::result::Result<(), String> {
        let pairs = [
            ("adapter", self.adapter != other.adapter, format!("{:?} vs {:?}", self.adapter, other.adapter)),
            ("fps", self.fps != other.fps, format!("{} vs {}", self.fps, other.fps)),
            ("cameras", self.cameras != other.cameras, format!("{:?} vs {:?}", self.cameras, other.cameras)),
            ("masks", self.masks != other.masks, format!("{:?} vs {:?}", self.masks, other.masks)),
            ("state_dim", self.state_dim != other.state_dim, format!("{} vs {}", self.state_dim, other.state_dim)),
            ("weight", self.weight != other.weight, format!("{} vs {}", self.weight, other.weight)),
            ("source.name", self.source.name != other.source.name, format!("{:?} vs {:?}", self.source.name, other.source.name)),
            ("source.version", self.source.version != other.source.version, format!("{:?} vs {:?}", self.source.version, other.source.version)),
        ];
        match pairs.into_iter().find(|(_, differs, _)| *differs) {
            Some((key, _, what)) => Err(format!("{key} differs: {what}")),
            None => Ok(()),
        }
    }
}

/// A root's `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always `spotlight-shards`.
    pub format: String,
    /// Format version (1).
    pub format_version: u32,
    /// Tool and version that wrote it.
    pub created_by: String,
    /// Episodes over all datasets.
    pub episodes: u64,
    /// Frames over all datasets.
    pub frames: u64,
    /// Bytes over all datasets.
    pub bytes: u64,
    /// Datasets by name.
    pub datasets: BTreeMap<String, DatasetEntry>,
}

impl Default for Manifest {
    fn default() -> Self {
        Manifest { format: FORMAT.into(), format_version: FORMAT_VERSION, created_by: created_by(), episodes: 0, frames: 0, bytes: 0, datasets: BTreeMap::new() }
    }
}

impl Manifest {
    /// An empty manifest.
    pub fn new() -> Self {
        Self::default()
    }

    /// A manifest of one dataset holding exactly one shard (what `_done` records contain).
    pub fn single(dataset: &str, mut entry: DatasetEntry, shard: ShardEntry) -> Self {
        entry.shards = vec![shard];
        let mut m = Manifest::new();
        m.datasets.insert(dataset.to_string(), entry);
        m.recompute_totals();
        m
    }

    /// Every shard with its dataset name, in manifest order.
    pub fn shards(&self) -> impl Iterator<Item = (&str, &ShardEntry)> {
        self.datasets.iter().flat_map(|(name, d)| d.shards.iter().map(move |s| (name.as_str(), s)))
    }

    /// Recomputes dataset and root totals from the shards and sorts shards by (split, path).
    pub fn recompute_totals(&mut self) {
        let (mut e, mut f, mut b) = (0, 0, 0);
        for d in self.datasets.values_mut() {
            d.shards.sort_by(|x, y| (&x.split, &x.path).cmp(&(&y.split, &y.path)));
            d.episodes = d.shards.iter().map(|s| s.episodes).sum();
            d.frames = d.shards.iter().map(|s| s.frames).sum();
            d.bytes = d.shards.iter().map(|s| s.bytes).sum();
            e += d.episodes;
            f += d.frames;
            b += d.bytes;
        }
        (self.episodes, self.frames, self.bytes) = (e, f, b);
    }

    /// Adds everything of `other`. Datasets present in both must agree on adapter, fps, cameras, masks,
    /// state_dim, weight and source; a shard path present in both must be the identical entry.
    pub fn absorb(&mut self, other: Manifest, url: &str) -> Result<()> {
        check_format(&other, url)?;
        for (name, incoming) in other.datasets {
            match self.datasets.get_mut(&name) {
                None => {
                    self.datasets.insert(name, incoming);
                }
                Some(have) => {
                    have.same_kind(&incoming).map_err(|reason| Error::BadManifest { url: url.to_string(), key: format!("datasets.{name}"), reason })?;
                    for s in incoming.shards {
                        match have.shards.iter().find(|h| h.path == s.path) {
                            Some(h) if *h == s => {}
                            Some(_) => {
                                return Err(Error::BadManifest {
                                    url: url.to_string(),
                                    key: format!("datasets.{name}.shards[{}]", s.path),
                                    reason: "the same shard path appears twice with different contents".into(),
                                })
                            }
                            None => have.shards.push(s),
                        }
                    }
                }
            }
        }
        self.recompute_totals();
        Ok(())
    }

    /// Combines manifests (worker manifests of one root, or `_done` records); `(url, manifest)` pairs,
    /// the URL naming each input in error messages.
    pub fn merge(parts: impl IntoIterator<Item = (String, Manifest)>) -> Result<Manifest> {
        let mut out = Manifest::new();
        for (url, m) in parts {
            out.absorb(m, &url)?;
        }
        out.check_overlaps("merged manifest")?;
        Ok(out)
    }

    /// Checks totals, per-shard counts, and that no two shards of a dataset split share episode indices.
    pub fn validate(&self, url: &str) -> Result<()> {
        check_format(self, url)?;
        let err = |key: String, reason: String| Error::BadManifest { url: url.to_string(), key, reason };
        let (mut e, mut f, mut b) = (0, 0, 0);
        for (name, d) in &self.datasets {
            if !(d.weight.is_finite() && d.weight >= 0.0) {
                return Err(err(format!("datasets.{name}.weight"), format!("must be finite and ≥ 0, got {}", d.weight)));
            }
            let mut seen = std::collections::HashSet::new();
            for s in &d.shards {
                s.check(url)?;
                if !seen.insert(&s.path) {
                    return Err(err(format!("datasets.{name}.shards[{}]", s.path), "listed twice".into()));
                }
            }
            let sums = (d.shards.iter().map(|s| s.episodes).sum::<u64>(), d.shards.iter().map(|s| s.frames).sum::<u64>(), d.shards.iter().map(|s| s.bytes).sum::<u64>());
            if sums != (d.episodes, d.frames, d.bytes) {
                return Err(err(format!("datasets.{name}"), format!("totals (episodes, frames, bytes) = {:?} but the shards sum to {sums:?}", (d.episodes, d.frames, d.bytes))));
            }
            (e, f, b) = (e + d.episodes, f + d.frames, b + d.bytes);
        }
        if (e, f, b) != (self.episodes, self.frames, self.bytes) {
            return Err(err("episodes/frames/bytes".into(), format!("root totals {:?} but datasets sum to {:?}", (self.episodes, self.frames, self.bytes), (e, f, b))));
        }
        self.check_overlaps(url)
    }

    fn check_overlaps(&self, url: &str) -> Result<()> {
        for (name, d) in &self.datasets {
            let mut ranges: Vec<(&str, u64, u64, &str)> = d
                .shards
                .iter()
                .filter(|s| s.episodes > 0)
                .map(|s| (s.split.as_str(), s.first_episode_index, s.episode_index(s.episode_frames.len() - 1).unwrap_or(s.first_episode_index), s.path.as_str()))
                .collect();
            ranges.sort();
            for w in ranges.windows(2) {
                if w[0].0 == w[1].0 && w[1].1 <= w[0].2 {
                    return Err(Error::BadManifest {
                        url: url.to_string(),
                        key: format!("datasets.{name}"),
                        reason: format!("shards {} and {} overlap in episode_index ({}..={} and {}..={})", w[0].3, w[1].3, w[0].1, w[0].2, w[1].1, w[1].2),
                    });
                }
            }
        }
        Ok(())
    }

    /// Parses and validates manifest JSON.
    pub fn from_json(url: &str, bytes: &[u8]) -> Result<Manifest> {
        let m: Manifest = serde_json::from_slice(bytes).map_err(|e| Error::json(url, &e))?;
        m.validate(url)?;
        Ok(m)
    }

    /// Pretty JSON (stable key order: datasets sorted by name).
    pub fn to_json(&self) -> String {
        // Serializing plain structs of strings and numbers cannot fail; keep a clear message if it ever does.
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }

    /// Reads `rel` (usually `manifest.json`) under `loc`.
    pub fn read(loc: &Location, rel: &str) -> Result<Manifest> {
        let bytes = loc.get(rel)?;
        Self::from_json(&loc.url_of(rel), &bytes)
    }

    /// Writes atomically to `rel` under `loc` after validating.
    pub fn write(&self, loc: &Location, rel: &str) -> Result<()> {
        self.validate(&loc.url_of(rel))?;
        let mut json = self.to_json();
        json.push('\n');
        loc.put_atomic(rel, Bytes::from(json))
    }

    /// Rebuilds a root's manifest from its `_done` records (the shards that were completed).
    pub fn from_done_records(loc: &Location) -> Result<Manifest> {
        let mut parts = Vec::new();
        for obj in loc.list("")? {
            let is_done = obj.path.ends_with(".json") && obj.path.split('/').rev().nth(1) == Some(DONE_DIR);
            if is_done {
                parts.push((loc.url_of(&obj.path), Manifest::read(loc, &obj.path)?));
            }
        }
        Manifest::merge(parts)
    }

    /// Turns relative shard paths into absolute URLs of `root` (before merging roots).
    pub fn make_absolute(&mut self, root: &Location) {
        for d in self.datasets.values_mut() {
            for s in &mut d.shards {
                if !is_absolute(&s.path) {
                    s.path = root.url_of(&s.path);
                }
            }
        }
    }

    /// Turns absolute shard paths under `root` back into relative ones.
    pub fn make_relative_to(&mut self, root: &Location) {
        let prefix = format!("{}/", root.url());
        for d in self.datasets.values_mut() {
            for s in &mut d.shards {
                if let Some(rel) = s.path.strip_prefix(&prefix) {
                    s.path = rel.to_string();
                }
            }
        }
    }
}

/// Whether a manifest path is an absolute URL or path (not relative to the root).
pub fn is_absolute(path: &str) -> bool {
    path.contains("://") || path.starts_with('/')
}

fn check_format(m: &Manifest, url: &str) -> Result<()> {
    if m.format != FORMAT {
        return Err(Error::BadManifest { url: url.into(), key: "format".into(), reason: format!("expected {FORMAT:?}, got {:?}", m.format) });
    }
    if m.format_version != FORMAT_VERSION {
        return Err(Error::BadManifest { url: url.into(), key: "format_version".into(), reason: format!("this build reads version {FORMAT_VERSION}, got {}", m.format_version) });
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn dataset(adapter: &str) -> DatasetEntry {
        DatasetEntry {
            adapter: adapter.into(),
            fps: 5.0,
            cameras: vec!["image_0".into()],
            masks: vec![],
            state_dim: 7,
            weight: 1.0,
            episodes: 0,
            frames: 0,
            bytes: 0,
            source: SourceInfo { url: "file:///src".into(), name: "bridge_dataset".into(), version: "1.0.0".into() },
            shards: vec![],
        }
    }

    pub(crate) fn shard(path: &str, first: u64, frames: &[u64]) -> ShardEntry {
        ShardEntry {
            path: path.into(),
            split: "train".into(),
            source_file: String::new(),
            episodes: frames.len() as u64,
            frames: frames.iter().sum(),
            bytes: 100 * frames.len() as u64,
            sha256: "ab".repeat(32),
            first_episode_index: first,
            episode_frames: frames.to_vec(),
            episode_indices: vec![],
        }
    }

    #[test]
    fn merge_sums_and_dedupes() {
        let a = Manifest::single("bridge_dataset", dataset("bridge"), shard("b/train/x-00000-of-00002.parquet", 0, &[10, 12]));
        let b = Manifest::single("bridge_dataset", dataset("bridge"), shard("b/train/x-00001-of-00002.parquet", 2, &[5]));
        let c = Manifest::single("fractal20220817_data", dataset("fractal"), shard("f/train/y.parquet", 0, &[3, 3, 3]));
        let m = Manifest::merge([("a".into(), a.clone()), ("b".into(), b), ("c".into(), c), ("a again".into(), a)]).unwrap();
        assert_eq!((m.episodes, m.frames, m.bytes), (6, 36, 600));
        let d = &m.datasets["bridge_dataset"];
        assert_eq!((d.episodes, d.frames, d.shards.len()), (3, 27, 2));
        assert_eq!(d.shards[0].path, "b/train/x-00000-of-00002.parquet");
        m.validate("m").unwrap();
        let back = Manifest::from_json("m", m.to_json().as_bytes()).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn merge_rejects_conflicts() {
        let a = Manifest::single("bridge_dataset", dataset("bridge"), shard("p.parquet", 0, &[10]));
        let mut changed = shard("p.parquet", 0, &[10]);
        changed.sha256 = "cd".repeat(32);
        let b = Manifest::single("bridge_dataset", dataset("bridge"), changed);
        let e = Manifest::merge([("a".into(), a.clone()), ("b".into(), b)]).unwrap_err().to_string();
        assert!(e.contains("b: `datasets.bridge_dataset.shards[p.parquet]`: the same shard path appears twice"), "{e}");
        let mut other = dataset("bridge");
        other.fps = 3.0;
        let c = Manifest::single("bridge_dataset", other, shard("q.parquet", 1, &[10]));
        let e = Manifest::merge([("a".into(), a.clone()), ("c".into(), c)]).unwrap_err().to_string();
        assert!(e.contains("fps differs: 5 vs 3"), "{e}");
        let d = Manifest::single("bridge_dataset", dataset("bridge"), shard("r.parquet", 0, &[4]));
        let e = Manifest::merge([("a".into(), a), ("d".into(), d)]).unwrap_err().to_string();
        assert!(e.contains("overlap in episode_index"), "{e}");
    }

    #[test]
    fn validation_catches_inconsistent_counts() {
        let mut m = Manifest::single("bridge_dataset", dataset("bridge"), shard("p.parquet", 0, &[10, 10]));
        m.frames += 1;
        assert!(m.validate("m").unwrap_err().to_string().contains("root totals"));
        m.recompute_totals();
        m.datasets.get_mut("bridge_dataset").unwrap().shards[0].episode_frames.push(1);
        assert!(m.validate("m").unwrap_err().to_string().contains("episode_frames has 3 entries"));
        let e = Manifest::from_json("x.json", br#"{"format": "spotlight-shards", "format_version": 1, "created_by": "", "episodes": 0, "frames": 0, "bytes": 0, "datasets": {}, "extra": 1}"#).unwrap_err();
        assert!(e.to_string().contains("unknown field `extra`"), "{e}");
    }

    #[test]
    fn shard_entry_indexing() {
        let mut s = shard("p.parquet", 10, &[3, 4, 5]);
        assert_eq!(s.episode_rows(2), Some(7..12));
        assert_eq!(s.episode_index(1), Some(11));
        assert_eq!(s.episode_index(3), None);
        s.episode_indices = vec![10, 12, 20];
        assert_eq!(s.episode_index(2), Some(20));
        assert_eq!(done_path("ds/train/a.parquet"), "ds/train/_done/a.parquet.json");
    }
}
