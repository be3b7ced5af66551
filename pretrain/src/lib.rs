//! Temporal DINOSAUR on libtorch (tch): DINOv2 backbone, slot model, trainer, export.
//! The module tree mirrors the checkpoint key tree.

pub mod error;
pub use error::{Error, Result};

/// Runs `f` right after `tch::manual_seed(seed)`, holding a process-wide lock: libtorch's default generator is
/// global, so without it a second thread drawing random numbers in between (parallel tests, a library user's
/// threads) would change "seeded" initial weights. Every draw from that generator in this crate (model
/// construction, also when the weights are then overwritten) goes through here.
pub fn seeded<T>(seed: i64, f: impl FnOnce() -> T) -> T {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    tch::manual_seed(seed);
    f()
}

pub mod backbone;
pub mod export;
pub mod features;
pub mod losses;
pub mod metrics;
pub mod model;
pub mod optim;
pub mod train;
pub mod viz;
