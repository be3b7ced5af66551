//! The training loop: config → data source → frozen backbone → slot model → losses → AdamW, with
//! metrics.jsonl, TensorBoard scalars, atomic checkpoints, exact resume and a stop flag
//! (the CLI sets it on SIGINT/SIGTERM).
pub mod backbone;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod embedded;
pub mod eval;
pub mod events;
pub mod rng;
pub mod shards;
pub mod synthetic;

pub use config::PretrainConfig;
pub use crate::error::{Error, Result};

use crate::losses;
use crate::model::{IoDims, ModelOutput, SlotModel};
use crate::optim::AdamW;
use backbone::{Backbone, Features};
use config::{DataSource, Precision};
use data::{ClipSource, Clips};
use rand::SeedableRng;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn};

/// How one `spotlight pretrain` invocation runs (CLI flags on top of the config).
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub run_dir: PathBuf,
    pub device: Device,
    pub resume: bool,
    /// Set by a signal handler: save a checkpoint after the current step and return.
    pub stop: Arc<AtomicBool>,
}

/// One logged optimizer step.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct StepReport {
    pub step: u64,
    pub loss: f64,
    pub loss_feature: f64,
    pub loss_similarity: f64,
    pub lr: f64,
    pub grad_norm: f64,
    pub clips_per_s: f64,
    /// Clips consumed by this step (all micro-batches).
    #[serde(skip)]
    pub clips: f64,
}

/// How a run ended.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub final_step: u64,
    pub interrupted: bool,
    pub checkpoint: Option<PathBuf>,
    pub last: Option<StepReport>,
}

/// Builds the clip stream a config asks for (`holdout` = the held-out side, for evaluation). Frames are
/// decoded when the backbone needs them or `pictures` are drawn; a feature-cache run otherwise reads none.
pub fn make_source(cfg: &PretrainConfig, holdout: bool, pictures: bool) -> Result<Box<dyn ClipSource>> {
    let pixels = pictures || cfg.backbone.kind != backbone::BackboneKind::FeatureCache;
    match cfg.data.source {
        DataSource::Synthetic => {
            let split = if holdout { synthetic::Split::Holdout } else { synthetic::Split::Train };
            Ok(Box::new(synthetic::SyntheticSource::new(&cfg.data.synthetic, split)?))
        }
        DataSource::Shards => Ok(Box::new(shards::ShardSource::new(&cfg.data.loader, &cfg.data.shards, holdout, pixels)?)),
        DataSource::Embedded => {
            let (roots, _) = embedded::ensure(&cfg.data.embedded, &embedded::default_cache_root()?)?;
            Ok(Box::new(shards::ShardSource::new(&cfg.data.loader, &roots, holdout, pixels)?))
        }
    }
}

/// Frame size (H, W) the config's data source produces.
pub fn frame_size(cfg: &PretrainConfig) -> (i64, i64) {
    let r = clip_shape(cfg).2 as i64;
    (r, r)
}

/// (clips per batch B, frames per clip T, frame side) of the config's data source.
pub fn clip_shape(cfg: &PretrainConfig) -> (usize, usize, usize) {
    match cfg.data.source {
        DataSource::Synthetic => (cfg.data.synthetic.batch_size, cfg.data.synthetic.clip_len, cfg.data.synthetic.resolution),
        DataSource::Shards | DataSource::Embedded => (cfg.data.loader.batch_size, cfg.data.loader.clip_len, cfg.data.loader.resolution as usize),
    }
}

/// Model I/O sizes implied by config + backbone.
pub fn io_dims(cfg: &PretrainConfig, bb: &Backbone) -> Result<(IoDims, (i64, i64))> {
    let (dim, _) = bb.dims();
    let grid = bb.grid(frame_size(cfg))?;
    let p = grid.0 * grid.1;
    let sim = if cfg.loss.similarity_weight > 0.0 { p } else { 0 };
    Ok((IoDims { feature_dim: dim, num_patches: p, sim_outputs: sim }, grid))
}

