//! [`Encoder`]: frozen backbone + slot model built from [`Parts`], pixels → slots and masks.
use super::format::*;
use super::parts::Parts;
use crate::error::{Error, Result, TorchContext};
use crate::backbone::{Dinov2, LoadOptions};
use crate::model::SlotModel;
use crate::model::color_patches::ColorPatches;
use std::collections::BTreeMap;
use std::path::Path;
use tch::{Device, Kind, Tensor, nn};

/// One encode call's result, on the CPU.
#[derive(Debug)]
pub struct Encoded {
    /// Corrected slots (B, T, K, Ds).
    pub slots: Tensor,
    /// Decoder masks on the patch grid (B, T, K, h, w); they sum to 1 over K.
    pub masks: Tensor,
    /// Slot-attention masks of the last iteration (B, T, K, h, w).
    pub sa_masks: Tensor,
}

enum Frozen {
    Color(ColorPatches),
    Dinov2(Box<Dinov2>),
}

/// A loaded encoder. Not `Sync` (tch tensors): use it from one thread.
pub struct Encoder {
    spec: ExportModel,
    model: SlotModel,
    _vs: nn::VarStore,
    backbone: Frozen,
    device: Device,
    training: serde_json::Value,
}

impl Encoder {
    /// A run directory, checkpoint directory or export directory.
    pub fn open(path: &Path, device: Device) -> Result<Self> {
        Self::build(Parts::open(path)?, device)
    }

    pub fn build(parts: Parts, device: Device) -> Result<Self> {
        let Parts { spec, mut tensors, training, source } = parts;
        let (cfg, io) = spec.to_trainer().map_err(|r| Error::format(&source, r))?;
        let backbone = build_backbone(&spec.backbone, &mut tensors, &source, device)?;
        let mut vs = nn::VarStore::new(device);
        let model = crate::seeded(0, || SlotModel::new(&vs.root(), &cfg, io));
        copy_strict(&vs.variables(), &mut tensors, "", &source)?;
        if let Some(extra) = tensors.keys().next() {
            let names: Vec<&String> = tensors.keys().take(20).collect();
            return Err(Error::format(&source, format!("unexpected tensors ({}), first {extra}: {names:?}", tensors.len())));
        }
        vs.freeze();
        Ok(Self { spec, model, _vs: vs, backbone, device, training })
    }

    pub fn spec(&self) -> &ExportModel {
        &self.spec
    }

    pub fn training(&self) -> &serde_json::Value {
        &self.training
    }

    /// `frames` (B, T, 3, H, W) RGB in [0, 1] at the configured resolution; `noise` (B, K, Ds) standard
    /// normal (K = number of slots, any K).
    pub fn encode(&self, frames: &Tensor, noise: &Tensor) -> Result<Encoded> {
        let s = frames.size();
        let [h, w] = self.spec.input.resolution;
        if s.len() != 5 || s[2] != 3 || s[3] != h || s[4] != w {
            return Err(Error::Input(format!("frames {s:?}, expected (B, T, 3, {h}, {w})")));
        }
        let n = noise.size();
        if n.len() != 3 || n[0] != s[0] || n[2] != self.spec.slots.dim {
            return Err(Error::Input(format!("noise {n:?}, expected ({}, K, {})", s[0], self.spec.slots.dim)));
        }
        let (b, t) = (s[0], s[1]);
        let out = tch::no_grad(|| -> Result<_> {
            let dev = |v: &[f32; 3]| Tensor::from_slice(v).view([1, 3, 1, 1]).to_device(self.device);
            let x = (frames.to_kind(Kind::Float).to_device(self.device).view([b * t, 3, h, w]) - dev(&self.spec.input.mean)) / dev(&self.spec.input.std);
            let tokens = match &self.backbone {
                Frozen::Color(c) => c.forward(&x),
                Frozen::Dinov2(d) => d.forward(&x)?.prenorm,
            };
            let p = tokens.size()[1];
            let tokens = tokens.to_kind(Kind::Float).view([b, t, p, -1]);
            Ok(self.model.forward(&tokens, &noise.to_kind(Kind::Float).to_device(self.device)))
        })?;
        let (gh, gw) = self.spec.grid();
        let grid = |m: &Tensor| m.to_device(Device::Cpu).unflatten(-1, [gh, gw]);
        Ok(Encoded { slots: out.slots.to_device(Device::Cpu), masks: grid(&out.masks), sa_masks: grid(&out.sa_masks) })
    }
}

