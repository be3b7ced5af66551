//! [`ClipStream`]: the clip draws without any decoding. The loader's worker runs exactly this, so what
//! `spotlight clips sample` prints is what the trainer gets.

use std::sync::Arc;

use super::config::{CropMode, LoaderConfig};
use super::error::{LoaderError, Result};
use super::index::{DatasetIndex, DatasetSource};
use super::open;
use super::plan::{self, DatasetPlan, Weights};
use super::sampler::{ClipSpec, DrawRules, LoaderState, Sampler};
use crate::mixture::Mixture;
use crate::storage::Location;

/// One drawn clip, before its frames are read.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SampledClip {
    pub clip_id: u64,
    pub dataset: String,
    pub episode_index: u64,
    pub camera: String,
    /// `frame_index` of each of the T frames.
    pub frame_indices: Vec<u64>,
    pub flipped: bool,
}

/// The sequence of clips of one rank: a pure function of (config, manifests, state).
pub struct ClipStream {
    pub(crate) datasets: Arc<Vec<DatasetIndex>>,
    sampler: Sampler,
    state: LoaderState,
    summary: Vec<DatasetPlan>,
    clip_len: usize,
}

impl ClipStream {
    /// The stream over shard roots; reads only the manifests.
    pub fn new(config: &LoaderConfig, roots: &[Location], mixture: Option<&Mixture>, state: Option<LoaderState>) -> Result<Self> {
        let o = open::open_roots(config, roots, mixture)?;
        Self::from_sources(config, o.sources, &o.weights, state)
    }

    pub(crate) fn from_sources(
        config: &LoaderConfig,
        sources: Vec<DatasetSource>,
        weights: &Weights,
        state: Option<LoaderState>,
    ) -> Result<Self> {
        config.validate().map_err(LoaderError::Config)?;
        let plan = plan::make_plan(config, sources, weights)?;
        let rules = DrawRules {
            seed: config.seed,
            rank: config.rank,
            clip_len: config.clip_len,
            shuffle_buffer: config.shuffle_buffer,
            drop_first: config.drop_first_steps,
            drop_last: config.drop_last_steps,
            random_crop: config.crop == CropMode::Random,
            hflip_prob: config.hflip_prob,
        };
        let mut sampler = Sampler::new(rules, &plan.probabilities);
        let state = match state {
            None => sampler.initial_state(&plan.datasets, plan.fingerprint.clone()),
            Some(s) => check_state(s, &plan)?,
        };
        Ok(Self { datasets: Arc::new(plan.datasets), sampler, state, summary: plan.summary, clip_len: config.clip_len })
    }

    /// Per dataset: probability, stride and effective fps, cameras, episode counts, notes.
    pub fn datasets(&self) -> &[DatasetPlan] {
        &self.summary
    }

    /// Position after the last clip drawn.
    pub fn state(&self) -> &LoaderState {
        &self.state
    }

    pub(crate) fn next_spec(&mut self) -> ClipSpec {
        self.sampler.next_clip(&self.datasets, &mut self.state)
    }

    /// Draws the next clip.
    pub fn next_clip(&mut self) -> SampledClip {
        let s = self.next_spec();
        let ds = &self.datasets[s.dataset];
        let ep = ds.episodes[s.episode as usize];
        SampledClip {
            clip_id: s.clip_id,
            dataset: ds.name.clone(),
            episode_index: ep.episode_index,
            camera: ds.cameras[s.camera].clone(),
            frame_indices: (0..self.clip_len).map(|k| (s.start + k * ds.stride) as u64).collect(),
            flipped: s.flip,
        }
    }
}

/// A restored state must come from the same stream (fingerprint) and fit this rank's episode lists.
fn check_state(s: LoaderState, plan: &plan::Plan) -> Result<LoaderState> {
    if s.version != 1 {
        return Err(LoaderError::State(format!("version {} (this build reads 1)", s.version)));
    }
    if s.fingerprint != plan.fingerprint {
        return Err(LoaderError::State(format!(
            "fingerprint {} is not this config and these shards ({}): seed, rank, clip settings, mixture or shard \
             contents differ",
            s.fingerprint, plan.fingerprint
        )));
    }
    for d in &plan.datasets {
        let st = s.datasets.get(&d.name).ok_or_else(|| LoaderError::State(format!("no entry for dataset `{}`", d.name)))?;
        let n = d.episodes.len();
        if st.buffer.is_empty() || st.buffer.len() > n || st.next > n || st.buffer.iter().any(|&e| e as usize >= n) {
            return Err(LoaderError::State(format!("dataset `{}`: cursor or buffer outside its {n} episodes", d.name)));
        }
    }
    Ok(s)
}