/// Backbone + slot model on one batch. `noise` (B, K, Ds) on the CPU.
pub fn forward(model: &SlotModel, bb: &Backbone, clips: &Clips, noise: &Tensor, device: Device, kind: Kind) -> Result<(ModelOutput, Features)> {
    let (b, t) = (clips.b as i64, clips.t as i64);
    let feats = bb.features(clips, device)?;
    let p = feats.tokens.size()[1];
    let tokens = feats.tokens.view([b, t, p, -1]);
    let keys = feats.keys.view([b, t, p, -1]);
    let out = model.forward(&tokens.to_kind(kind), &noise.to_device(device).to_kind(kind));
    Ok((out, Features { tokens, keys }))
}

pub struct Trainer {
    cfg: PretrainConfig,
    opts: RunOptions,
    vs: nn::VarStore,
    model: SlotModel,
    backbone: Backbone,
    opt: AdamW,
    rng: rng::Pcg,
    source: Box<dyn ClipSource>,
    kind: Kind,
    events: events::EventWriter,
}

impl Trainer {
    pub fn new(cfg: PretrainConfig, opts: RunOptions) -> Result<Self> {
        cfg.validate().map_err(|reason| Error::Config { path: "config".into(), reason })?;
        if cfg.train.threads > 0 {
            tch::set_num_threads(cfg.train.threads as i32);
        }
        let kind = match (cfg.train.precision, opts.device) {
            (Precision::Fp32, _) => Kind::Float,
            (Precision::Bf16, Device::Cuda(_)) => Kind::BFloat16,
            (Precision::Bf16, _) => {
                // Same code path as on CUDA (that is what the CPU tests check); slow on most CPUs.
                tracing::warn!("train.precision = \"bf16\" on the CPU: meant for checks, fp32 is faster here");
                Kind::BFloat16
            }
        };
        let run_dir = opts.run_dir.clone();
        std::fs::create_dir_all(&run_dir).map_err(|e| Error::io(&run_dir, e))?;
        let existing = checkpoint::latest(&run_dir)?;
        if existing.is_some() && !opts.resume {
            return Err(Error::Other(format!(
                "{} already holds checkpoints; pass --resume to continue it or choose another --out",
                run_dir.display()
            )));
        }
        let backbone = Backbone::for_run(&cfg, opts.device, kind)?;
        let (io, _) = io_dims(&cfg, &backbone)?;
        // Seeded after the backbone is loaded, so the slot model's initial weights do not depend on whether
        // loading drew random numbers (a live DINOv2 and its feature cache give the same model).
        let vs = nn::VarStore::new(opts.device);
        let model = crate::seeded(cfg.seed as i64, || SlotModel::new(&vs.root(), &cfg.model, io));
        let params: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
        let opt = AdamW::new(&cfg.optim, params);
        let rng = rng::Pcg::seed_from_u64(cfg.seed);
        let source = make_source(&cfg, false, false)?;
        let events = events::EventWriter::create(&run_dir)?;
        let mut t = Self { cfg, opts, vs, model, backbone, opt, rng, source, kind, events };
        let cfg_path = run_dir.join("config.json");
        let text = serde_json::to_vec_pretty(&t.cfg).map_err(|e| Error::Other(e.to_string()))?;
        write_atomic(&cfg_path, &text)?;
        if let Some(dir) = existing {
            t.restore(&dir)?;
        }
        Ok(t)
    }

    pub fn step(&self) -> u64 {
        self.opt.step
    }

    pub fn model(&self) -> &SlotModel {
        &self.model
    }

