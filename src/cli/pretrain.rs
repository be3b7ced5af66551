//! `spotlight pretrain`, `spotlight viz` and `spotlight bench train`.
use anyhow::Context;
use clap::Args as ClapArgs;
use spotlight_pretrain::train::{self, PretrainConfig, RunOptions, Trainer, config::DataSource};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// Where to run: `cpu` or `cuda` (first GPU).
pub fn parse_device(s: &str) -> anyhow::Result<tch::Device> {
    match s {
        "cpu" => Ok(tch::Device::Cpu),
        "cuda" => {
            anyhow::ensure!(tch::Cuda::is_available(), "--device cuda: no CUDA device is visible to libtorch");
            Ok(tch::Device::Cuda(0))
        }
        other => anyhow::bail!("--device {other:?}: expected `cpu` or `cuda`"),
    }
}

#[derive(ClapArgs)]
pub struct Args {
    /// Pretrain config (configs/pretrain/*.toml).
    #[arg(long)]
    pub config: PathBuf,
    /// Run directory: checkpoints/, metrics.jsonl, TensorBoard events, viz/.
    #[arg(long)]
    pub out: PathBuf,
    /// Shard roots to train on (overrides `data.shards`; implies `data.source = "shards"`). Without it,
    /// `data.source = "embedded"` trains on the embedded sample, generated on first use into
    /// `$SPOTLIGHT_CACHE` (or `$XDG_CACHE_HOME/spotlight`, `~/.cache/spotlight`).
    #[arg(long, num_args = 1..)]
    pub shards: Vec<String>,
    /// Optimizer steps (overrides `train.steps`).
    #[arg(long)]
    pub steps: Option<u64>,
    /// `cpu` or `cuda`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Continue from the newest checkpoint in --out (exactly: same data, noise and optimizer state).
    #[arg(long)]
    pub resume: bool,
    /// Train from this `spotlight features` cache instead of running the backbone (sets
    /// `backbone.kind = "feature_cache"`, `backbone.cache`).
    #[arg(long)]
    pub feature_cache: Option<String>,
}

fn load_config(path: &std::path::Path, shards: &[String], feature_cache: Option<&str>) -> anyhow::Result<PretrainConfig> {
    let mut cfg = PretrainConfig::load(path)?;
    if !shards.is_empty() {
        cfg.data.source = DataSource::Shards;
        cfg.data.shards = shards.to_vec();
    }
    if let Some(cache) = feature_cache {
        cfg.backbone.kind = train::backbone::BackboneKind::FeatureCache;
        cfg.backbone.cache = Some(cache.to_string());
    }
    Ok(cfg)
}

pub fn run(a: Args) -> super::Exit {
    let cfg = load_config(&a.config, &a.shards, a.feature_cache.as_deref())?;
    if cfg.data.source == DataSource::Embedded {
        // Generate (first use) or find the cached sample now, so the user sees where it lives.
        let root = train::embedded::default_cache_root()?;
        let (roots, generated) = train::embedded::ensure(&cfg.data.embedded, &root)?;
        println!("embedded sample {}: {}", if generated { "generated" } else { "cached" }, roots.join(", "));
    }
    let steps = a.steps.unwrap_or(cfg.train.steps);
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // A second signal while the checkpoint is being written kills the process the usual way.
        signal_hook::flag::register_conditional_shutdown(sig, 130, Arc::clone(&stop)).context("installing signal handler")?;
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing signal handler")?;
    }
    let opts = RunOptions { run_dir: a.out.clone(), device: parse_device(&a.device)?, resume: a.resume, stop };
    let mut trainer = Trainer::new(cfg, opts)?;
    let start = trainer.step();
    let bar = indicatif::ProgressBar::new(steps);
    bar.set_position(start);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} [{elapsed_precise}<{eta_precise}] {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let summary = trainer.run(steps, |r| {
        bar.set_position(r.step);
        bar.set_message(format!("loss {:.5}  lr {:.2e}  {:.1} clips/s", r.loss, r.lr, r.clips_per_s));
    })?;
    bar.finish_and_clear();
    let ck = summary.checkpoint.map(|p| p.display().to_string()).unwrap_or_else(|| "none (no step run)".into());
    let loss = summary.last.map(|r| format!("{:.6}", r.loss)).unwrap_or_else(|| "-".into());
    if summary.interrupted {
        println!("interrupted at step {}; checkpoint {ck}; resume with --resume", summary.final_step);
    } else {
        println!("trained to step {} (loss {loss}); checkpoint {ck}", summary.final_step);
    }
    println!("metrics: {}", a.out.join("metrics.jsonl").display());
    Ok(std::process::ExitCode::SUCCESS)
}

