//! From the datasets of the shard roots and the mixture weights to the loader's plan: which datasets take
//! part, with what probability, which cameras, which stride, and how many episodes this rank draws from.

use std::collections::BTreeMap;

use sha2::{Digest, Sha256};

use super::config::LoaderConfig;
use super::error::{LoaderError, Result};
use super::index::{DatasetIndex, DatasetSource, plan_dataset, stride_for};

/// Per-dataset sampling weights, normally the probabilities `Mixture::probabilities` resolved (plain or
/// balance mode, aliases); they are normalised again here, so any non-negative masses work.
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    /// Weight per dataset name; only these datasets are loaded.
    pub weights: BTreeMap<String, f64>,
    /// Where the weights came from (mixture name or "manifests"), for error messages.
    pub origin: String,
}

/// What the loader does with one dataset (print it so people can see the mixture and the rates).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DatasetPlan {
    pub name: String,
    /// Probability that a clip comes from this dataset.
    pub probability: f64,
    pub native_fps: f32,
    pub stride: usize,
    /// Effective clip frame rate.
    pub fps: f32,
    pub cameras: Vec<String>,
    /// Episodes this rank draws from (after holdout, length filter and rank partition).
    pub episodes: usize,
    /// Episodes too short for one clip (skipped).
    pub too_short: usize,
    /// Frames of the split's shards.
    pub frames: u64,
    /// When the target fps cannot be met exactly (e.g. a dataset slower than the target).
    pub note: Option<String>,
}

/// Datasets in a fixed order (by name) with their sampling probabilities.
pub struct Plan {
    pub datasets: Vec<DatasetIndex>,
    pub probabilities: Vec<f64>,
    pub summary: Vec<DatasetPlan>,
    pub fingerprint: String,
}

pub fn make_plan(cfg: &LoaderConfig, sources: Vec<DatasetSource>, w: &Weights) -> Result<Plan> {
    let by_name: BTreeMap<String, DatasetSource> = sources.into_iter().map(|s| (s.name.clone(), s)).collect();
    let known = || by_name.keys().cloned().collect::<Vec<_>>().join(", ");
    for name in w.weights.keys().chain(cfg.cameras.keys()) {
        if !by_name.contains_key(name) {
            return Err(LoaderError::Plan(format!(
                "{}: dataset `{name}` is not in the shard roots (split `{}`; they hold: {})",
                if cfg.cameras.contains_key(name) && !w.weights.contains_key(name) { "loader config `cameras`" } else { &w.origin },
                cfg.split,
                known()
            )));
        }
    }
    let mut datasets = Vec::new();
    let mut probabilities = Vec::new();
    let mut summary = Vec::new();
    for (name, &weight) in &w.weights {
        if !(weight.is_finite() && weight >= 0.0) {
            return Err(LoaderError::Plan(format!("{}: weight of `{name}` is {weight}", w.origin)));
        }
        if weight == 0.0 {
            continue;
        }
        let src = &by_name[name];
        let cameras = choose_cameras(cfg, src)?;
        let idx = plan_dataset(src, cameras, cfg);
        if idx.episodes.is_empty() {
            return Err(LoaderError::Plan(format!(
                "dataset `{name}` has no episodes to draw clips from on rank {} of {} (split `{}`, subset {:?}, \
                 {} episodes shorter than {} frames)",
                cfg.rank, cfg.world_size, cfg.split, cfg.subset, idx.too_short, idx.span(cfg.clip_len)
            )));
        }
        let (_, note) = stride_for(src.fps, cfg.fps);
        if let Some(n) = &note {
            tracing::warn!(dataset = %name, "{n}");
        }
        summary.push(DatasetPlan {
            name: name.clone(),
            probability: weight,
            native_fps: src.fps,
            stride: idx.stride,
            fps: src.fps / idx.stride as f32,
            cameras: idx.cameras.clone(),
            episodes: idx.episodes.len(),
            too_short: idx.too_short,
            frames: idx.total_frames,
            note,
        });
        probabilities.push(weight);
        datasets.push(idx);
    }
    let total: f64 = probabilities.iter().sum();
    if datasets.is_empty() || total.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Err(LoaderError::Plan(format!("{}: no dataset with a positive weight (roots hold: {})", w.origin, known())));
    }
    for (p, s) in probabilities.iter_mut().zip(&mut summary) {
        *p /= total;
        s.probability = *p;
    }
    let fingerprint = fingerprint(cfg, &datasets, &probabilities);
    Ok(Plan { datasets, probabilities, summary, fingerprint })
}

fn choose_cameras(cfg: &LoaderConfig, src: &DatasetSource) -> Result<Vec<String>> {
    let cams = match cfg.cameras.get(&src.name) {
        Some(list) if list.is_empty() => {
            return Err(LoaderError::Plan(format!("loader config `cameras.{}` is an empty list", src.name)));
        }
        Some(list) => list.clone(),
        None => src.cameras.first().cloned().into_iter().collect(),
    };
    if cams.is_empty() {
        return Err(LoaderError::Plan(format!("dataset `{}` has no camera", src.name)));
    }
    for c in &cams {
        if !src.cameras.contains(c) {
            return Err(LoaderError::Plan(format!(
                "dataset `{}` has no camera `{c}` (it has: {})", src.name, src.cameras.join(", ")
            )));
        }
        if cfg.with_masks && !src.masks.contains(c) {
            return Err(LoaderError::Plan(format!(
                "with_masks is set but dataset `{}` has no masks for camera `{c}` (masks: [{}])",
                src.name, src.masks.join(", ")
            )));
        }
    }
    Ok(cams)
}

/// Hash of everything that decides the clip stream (not threads, prefetch, batch size or output format), so a
/// saved state is only restored into the stream it came from.
fn fingerprint(cfg: &LoaderConfig, datasets: &[DatasetIndex], probs: &[f64]) -> String {
    let mut h = Sha256::new();
    let stream = serde_json::json!({
        "seed": cfg.seed, "rank": cfg.rank, "world_size": cfg.world_size, "split": cfg.split,
        "clip_len": cfg.clip_len, "fps": cfg.fps, "shuffle_buffer": cfg.shuffle_buffer, "crop": cfg.crop,
        "hflip_prob": cfg.hflip_prob, "drop_first_steps": cfg.drop_first_steps, "drop_last_steps": cfg.drop_last_steps,
        "holdout_fraction": cfg.holdout_fraction, "holdout_salt": cfg.holdout_salt, "subset": cfg.subset,
    });
    h.update(stream.to_string().as_bytes());
    for (d, p) in datasets.iter().zip(probs) {
        h.update(format!("|{}|{}|{:?}|{}|{}|", d.name, d.stride, d.cameras, p, d.by_shard.len()).as_bytes());
        for e in &d.episodes {
            h.update(e.episode_index.to_le_bytes());
            h.update((e.len as u64).to_le_bytes());
        }
    }
    hex::encode(&h.finalize()[..16])
}