    fn restore(&mut self, dir: &Path) -> Result<()> {
        let ck = checkpoint::load(dir)?;
        let saved: PretrainConfig = serde_json::from_value(ck.state["config"].clone()).map_err(|e| Error::ckpt(dir, format!("config: {e}")))?;
        if saved.model != self.cfg.model || saved.backbone != self.cfg.backbone || saved.loss != self.cfg.loss {
            return Err(Error::ckpt(dir, "the checkpoint's model/backbone/loss config differs from the one given"));
        }
        load_weights(&mut self.vs, &ck.model, dir)?;
        let step = ck.state["step"].as_u64().ok_or_else(|| Error::ckpt(dir, "state.json has no `step`"))?;
        self.opt.load_state(step, &ck.optim).map_err(|r| Error::ckpt(dir, r))?;
        self.rng = serde_json::from_value(ck.state["rng"].clone()).map_err(|e| Error::ckpt(dir, format!("rng: {e}")))?;
        self.source.restore(&ck.state["data"])?;
        truncate_metrics(&self.opts.run_dir.join("metrics.jsonl"), step)?;
        Ok(())
    }

    /// Saves a checkpoint of the current state.
    pub fn save(&self) -> Result<PathBuf> {
        let state = serde_json::json!({
            "step": self.opt.step,
            "rng": self.rng,
            "data": self.source.state(),
            "config": self.cfg,
            "format": "spotlight-pretrain-checkpoint/1",
            "threads": tch::get_num_threads(),
        });
        let mut model: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        model.sort_by(|a, b| a.0.cmp(&b.0));
        checkpoint::save(&self.opts.run_dir, self.opt.step, &model, &self.opt.state_tensors(), &state, self.cfg.train.keep_checkpoints)
    }

    /// One optimizer step over `grad_accum` micro-batches.
    pub fn train_step(&mut self) -> Result<StepReport> {
        let t0 = Instant::now();
        let accum = self.cfg.optim.grad_accum;
        self.opt.zero_grad();
        let (mut lf_sum, mut ls_sum, mut clips) = (0.0, 0.0, 0usize);
        for _ in 0..accum {
            let batch = self.source.next_clips()?;
            let noise = rng::normal_tensor(&mut self.rng, &[batch.b as i64, self.cfg.model.num_slots, self.cfg.model.slot_dim]);
            let (out, feats) = forward(&self.model, &self.backbone, &batch, &noise, self.opts.device, self.kind)?;
            let lf = losses::feature_mse(&out.recon, &feats.tokens);
            let mut loss = &lf * self.cfg.loss.feature_weight;
            let mut ls_v = 0.0;
            if self.cfg.loss.similarity_weight > 0.0 && batch.t >= 2 {
                let ls = losses::similarity_ce(&out.recon, &feats.keys, self.model.io.feature_dim, self.cfg.loss.similarity_temperature);
                ls_v = ls.double_value(&[]);
                loss += ls * self.cfg.loss.similarity_weight;
            }
            (loss / accum as f64).backward();
            lf_sum += lf.double_value(&[]);
            ls_sum += ls_v;
            clips += batch.b;
        }
        let (lf, ls) = (lf_sum / accum as f64, ls_sum / accum as f64);
        let loss = self.cfg.loss.feature_weight * lf + self.cfg.loss.similarity_weight * ls;
        let step = self.opt.step + 1;
        let last_good = || checkpoint::latest(&self.opts.run_dir).ok().flatten().map(|p| p.display().to_string()).unwrap_or_else(|| "none".into());
        if !loss.is_finite() {
            return Err(Error::NonFinite { step, what: "loss", value: loss, last_good: last_good() });
        }
        let grad_norm = self.opt.clip();
        if !grad_norm.is_finite() {
            return Err(Error::NonFinite { step, what: "gradient norm", value: grad_norm, last_good: last_good() });
        }
        let lr = self.opt.step();
        let dt = t0.elapsed().as_secs_f64().max(1e-9);
        Ok(StepReport { step, loss, loss_feature: lf, loss_similarity: ls, lr, grad_norm, clips_per_s: clips as f64 / dt, clips: clips as f64 })
    }

