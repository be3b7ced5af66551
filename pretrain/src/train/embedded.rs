//! The embedded sample: RLDS fixtures rendered by `spotlight_ingest::fixtures` (scenes with ground-truth
//! instance masks) and converted by `spotlight_ingest::pipeline` into shard roots, generated on first use
//! into a cache directory keyed by a hash of the settings, then read through the clip loader like any
//! other shards. Lives in pretrain (which depends on ingest; ingest depends only on shards) so the trainer,
//! its learning test and `eval slots` all resolve `data.source = "embedded"` the same way.
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use spotlight_ingest::fixtures::{self, FixtureConfig, Schema};
use spotlight_ingest::pipeline::{self, IngestConfig, Quiet};
use std::path::{Path, PathBuf};

/// Bump when the generated layout or the generators change meaning, so old caches are not reused.
const FORMAT: &str = "spotlight-embedded-sample/1";

/// `[data.embedded]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmbeddedConfig {
    /// Fixture schemas to render (one shard root each): droid, droid_100, bridge, bridge_oxe, fractal.
    pub schemas: Vec<Schema>,
    /// Episodes per schema.
    pub episodes: usize,
    /// Shortest episode (steps).
    pub steps_min: usize,
    /// Longest episode (steps).
    pub steps_max: usize,
    /// Rendered frame height = width (px).
    pub size: usize,
    /// Seed of the rendered scenes.
    pub seed: u64,
}

impl Default for EmbeddedConfig {
    fn default() -> Self {
        Self { schemas: vec![Schema::Fractal], episodes: 48, steps_min: 8, steps_max: 16, size: 64, seed: 0 }
    }
}

impl EmbeddedConfig {
    /// Cache key: a hash of the format tag and every setting.
    pub fn key(&self) -> String {
        let json = serde_json::to_string(self).unwrap_or_default();
        let digest = Sha256::digest(format!("{FORMAT}\n{json}").as_bytes());
        hex::encode(&digest[..8])
    }
}

/// `$SPOTLIGHT_CACHE`, else `$XDG_CACHE_HOME/spotlight`, else `~/.cache/spotlight`.
pub fn default_cache_root() -> Result<PathBuf> {
    let var = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from);
    var("SPOTLIGHT_CACHE")
        .or_else(|| var("XDG_CACHE_HOME").map(|p| p.join("spotlight")))
        .or_else(|| var("HOME").map(|p| p.join(".cache").join("spotlight")))
        .ok_or_else(|| Error::Data("no cache directory for the embedded sample: set SPOTLIGHT_CACHE (or XDG_CACHE_HOME / HOME)".into()))
}

/// The shard roots of the sample under `cache_root`, generating them first if absent. Returns the roots
/// and whether this call generated them. Generation writes to a temp directory that is renamed into
/// place only when complete, so a killed run never leaves a directory that looks usable.
pub fn ensure(cfg: &EmbeddedConfig, cache_root: &Path) -> Result<(Vec<String>, bool)> {
    if cfg.schemas.is_empty() || cfg.episodes == 0 {
        return Err(Error::Data("data.embedded: schemas and episodes must be non-empty".into()));
    }
    let dir = cache_root.join(format!("embedded-{}", cfg.key()));
    let roots = |d: &Path| cfg.schemas.iter().map(|s| d.join("shards").join(s.name()).display().to_string()).collect::<Vec<_>>();
    if dir.is_dir() {
        return Ok((roots(&dir), false));
    }
    std::fs::create_dir_all(cache_root).map_err(|e| Error::io(cache_root, e))?;
    let tmp = cache_root.join(format!(".embedded-{}.tmp-{}", cfg.key(), std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    }
    let err = |e: spotlight_ingest::Error| Error::Data(format!("generating the embedded sample in {}: {e}", tmp.display()));
    for schema in &cfg.schemas {
        let rlds = tmp.join("rlds").join(schema.name());
        let fx = FixtureConfig {
            schema: *schema,
            episodes: cfg.episodes,
            steps_min: cfg.steps_min,
            steps_max: cfg.steps_max,
            shards: 2,
            seed: cfg.seed,
            height: cfg.size,
            width: cfg.size,
            splits: vec!["train".into()],
        };
        fixtures::write(&fx, &rlds).map_err(err)?;
        let out = tmp.join("shards").join(schema.name());
        let ic = IngestConfig { source: rlds.display().to_string(), out: out.display().to_string(), ..IngestConfig::default() };
        pipeline::run(&ic, &Quiet).map_err(err)?;
    }
    // The shards are all the trainer reads; the TFRecords were only the ingest input.
    let rlds = tmp.join("rlds");
    std::fs::remove_dir_all(&rlds).map_err(|e| Error::io(&rlds, e))?;
    std::fs::write(tmp.join("settings.json"), serde_json::to_vec_pretty(cfg).unwrap_or_default()).map_err(|e| Error::io(&tmp, e))?;
    if let Err(e) = std::fs::rename(&tmp, &dir) {
        // Another process finished the same sample first: use its copy.
        let _ = std::fs::remove_dir_all(&tmp);
        if !dir.is_dir() {
            return Err(Error::io(&dir, e));
        }
        return Ok((roots(&dir), false));
    }
    Ok((roots(&dir), true))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> EmbeddedConfig {
        EmbeddedConfig { episodes: 3, steps_min: 3, steps_max: 4, size: 16, ..EmbeddedConfig::default() }
    }

    #[test]
    fn generated_once_then_reused_and_keyed_by_settings() {
        let tmp = tempfile::tempdir().unwrap();
        // A killed generation's leftovers are never taken for the sample.
        std::fs::create_dir_all(tmp.path().join(format!(".embedded-{}.tmp-1", small().key()))).unwrap();
        let (roots, generated) = ensure(&small(), tmp.path()).unwrap();
        assert!(generated);
        assert_eq!(roots.len(), 1);
        let manifest = Path::new(&roots[0]).join(spotlight_shards::manifest::MANIFEST_FILE);
        assert!(manifest.is_file(), "{}", manifest.display());
        assert!(!Path::new(&roots[0]).join("../../rlds").exists());
        let (again, generated) = ensure(&small(), tmp.path()).unwrap();
        assert_eq!((again, generated), (roots.clone(), false));
        let other = EmbeddedConfig { seed: 1, ..small() };
        assert_ne!(other.key(), small().key());
        let (r2, generated) = ensure(&other, tmp.path()).unwrap();
        assert!(generated && r2 != roots);
    }
}
