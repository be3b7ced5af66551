//! The clip loader: weighted, shuffled, resumable batches of T-frame video clips from shard roots.
//!
//! ```text
//!  manifests ─► plan (datasets, weights, stride, cameras, rank's episodes)
//!                 │
//!  worker thread: sampler (one thread, per-clip seeded RNG) ─► ClipSpec × B
//!                 └► rayon pool: selective row reads ─► decode ─► resize+crop ─► flip ─► [B,T,3,H,W]
//!                 └► bounded channel (`prefetch` batches) ─► ClipLoader::next()
//! ```
//! The stream is a pure function of (config, shards, state): threads only change speed. Each batch travels with
//! the sampler state after it, so [`ClipLoader::state`] is exactly "after the last batch you received".

mod assemble;
mod batch;
mod config;
mod error;
mod index;
mod open;
mod plan;
mod preprocess;
mod rows;
mod sampler;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use crossbeam_channel::{Receiver, bounded};

pub use batch::{Batch, ClipMeta};
pub use config::{CropMode, LoaderConfig, OutputKind, ResizeFilter, Subset};
pub use error::{LoaderError, Result};
pub use index::{DatasetSource, ShardEpisodes, is_held_out};
pub use plan::{DatasetPlan, Weights};
pub use preprocess::{CropBox, IMAGENET_MEAN, IMAGENET_STD};
pub use rows::RowSource;
pub use sampler::{LoaderState, StreamState};

use crate::mixture::Mixture;
use crate::storage::Location;
use assemble::Assembler;
use sampler::{DrawRules, Sampler};

type Delivery = (Result<Batch>, LoaderState);

/// Streams [`Batch`]es forever (datasets repeat epoch after epoch); stops only after yielding an error.
pub struct ClipLoader {
    config: LoaderConfig,
    summary: Vec<DatasetPlan>,
    state: LoaderState,
    rx: Option<Receiver<Delivery>>,
    worker: Option<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    done: bool,
}

impl ClipLoader {
    /// A loader over the shard roots (their `manifest.json`s), sampling datasets by `mixture` (or, without one, by
    /// the manifests' `weight`s, plain mode), from the first clip on.
    pub fn new(config: LoaderConfig, roots: &[Location], mixture: Option<&Mixture>) -> Result<Self> {
        let o = open::open_roots(&config, roots, mixture)?;
        Self::from_sources(config, o.sources, &o.weights, o.rows, None)
    }

    /// Like [`new`](Self::new), continuing exactly after the batch whose [`state`](Self::state) was saved. The
    /// config may differ only where it does not change which clips are drawn: threads, prefetch, batch size,
    /// output buffers, resolution and filter.
    pub fn restore(config: LoaderConfig, roots: &[Location], mixture: Option<&Mixture>, state: LoaderState) -> Result<Self> {
        let o = open::open_roots(&config, roots, mixture)?;
        Self::from_sources(config, o.sources, &o.weights, o.rows, Some(state))
    }

    /// A loader over datasets described by `sources`, reading rows through `rows`, starting at `state` (or at the
    /// beginning). This is the storage-independent core; `new`/`restore` build `sources` from manifests.
    pub fn from_sources(
        config: LoaderConfig,
        sources: Vec<DatasetSource>,
        weights: &Weights,
        rows: Arc<dyn RowSource>,
        state: Option<LoaderState>,
    ) -> Result<Self> {
        config.validate().map_err(LoaderError::Config)?;
        let plan = plan::make_plan(&config, sources, weights)?;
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
        let datasets = Arc::new(plan.datasets);
        let assembler = Assembler::new(&config, datasets.clone(), rows);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.threads)
            .thread_name(|i| format!("clip-loader-{i}"))
            .build()
            .map_err(|e| LoaderError::Worker(format!("cannot start the decode pool: {e}")))?;
        let (tx, rx) = bounded::<Delivery>(config.prefetch);
        let stop = Arc::new(AtomicBool::new(false));
        let (stop_w, batch_size, mut st) = (stop.clone(), config.batch_size, state.clone());
        let worker = std::thread::Builder::new()
            .name("clip-loader".into())
            .spawn(move || {
                while !stop_w.load(Ordering::Relaxed) {
                    let specs: Vec<_> = (0..batch_size).map(|_| sampler.next_clip(&datasets, &mut st)).collect();
                    let result = pool.install(|| assembler.assemble(&specs));
                    let failed = result.is_err();
                    if tx.send((result, st.clone())).is_err() || failed {
                        break;
                    }
                }
            })
            .map_err(|e| LoaderError::Worker(format!("cannot start the loader thread: {e}")))?;
        Ok(Self { config, summary: plan.summary, state, rx: Some(rx), worker: Some(worker), stop, done: false })
    }

    /// The stream position after the last batch returned by `next` (the start state before the first). Save it
    /// with the model; `restore` with the same config and shards continues with the very next batch.
    pub fn state(&self) -> LoaderState {
        self.state.clone()
    }

    /// Per dataset: probability, stride and effective fps, cameras, episode counts, notes.
    pub fn datasets(&self) -> &[DatasetPlan] {
        &self.summary
    }

    pub fn config(&self) -> &LoaderConfig {
        &self.config
    }

    /// The next batch (blocks until the worker has one).
    pub fn next_batch(&mut self) -> Option<Result<Batch>> {
        if self.done {
            return None;
        }
        let rx = self.rx.as_ref()?;
        match rx.recv() {
            Ok((Ok(batch), state)) => {
                self.state = state;
                Some(Ok(batch))
            }
            Ok((Err(e), _)) => {
                self.done = true;
                Some(Err(e))
            }
            Err(_) => {
                self.done = true;
                let why = match self.worker.take().map(JoinHandle::join) {
                    Some(Err(panic)) => panic_message(&panic),
                    _ => "the worker thread ended".to_string(),
                };
                Some(Err(LoaderError::Worker(why)))
            }
        }
    }
}

impl Iterator for ClipLoader {
    type Item = Result<Batch>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_batch()
    }
}

impl Drop for ClipLoader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        drop(self.rx.take()); // unblocks a worker waiting to send
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

fn panic_message(p: &Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>().map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "the worker thread panicked".to_string())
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

#[cfg(test)]
mod tests;