#[derive(ClapArgs)]
pub struct VizArgs {
    /// Run directory (newest checkpoint) or one checkpoint directory.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Output directory for the PNG grid and GIF.
    #[arg(long)]
    pub out: PathBuf,
    /// Number of slots K (default: the trained K).
    #[arg(long)]
    pub num_slots: Option<i64>,
    /// Clips drawn (rows of the grid).
    #[arg(long, default_value_t = 4)]
    pub clips: usize,
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

pub fn run_viz(a: VizArgs) -> super::Exit {
    let written = train::eval::write_viz(&a.checkpoint, &a.out, a.num_slots, a.clips, parse_device(&a.device)?)?;
    for p in written {
        println!("{}", p.display());
    }
    Ok(std::process::ExitCode::SUCCESS)
}

#[derive(ClapArgs)]
pub struct BenchArgs {
    /// Pretrain config to time (default configs/pretrain/tiny.toml).
    #[arg(long, default_value = "configs/pretrain/tiny.toml")]
    pub config: PathBuf,
    /// Timed steps (after 3 warm-up steps).
    #[arg(long, default_value_t = 20)]
    pub steps: u64,
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Skip the PyTorch reference (python/spotlight_encoder twin via tests/python/bench_train_reference.py).
    #[arg(long)]
    pub no_reference: bool,
    /// Shard roots (as `pretrain --shards`).
    #[arg(long, num_args = 1..)]
    pub shards: Vec<String>,
    /// Time training from this feature cache instead of the live backbone (as `pretrain --feature-cache`).
    #[arg(long)]
    pub feature_cache: Option<String>,
}

pub fn run_bench(a: BenchArgs) -> super::Exit {
    let cfg = load_config(&a.config, &a.shards, a.feature_cache.as_deref())?;
    let device = parse_device(&a.device)?;
    let r = train::bench::bench_train(&cfg, device, a.steps)?;
    let backbone = r.reference["backbone"]["kind"].as_str().unwrap_or("?").to_string();
    println!("spotlight train step ({}, {} threads, backbone {backbone}): {:.2} steps/s, {:.1} clips/s", a.device, tch::get_num_threads(), r.steps_per_s, r.clips_per_s);
    if a.no_reference {
        return Ok(std::process::ExitCode::SUCCESS);
    }
    let cfg_json = serde_json::to_string(&cfg)?;
    let out = std::process::Command::new("python")
        .args(["tests/python/bench_train_reference.py", "--steps", &a.steps.to_string(), "--device", &a.device])
        .args(["--threads", &tch::get_num_threads().to_string(), "--config-json", &cfg_json, "--shape-json", &r.reference.to_string()])
        .output()
        .context("running the PyTorch reference (python on PATH; source scripts/env.sh)")?;
    anyhow::ensure!(out.status.success(), "PyTorch reference failed: {}", String::from_utf8_lossy(&out.stderr));
    let py: serde_json::Value = serde_json::from_slice(&out.stdout).context("PyTorch reference output")?;
    let py_steps = py["steps_per_s"].as_f64().unwrap_or(f64::NAN);
    println!("pytorch eager step (same model/batch/threads): {:.2} steps/s, {:.1} clips/s", py_steps, py["clips_per_s"].as_f64().unwrap_or(f64::NAN));
    println!("ratio spotlight / pytorch: {:.2}", r.steps_per_s / py_steps);
    Ok(std::process::ExitCode::SUCCESS)
}
