//! `spotlight bench backbone`: images/s of our forward vs the same network in PyTorch eager, run by a
//! Python subprocess with the same thread count, device and dtype.

use super::config::Dinov2Config;
use super::dinov2::Dinov2;
use crate::error::{Error, Result};
use std::time::Instant;
use tch::{Device, Kind, Tensor};

const REFERENCE: &str = include_str!("bench_ref.py");

#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub resolution: i64,
    pub batch: i64,
    pub iters: usize,
    pub device: Device,
    pub bf16: bool,
    /// Intra-op threads for both runs.
    pub threads: i32,
}

#[derive(Debug, Clone)]
pub struct BenchResult {
    pub images_per_s: f64,
    pub reference_images_per_s: Option<f64>,
    /// Achieved model FLOP/s (2 × multiply-adds of the forward) in GFLOP/s.
    pub gflops_per_s: f64,
}

/// Multiply-adds of one image: patch embed + per block (qkv, proj, MLP, attention scores and sums).
pub fn macs_per_image(cfg: &Dinov2Config, resolution: i64) -> f64 {
    let (gh, gw) = cfg.grid(resolution, resolution);
    let n = (1 + cfg.num_register_tokens + gh * gw) as f64;
    let d = cfg.embed_dim as f64;
    let ffn = match cfg.ffn {
        super::config::Ffn::Mlp => 2.0 * d * cfg.mlp_hidden as f64,
        super::config::Ffn::Swiglu => 3.0 * d * cfg.mlp_hidden as f64,
    };
    let block = n * (4.0 * d * d + ffn) + 2.0 * n * n * d;
    (gh * gw) as f64 * 3.0 * (cfg.patch_size * cfg.patch_size) as f64 * d + cfg.depth as f64 * block
}

pub fn run(preset: &str, o: &BenchOptions, python: Option<&str>) -> Result<BenchResult> {
    let cfg = Dinov2Config::named(preset)?;
    if o.batch < 1 || o.iters < 1 {
        return Err(Error::Invalid("batch and iters must be ≥ 1".into()));
    }
    tch::set_num_threads(o.threads);
    let mut model = Dinov2::from_config_random(cfg.clone(), 0, o.device)?;
    model.set_batch_chunk(o.batch);
    let kind = if o.bf16 { Kind::BFloat16 } else { Kind::Float };
    model.set_kind(kind);
    let x = Tensor::randn([o.batch, 3, o.resolution, o.resolution], (kind, o.device));
    let sync = || {
        if let Device::Cuda(i) = o.device {
            tch::Cuda::synchronize(i as i64);
        }
    };
    model.forward(&x)?;
    sync();
    let t0 = Instant::now();
    for _ in 0..o.iters {
        model.forward(&x)?;
    }
    sync();
    let images_per_s = (o.batch as usize * o.iters) as f64 / t0.elapsed().as_secs_f64();
    let reference_images_per_s = python.map(|py| reference(py, &cfg, o)).transpose()?;
    let gflops_per_s = 2.0 * macs_per_image(&cfg, o.resolution) * images_per_s / 1e9;
    Ok(BenchResult { images_per_s, reference_images_per_s, gflops_per_s })
}

fn reference(python: &str, cfg: &Dinov2Config, o: &BenchOptions) -> Result<f64> {
    let device = match o.device {
        Device::Cuda(i) => format!("cuda:{i}"),
        _ => "cpu".to_string(),
    };
    let args = [cfg.embed_dim, cfg.depth, cfg.num_heads, o.resolution, o.batch, o.iters as i64, o.threads as i64].map(|v| v.to_string());
    let out = std::process::Command::new(python)
        .arg("-c")
        .arg(REFERENCE)
        .args(args)
        .arg(device)
        .arg(if o.bf16 { "1" } else { "0" })
        .env("OMP_NUM_THREADS", o.threads.to_string())
        .output()
        .map_err(|e| Error::Invalid(format!("running the PyTorch reference with `{python}`: {e}")))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(Error::Invalid(format!("PyTorch reference failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr))));
    }
    stdout.trim().parse().map_err(|_| Error::Invalid(format!("PyTorch reference printed `{}`", stdout.trim())))
}

#[cfg(test)]
mod tests {
    #[test]
    fn b14_macs_match_the_published_count() {
        // timm lists 151.71 GMACs for vit_base_patch14_dinov2 at 518 px (model-spec.md §5).
        let cfg = super::Dinov2Config::named("vitb14").unwrap();
        let g = super::macs_per_image(&cfg, 518) / 1e9;
        assert!((g - 151.7).abs() < 1.5, "{g}");
    }
}
