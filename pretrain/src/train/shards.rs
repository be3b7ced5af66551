//! Clips from Spotlight shard roots through `spotlight_shards::loader::ClipLoader`.
use super::data::{ClipRef, ClipSource, Clips};
use crate::error::{Error, Result};
use spotlight_shards::Location;
use spotlight_shards::loader::{ClipLoader, LoaderConfig, LoaderState, OutputKind, Subset};

pub struct ShardSource {
    config: LoaderConfig,
    roots: Vec<Location>,
    loader: ClipLoader,
}

impl ShardSource {
    /// `holdout` reads the held-out episodes (`eval slots`) instead of the training ones; `pixels = false`
    /// reads no frames (training from a feature cache).
    pub fn new(config: &LoaderConfig, roots: &[String], holdout: bool, pixels: bool) -> Result<Self> {
        if roots.is_empty() {
            return Err(Error::Data("data.source = \"shards\" but no shard roots (data.shards or --shards)".into()));
        }
        let mut config = config.clone();
        config.output = if pixels { OutputKind::F32 } else { OutputKind::None };
        if holdout {
            // Without a holdout split (fraction 0, or explicit `eval --shards` roots) score every episode.
            config.subset = if config.holdout_fraction > 0.0 { Subset::Holdout } else { Subset::All };
            config.with_masks = true;
            config.hflip_prob = 0.0;
        }
        let roots = roots
            .iter()
            .map(|r| Location::parse(r).map_err(|e| Error::Data(format!("shard root {r}: {e}"))))
            .collect::<Result<Vec<_>>>()?;
        let loader = ClipLoader::new(config.clone(), &roots, None).map_err(|e| Error::Data(e.to_string()))?;
        Ok(Self { config, roots, loader })
    }
}

impl ClipSource for ShardSource {
    fn next_clips(&mut self) -> Result<Clips> {
        let b = self
            .loader
            .next_batch()
            .ok_or_else(|| Error::Data("the clip loader stopped".into()))?
            .map_err(|e| Error::Data(e.to_string()))?;
        let frames = match (self.config.output, b.frames_f32) {
            (OutputKind::None, _) => Vec::new(),
            (_, Some(f)) => f,
            (_, None) => return Err(Error::Data("the clip loader returned no f32 frames".into())),
        };
        let refs = b
            .meta
            .iter()
            .map(|m| ClipRef { dataset: m.dataset.clone(), camera: m.camera.clone(), episode: m.episode_index, frames: m.frame_indices.iter().map(|&f| f as i64).collect() })
            .collect();
        Ok(Clips { b: b.b, t: b.t, h: b.h, w: b.w, frames, masks: b.masks, refs })
    }

    fn state(&self) -> serde_json::Value {
        serde_json::to_value(self.loader.state()).unwrap_or(serde_json::Value::Null)
    }

    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        let s: LoaderState = serde_json::from_value(state.clone()).map_err(|e| Error::Data(format!("loader state: {e}")))?;
        self.loader = ClipLoader::restore(self.config.clone(), &self.roots, None, s).map_err(|e| Error::Data(e.to_string()))?;
        Ok(())
    }
}
