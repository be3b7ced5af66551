//! Shard roots → loader inputs: the datasets of the manifests (no shard is opened to plan) and a
//! [`RowSource`] that opens each shard once (footer + offset index) and then reads only the pages of a clip.

use std::collections::{BTreeMap, HashMap};
use std::ops::Range;
use std::sync::{Arc, Mutex};

use arrow::array::RecordBatch;

use super::config::LoaderConfig;
use super::error::{LoaderError, Result};
use super::index::{DatasetSource, ShardEpisodes};
use super::plan::Weights;
use super::rows::RowSource;
use crate::manifest::Manifest;
use crate::mixture::Mixture;
use crate::reader::ShardReader;
use crate::storage::Location;

/// Open shard readers kept at once: their metadata (footer + offset index) costs memory per shard.
const MAX_OPEN_SHARDS: usize = 256;

/// Everything read from the roots' manifests.
pub struct Opened {
    pub sources: Vec<DatasetSource>,
    pub weights: Weights,
    pub rows: Arc<ShardRows>,
}

/// Reads `manifest.json` of every root, and resolves the mixture (or the manifests' weights) to probabilities.
pub fn open_roots(cfg: &LoaderConfig, roots: &[Location], mixture: Option<&Mixture>) -> Result<Opened> {
    if roots.is_empty() {
        return Err(LoaderError::Plan("no shard root given".into()));
    }
    let manifests: Vec<Manifest> = roots.iter().map(|r| Manifest::read(r, "manifest.json")).collect::<std::result::Result<_, _>>()?;
    let refs: Vec<&Manifest> = manifests.iter().collect();
    let default_mixture;
    let mixture = match mixture {
        Some(m) => m,
        None => {
            default_mixture = Mixture::from_manifests(&refs);
            &default_mixture
        }
    };
    let shares = mixture.probabilities(&refs)?;
    let weights = Weights {
        weights: shares.iter().map(|s| (s.dataset.clone(), s.probability)).collect(),
        origin: format!("mixture `{}`", mixture.name),
    };

    let mut files = HashMap::new();
    let mut sources: BTreeMap<String, DatasetSource> = BTreeMap::new();
    for (root, manifest) in roots.iter().zip(&manifests) {
        for (name, d) in &manifest.datasets {
            let src = sources.entry(name.clone()).or_insert_with(|| DatasetSource {
                name: name.clone(),
                fps: d.fps,
                cameras: d.cameras.clone(),
                masks: d.masks.clone(),
                state_dim: d.state_dim,
                shards: Vec::new(),
            });
            if src.fps != d.fps || src.cameras != d.cameras || src.state_dim != d.state_dim {
                return Err(LoaderError::Plan(format!(
                    "dataset `{name}` differs between roots (fps, cameras or state_dim): {} vs an earlier root",
                    root.url()
                )));
            }
            for s in d.shards.iter().filter(|s| s.split == cfg.split) {
                let url = root.url_of(&s.path);
                let n = s.episode_frames.len();
                let episode_indices = (0..n).map(|k| s.episode_index(k)).collect::<Option<Vec<u64>>>().ok_or_else(|| {
                    LoaderError::Plan(format!("{}: shard `{}` has fewer episode_indices than episodes", root.url(), s.path))
                })?;
                let episode_frames = s.episode_frames.iter().map(|&f| f as usize).collect();
                src.shards.push(ShardEpisodes { url: url.clone(), episode_indices, episode_frames });
                files.insert(url, (root.clone(), s.path.clone()));
            }
        }
    }
    let rows = Arc::new(ShardRows { files, open: Mutex::new(Cache::default()) });
    Ok(Opened { sources: sources.into_values().collect(), weights, rows })
}

/// Parquet shards behind their URLs, opened lazily and kept in a small LRU cache.
pub struct ShardRows {
    /// URL → (root, path in the manifest).
    files: HashMap<String, (Location, String)>,
    open: Mutex<Cache>,
}

#[derive(Default)]
struct Cache {
    readers: HashMap<String, (u64, Arc<ShardReader>)>,
    clock: u64,
}

impl ShardRows {
    fn reader(&self, url: &str) -> Result<Arc<ShardReader>> {
        if let Some(r) = self.touch(url) {
            return Ok(r);
        }
        let (root, path) = self.files.get(url).ok_or_else(|| LoaderError::Plan(format!("{url}: not a shard of the roots")))?;
        // Opened outside the lock: a slow object-store footer read must not stall other clips.
        let reader = Arc::new(ShardReader::open(root, path)?);
        let mut c = self.open.lock().map_err(|_| LoaderError::Worker("shard cache lock poisoned".into()))?;
        c.clock += 1;
        let now = c.clock;
        c.readers.insert(url.to_string(), (now, reader.clone()));
        if c.readers.len() > MAX_OPEN_SHARDS {
            let oldest = c.readers.iter().min_by_key(|(_, (t, _))| *t).map(|(k, _)| k.clone());
            if let Some(k) = oldest {
                c.readers.remove(&k);
            }
        }
        Ok(reader)
    }

    fn touch(&self, url: &str) -> Option<Arc<ShardReader>> {
        let mut c = self.open.lock().ok()?;
        c.clock += 1;
        let now = c.clock;
        c.readers.get_mut(url).map(|(t, r)| {
            *t = now;
            r.clone()
        })
    }
}

impl RowSource for ShardRows {
    fn read_rows(&self, url: &str, rows: Range<usize>, columns: &[String]) -> Result<RecordBatch> {
        let cols: Vec<&str> = columns.iter().map(String::as_str).collect();
        Ok(self.reader(url)?.read_rows(rows, &cols)?)
    }
}
