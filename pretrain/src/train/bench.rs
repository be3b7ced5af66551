//! `spotlight bench train`: timed optimizer steps of a config in a throw-away run directory.
use super::{PretrainConfig, Result, RunOptions, TrainError, Trainer};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainBench {
    pub steps_per_s: f64,
    pub clips_per_s: f64,
}

/// 3 warm-up steps, then `steps` timed ones (data generation included, as in training).
pub fn bench_train(cfg: &PretrainConfig, device: tch::Device, steps: u64) -> Result<TrainBench> {
    let dir = std::env::temp_dir().join(format!("spotlight-bench-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let opts = RunOptions { run_dir: dir.clone(), device, resume: false, stop: Arc::new(AtomicBool::new(false)) };
    let mut t = Trainer::new(cfg.clone(), opts)?;
    for _ in 0..3 {
        t.train_step()?;
    }
    let start = Instant::now();
    let mut clips = 0.0;
    for _ in 0..steps.max(1) {
        let r = t.train_step()?;
        clips += r.clips;
    }
    if let tch::Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
    let dt = start.elapsed().as_secs_f64();
    std::fs::remove_dir_all(&dir).map_err(|e| TrainError::io(&dir, e))?;
    Ok(TrainBench { steps_per_s: steps.max(1) as f64 / dt, clips_per_s: clips / dt })
}
