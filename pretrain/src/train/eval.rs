//! `spotlight eval slots`: FG-ARI, mBO and video FG-ARI of a checkpoint's decoder masks against
//! ground-truth instance masks of held-out clips, next to two trivial baselines.
use super::backbone::Backbone;
use super::config::PretrainConfig;
use crate::error::{Error, Result};
use super::{checkpoint, forward, io_dims, load_weights, make_source, rng};
use crate::metrics::SlotMetrics;
use crate::model::SlotModel;
use rand::SeedableRng;
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor, nn};

/// Seed of the slot noise used for evaluation and pictures (fixed so numbers are reproducible).
pub const EVAL_NOISE_SEED: u64 = 0x5107;

/// Evaluation request.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Run directory (newest checkpoint) or a checkpoint directory.
    pub checkpoint: PathBuf,
    /// Shard roots to evaluate on instead of the held-out part of the training data (`source = "shards"`).
    pub shards: Vec<String>,
    /// Override K (all slots share one Gaussian, so any K works).
    pub num_slots: Option<i64>,
    /// Held-out batches to score.
    pub batches: usize,
    pub device: Device,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    pub checkpoint: PathBuf,
    pub step: u64,
    pub num_slots: i64,
    /// The trained model's decoder masks (what the paper reports).
    pub model: SlotMetrics,
    /// The trained model's last-frame slot-attention masks (diagnostic).
    pub slot_attention: SlotMetrics,
    /// Same architecture with its initial (untrained, seed-equal) weights.
    pub untrained: SlotMetrics,
    /// A fixed partition of the frame into K vertical stripes of equal width.
    pub stripes: SlotMetrics,
    /// The ceiling of masks on this patch grid: the ground truth itself, average-pooled to the grid and
    /// resized back like the model's masks (small objects lose their edges to the background).
    pub patch_oracle: SlotMetrics,
}

/// Decoder masks (B, T, K, P) on a `grid` → per-pixel argmax labels (B·T·H·W) after a bilinear resize
/// to `size` (model-spec §3.7: masks reshaped to the patch grid, bilinear to GT size, argmax over K).
pub fn masks_to_labels(masks: &Tensor, grid: (i64, i64), size: (i64, i64)) -> Vec<u16> {
    let s = masks.size();
    let (b, t, k) = (s[0], s[1], s[2]);
    let m = masks.to_kind(Kind::Float).to_device(Device::Cpu).reshape([b * t, k, grid.0, grid.1]);
    let up = m.upsample_bilinear2d([size.0, size.1], false, None, None);
    let idx = up.argmax(1, false).to_kind(Kind::Int64).flatten(0, -1);
    Vec::<i64>::try_from(&idx).unwrap_or_default().into_iter().map(|v| v as u16).collect()
}

/// Ground-truth ids [B, T, H, W] → their one-hot average-pooled to `grid`, as masks (B, T, C, P).
fn pooled_truth(gt: &[u8], b: usize, t: usize, size: (i64, i64), grid: (i64, i64)) -> Tensor {
    let classes = gt.iter().copied().max().unwrap_or(0) as i64 + 1;
    let ids = Tensor::from_slice(gt).to_kind(Kind::Int64).view([(b * t) as i64, size.0, size.1]);
    let onehot = ids.one_hot(classes).permute([0, 3, 1, 2]).to_kind(Kind::Float);
    let pooled = onehot.adaptive_avg_pool2d([grid.0, grid.1]);
    pooled.view([b as i64, t as i64, classes, grid.0 * grid.1])
}

fn stripes(k: i64, t: usize, h: usize, w: usize) -> Vec<u16> {
    let mut out = Vec::with_capacity(t * h * w);
    for _ in 0..t {
        for _ in 0..h {
            out.extend((0..w).map(|x| ((x as i64 * k) / w as i64) as u16));
        }
    }
    out
}