impl Encoder {
    /// [`Self::encode`] over `batch` clips at a time (bounded memory for many images / clips); the noise
    /// rows follow the clips, so the result equals one big call up to GEMM rounding.
    pub fn encode_batched(&self, frames: &Tensor, noise: &Tensor, batch: i64) -> Result<Encoded> {
        let (b, step) = (frames.size().first().copied().unwrap_or(0), batch.max(1));
        if b == 0 {
            return Err(Error::Input(format!("no clips to encode (frames {:?})", frames.size())));
        }
        let mut parts = Vec::new();
        for start in (0..b).step_by(step as usize) {
            let n = step.min(b - start);
            parts.push(self.encode(&frames.narrow(0, start, n), &noise.narrow(0, start, n))?);
        }
        let cat = |f: fn(&Encoded) -> &Tensor| Tensor::cat(&parts.iter().map(f).collect::<Vec<_>>(), 0);
        Ok(Encoded { slots: cat(|e| &e.slots), masks: cat(|e| &e.masks), sa_masks: cat(|e| &e.sa_masks) })
    }
}

/// Moves every variable's tensor out of `tensors` (under `prefix`) into the variable, checking names and
/// shapes; lists all missing / mis-shaped keys at once.
fn copy_strict(vars: &std::collections::HashMap<String, Tensor>, tensors: &mut BTreeMap<String, Tensor>, prefix: &str, source: &Path) -> Result<()> {
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    let missing: Vec<String> = names.iter().filter(|k| !tensors.contains_key(&format!("{prefix}{k}"))).map(|k| format!("{prefix}{k}")).collect();
    let shapes: Vec<String> = names
        .iter()
        .filter_map(|k| {
            let t = tensors.get(&format!("{prefix}{k}"))?;
            let v = &vars[*k];
            (t.size() != v.size()).then(|| format!("{prefix}{k}: file {:?} vs model {:?}", t.size(), v.size()))
        })
        .collect();
    if !missing.is_empty() || !shapes.is_empty() {
        return Err(Error::format(source, format!("weights do not match the config: missing {missing:?}; shape mismatch {shapes:?}")));
    }
    tch::no_grad(|| {
        for k in names {
            if let Some(src) = tensors.remove(&format!("{prefix}{k}")) {
                let mut dst = vars[k].shallow_clone();
                dst.f_copy_(&src).ctx(|| format!("{}: copying {prefix}{k}", source.display()))?;
            }
        }
        Ok(())
    })
}

fn build_backbone(spec: &BackboneSpec, tensors: &mut BTreeMap<String, Tensor>, source: &Path, device: Device) -> Result<Frozen> {
    match spec.kind {
        BackboneKind::ColorPatches => {
            // Redrawn from (sigma, seed) exactly as in training; the stored copy (for Python) must agree.
            let c = ColorPatches::new(spec.patch_size, spec.embed_dim, spec.color_sigma, spec.color_seed, spec.color_chroma, device);
            let (proj, phase) = c.tensors();
            for (name, t) in [("proj", proj), ("phase", phase)] {
                let key = format!("{BACKBONE_PREFIX}{name}");
                let stored = tensors.remove(&key).ok_or_else(|| Error::format(source, format!("missing {key}")))?;
                if stored.size() != t.size() || !stored.to_device(device).to_kind(Kind::Float).equal(t) {
                    return Err(Error::format(source, format!("{key} differs from the map drawn from color_sigma/color_seed")));
                }
            }
            Ok(Frozen::Color(c))
        }
        BackboneKind::Dinov2 => {
            if !spec.layerscale {
                return Err(Error::format(source, "backbone.layerscale = false (DINO v1) is not supported by the tch backbone"));
            }
            let mlp_hidden = tensors.get(&format!("{BACKBONE_PREFIX}blocks.0.mlp.fc1.weight")).map_or(4 * spec.embed_dim, |t| t.size()[0]);
            let cfg = super::parts::dinov2_config(spec, mlp_hidden);
            if spec.weights != "embedded" {
                let rel = source.join(&spec.weights);
                let weights = if rel.exists() { rel.display().to_string() } else { spec.weights.clone() };
                // Architecture inferred from the referenced file (it may carry the final norm); the rule is ours.
                let opts = LoadOptions { device, kind: Kind::Float, config: None, interpolation: Some(spec.interpolation) };
                return Ok(Frozen::Dinov2(Box::new(Dinov2::load_with(&weights, &opts)?)));
            }
            let model = Dinov2::from_config_random(cfg, 0, device)?;
            copy_strict(&model.var_store().variables(), tensors, BACKBONE_PREFIX, source)?;
            Ok(Frozen::Dinov2(Box::new(model)))
        }
    }
}