    /// Trains until `steps` optimizer steps are done (or the stop flag is set), logging and
    /// checkpointing on the way. `on_step` sees every step (progress bars).
    pub fn run(&mut self, steps: u64, mut on_step: impl FnMut(&StepReport)) -> Result<RunSummary> {
        let mut last = None;
        let mut checkpoint = None;
        let tc = self.cfg.train.clone();
        while self.opt.step < steps {
            let r = self.train_step()?;
            on_step(&r);
            if r.step % tc.log_every == 0 || r.step == steps {
                self.log(&r)?;
            }
            let stop = self.opts.stop.load(Ordering::SeqCst);
            if r.step % tc.checkpoint_every == 0 || r.step == steps || stop {
                checkpoint = Some(self.save()?);
            }
            if tc.viz_every > 0 && r.step % tc.viz_every == 0 {
                self.write_viz(r.step)?;
            }
            last = Some(r);
            if stop {
                return Ok(RunSummary { final_step: self.opt.step, interrupted: true, checkpoint, last });
            }
        }
        Ok(RunSummary { final_step: self.opt.step, interrupted: false, checkpoint, last })
    }

    fn log(&mut self, r: &StepReport) -> Result<()> {
        let path = self.opts.run_dir.join("metrics.jsonl");
        let mut line = serde_json::to_string(r).map_err(|e| Error::Other(e.to_string()))?;
        line.push('\n');
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .and_then(|mut f| f.write_all(line.as_bytes()))
            .map_err(|e| Error::io(&path, e))?;
        self.events.scalars(
            r.step,
            &[("loss/total", r.loss), ("loss/feature", r.loss_feature), ("loss/similarity", r.loss_similarity), ("lr", r.lr), ("grad_norm", r.grad_norm), ("clips_per_s", r.clips_per_s)],
        )
    }

    /// Mask pictures of the first held-out batch under `RUN_DIR/viz/`.
    fn write_viz(&self, step: u64) -> Result<()> {
        let mut src = make_source(&self.cfg, true, true)?;
        let clips = src.next_clips()?;
        let mut r = rng::Pcg::seed_from_u64(eval::EVAL_NOISE_SEED);
        let noise = rng::normal_tensor(&mut r, &[clips.b as i64, self.cfg.model.num_slots, self.cfg.model.slot_dim]);
        let (out, _) = tch::no_grad(|| forward(&self.model, &self.backbone, &clips, &noise, self.opts.device, self.kind))?;
        let (_, grid) = io_dims(&self.cfg, &self.backbone)?;
        let labels = eval::masks_to_labels(&out.masks, grid, (clips.h as i64, clips.w as i64));
        let dir = self.opts.run_dir.join("viz");
        crate::viz::write_pictures(&dir, &format!("step-{step:08}"), &clips, &labels, 4)
    }
}

/// Copies saved tensors into every variable of `vs`; every variable must be present with its shape.
pub fn load_weights(vs: &mut nn::VarStore, tensors: &BTreeMap<String, Tensor>, path: &Path) -> Result<()> {
    let vars = vs.variables();
    let mut missing: Vec<String> = vars.keys().filter(|k| !tensors.contains_key(*k)).cloned().collect();
    missing.sort();
    if !missing.is_empty() {
        return Err(Error::ckpt(path, format!("missing keys: {}", missing.join(", "))));
    }
    tch::no_grad(|| {
        for (name, mut var) in vars {
            let src = &tensors[&name];
            if src.size() != var.size() {
                return Err(Error::ckpt(path, format!("`{name}` has shape {:?}, model expects {:?}", src.size(), var.size())));
            }
            var.copy_(&src.to_kind(var.kind()).to_device(var.device()));
        }
        Ok(())
    })
}

/// Temp file + fsync + rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    let mut f = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    f.write_all(bytes).and_then(|_| f.sync_all()).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// On resume, drops metrics lines logged after the checkpoint (they will be logged again).
fn truncate_metrics(path: &Path, step: u64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let kept: String = text
        .lines()
        .filter(|l| serde_json::from_str::<StepReport>(l).map(|r| r.step <= step).unwrap_or(false))
        .map(|l| format!("{l}\n"))
        .collect();
    write_atomic(path, kept.as_bytes())
}

#[cfg(test)]
mod tests;