pub fn evaluate(opts: &EvalOptions) -> Result<EvalReport> {
    let dir = checkpoint::resolve(&opts.checkpoint)?;
    let ck = checkpoint::load(&dir)?;
    let mut cfg: PretrainConfig = serde_json::from_value(ck.state["config"].clone()).map_err(|e| Error::ckpt(&dir, format!("config: {e}")))?;
    if !opts.shards.is_empty() {
        cfg.data.source = super::config::DataSource::Shards;
        cfg.data.shards = opts.shards.clone();
        // Other roots: score all their episodes, not just the ones held out by the training hash.
        cfg.data.loader.holdout_fraction = 0.0;
    }
    let step = ck.state["step"].as_u64().unwrap_or(0);
    let backbone = Backbone::for_run(&cfg, opts.device, Kind::Float)?;
    let (io, grid) = io_dims(&cfg, &backbone)?;
    let build = |weights: Option<&Path>| -> Result<(nn::VarStore, SlotModel)> {
        let mut vs = nn::VarStore::new(opts.device);
        let model = crate::seeded(cfg.seed as i64, || SlotModel::new(&vs.root(), &cfg.model, io));
        if weights.is_some() {
            load_weights(&mut vs, &ck.model, &dir)?;
        }
        Ok((vs, model))
    };
    let (_vs, trained) = build(Some(&dir))?;
    let (_vs0, untrained) = build(None)?;
    let k = opts.num_slots.unwrap_or(cfg.model.num_slots);
    if k < 1 {
        return Err(Error::Other(format!("--num-slots {k} must be ≥ 1")));
    }
    let mut src = make_source(&cfg, true, false)?;
    let mut noise_rng = rng::Pcg::seed_from_u64(EVAL_NOISE_SEED);
    let (mut m, mut u, mut s, mut sa, mut oracle): (SlotMetrics, SlotMetrics, SlotMetrics, SlotMetrics, SlotMetrics) = Default::default();
    for _ in 0..opts.batches.max(1) {
        let clips = src.next_clips()?;
        let gt = clips.masks.as_ref().ok_or_else(|| Error::Data("evaluation needs ground-truth masks; the data source has none".into()))?;
        let noise = rng::normal_tensor(&mut noise_rng, &[clips.b as i64, k, cfg.model.slot_dim]);
        let plane = clips.t * clips.h * clips.w;
        let base = stripes(k, clips.t, clips.h, clips.w);
        let size = (clips.h as i64, clips.w as i64);
        let (out, _) = tch::no_grad(|| forward(&trained, &backbone, &clips, &noise, opts.device, Kind::Float))?;
        let (out0, _) = tch::no_grad(|| forward(&untrained, &backbone, &clips, &noise, opts.device, Kind::Float))?;
        for (masks, acc) in [(&out.masks, &mut m), (&out.sa_masks, &mut sa), (&out0.masks, &mut u)] {
            let labels = masks_to_labels(masks, grid, size);
            for i in 0..clips.b {
                acc.add_clip(&gt[i * plane..(i + 1) * plane], &labels[i * plane..(i + 1) * plane], clips.t);
            }
        }
        let truth = masks_to_labels(&pooled_truth(gt, clips.b, clips.t, size, grid), grid, size);
        for i in 0..clips.b {
            s.add_clip(&gt[i * plane..(i + 1) * plane], &base, clips.t);
            oracle.add_clip(&gt[i * plane..(i + 1) * plane], &truth[i * plane..(i + 1) * plane], clips.t);
        }
    }
    Ok(EvalReport { checkpoint: dir, step, num_slots: k, model: m, slot_attention: sa, untrained: u, stripes: s, patch_oracle: oracle })
}

/// `spotlight viz`: mask pictures of `clips` held-out clips into `out`. Returns the files written.
pub fn write_viz(checkpoint_path: &Path, out: &Path, num_slots: Option<i64>, clips: usize, device: Device) -> Result<Vec<PathBuf>> {
    let dir = checkpoint::resolve(checkpoint_path)?;
    let ck = checkpoint::load(&dir)?;
    let mut cfg: PretrainConfig = serde_json::from_value(ck.state["config"].clone()).map_err(|e| Error::ckpt(&dir, format!("config: {e}")))?;
    cfg.data.synthetic.batch_size = clips.max(1);
    cfg.data.loader.batch_size = clips.max(1);
    let backbone = Backbone::for_run(&cfg, device, Kind::Float)?;
    let (io, grid) = io_dims(&cfg, &backbone)?;
    let mut vs = nn::VarStore::new(device);
    let model = crate::seeded(0, || SlotModel::new(&vs.root(), &cfg.model, io));
    load_weights(&mut vs, &ck.model, &dir)?;
    let k = num_slots.unwrap_or(cfg.model.num_slots);
    let batch = make_source(&cfg, true, true)?.next_clips()?;
    let mut r = rng::Pcg::seed_from_u64(EVAL_NOISE_SEED);
    let noise = rng::normal_tensor(&mut r, &[batch.b as i64, k, cfg.model.slot_dim]);
    let (o, _) = tch::no_grad(|| forward(&model, &backbone, &batch, &noise, device, Kind::Float))?;
    let labels = masks_to_labels(&o.masks, grid, (batch.h as i64, batch.w as i64));
    let name = format!("step-{:08}", ck.state["step"].as_u64().unwrap_or(0));
    crate::viz::write_pictures(out, &name, &batch, &labels, clips)?;
    Ok(vec![out.join(format!("{name}.png")), out.join(format!("{name}.gif"))])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The patch oracle is the truth itself when the grid is the pixel grid, and loses small objects'
    /// edges on a coarser one.
    #[test]
    fn patch_oracle_is_exact_at_pixel_resolution() {
        // One 4×4 frame: background, a 2×2 object (id 1) and a one-pixel object (id 2).
        let gt: Vec<u8> = vec![0, 0, 0, 0, 0, 1, 1, 0, 0, 1, 1, 0, 0, 0, 0, 2];
        let score = |grid: (i64, i64)| {
            let labels = masks_to_labels(&pooled_truth(&gt, 1, 1, (4, 4), grid), grid, (4, 4));
            let mut m = SlotMetrics::default();
            m.add_clip(&gt, &labels, 1);
            (labels, m.fg_ari)
        };
        let (labels, ari) = score((4, 4));
        assert_eq!(labels, gt.iter().map(|&v| v as u16).collect::<Vec<_>>());
        assert!((ari - 1.0).abs() < 1e-12, "{ari}");
        let (labels, _) = score((2, 2));
        assert_eq!(labels[15], 0, "a one-pixel object vanishes on a 2×2 grid");
    }
}
