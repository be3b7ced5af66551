//! `spotlight bench train`: timed optimizer steps of a config in a throw-away run directory, and the
//! shapes an equivalent PyTorch step needs (tests/python/bench_train_reference.py).
use super::backbone::Backbone;
use super::{PretrainConfig, Result, RunOptions, Error, Trainer, io_dims};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainBench {
    pub steps_per_s: f64,
    pub clips_per_s: f64,
    /// What the PyTorch reference must build to time the same step: batch shape, feature size and the
    /// backbone (`color_patches`, `dinov2` with its architecture, or `cache` = precomputed features).
    pub reference: serde_json::Value,
}

/// 3 warm-up steps, then `steps` timed ones (data loading included, as in training).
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
    let reference = reference_spec(cfg, &t.backbone)?;
    std::fs::remove_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    Ok(TrainBench { steps_per_s: steps.max(1) as f64 / dt, clips_per_s: clips / dt, reference })
}

fn reference_spec(cfg: &PretrainConfig, bb: &Backbone) -> Result<serde_json::Value> {
    let (io, grid) = io_dims(cfg, bb)?;
    let (batch_size, clip_len, side) = super::clip_shape(cfg);
    let backbone = match bb {
        Backbone::ColorPatches(c) => serde_json::json!({"kind": "color_patches", "patch": c.patch(), "sigma": cfg.backbone.sigma, "chroma": c.chroma()}),
        Backbone::Dinov2 { model, .. } => {
            let a = model.config();
            serde_json::json!({"kind": "dinov2", "embed_dim": a.embed_dim, "depth": a.depth, "num_heads": a.num_heads,
                "patch": a.patch_size, "pos_grid": a.native_grid, "registers": a.num_register_tokens})
        }
        Backbone::Cache(_) => serde_json::json!({"kind": "cache"}),
    };
    Ok(serde_json::json!({
        "batch_size": batch_size, "grad_accum": cfg.optim.grad_accum,
        "clip_len": clip_len, "height": side, "width": side, "grid": [grid.0, grid.1],
        "feature_dim": io.feature_dim, "precision": cfg.train.precision, "backbone": backbone,
    }))
}
