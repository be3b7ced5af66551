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
pub mod bench;
mod config;
pub mod dump;
mod error;
mod index;
mod open;
mod plan;
mod preprocess;
mod rows;
mod sampler;
mod stream;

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
pub use stream::{ClipStream, SampledClip};

use crate::mixture::Mixture;
use crate::storage::Location;
use assemble::Assembler;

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
        let stream = ClipStream::from_sources(&config, sources, weights, state)?;
        Self::start(config, stream, rows)
    }

    fn start(config: LoaderConfig, mut stream: ClipStream, rows: Arc<dyn RowSource>) -> Result<Self> {
        let (summary, state) = (stream.datasets().to_vec(), stream.state().clone());
        let assembler = Assembler::new(&config, stream.datasets.clone(), rows);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.threads)
            .thread_name(|i| format!("clip-loader-{i}"))
            .build()
            .map_err(|e| LoaderError::Worker(format!("cannot start the decode pool: {e}")))?;
        let (tx, rx) = bounded::<Delivery>(config.prefetch);
        let stop = Arc::new(AtomicBool::new(false));
        let (stop_w, batch_size) = (stop.clone(), config.batch_size);
        let worker = std::thread::Builder::new()
            .name("clip-loader".into())
            .spawn(move || {
                while !stop_w.load(Ordering::Relaxed) {
                    let specs: Vec<_> = (0..batch_size).map(|_| stream.next_spec()).collect();
                    let result = pool.install(|| assembler.assemble(&specs));
                    let failed = result.is_err();
                    if tx.send((result, stream.state().clone())).is_err() || failed {
                        break;
                    }
                }
            })
            .map_err(|e| LoaderError::Worker(format!("cannot start the loader thread: {e}")))?;
        Ok(Self { config, summary, state, rx: Some(rx), worker: Some(worker), stop, done: false })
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

#[cfg(test)]
mod tests;
