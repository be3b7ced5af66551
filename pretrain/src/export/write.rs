//! `spotlight export`: a run's newest checkpoint → an export directory, written atomically.
use super::encoder::Encoder;
use super::format::*;
use super::parts::{Parts, sha256_file};
use super::{Error, Result};
use crate::backbone::st_io;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use tch::Device;

#[derive(Debug, Clone, serde::Serialize)]
pub struct ExportSummary {
    pub dir: PathBuf,
    pub tensors: usize,
    pub bytes: u64,
    pub sha256: String,
    pub steps: serde_json::Value,
}

impl Parts {
    /// Same tensors (shared storage), same spec.
    pub fn shallow_clone(&self) -> Self {
        Self {
            spec: self.spec.clone(),
            tensors: self.tensors.iter().map(|(k, v)| (k.clone(), v.shallow_clone())).collect(),
            training: self.training.clone(),
            source: self.source.clone(),
        }
    }
}

/// Exports the newest checkpoint of `run` (run or checkpoint directory) to `out`.
pub fn export_run(run: &Path, out: &Path, overwrite: bool) -> Result<ExportSummary> {
    let parts = Parts::from_run(run)?;
    // Build the encoder once: every tensor must find its module before anything is written.
    Encoder::build(parts.shallow_clone(), Device::Cpu)?;
    write_export(&parts, out, overwrite)
}

/// Writes `encoder.safetensors`, `config.json` (with checksums) and `README.md` into a temp directory next
/// to `out`, then renames it into place: a visible export is always complete.
pub fn write_export(parts: &Parts, out: &Path, overwrite: bool) -> Result<ExportSummary> {
    if out.exists() && !overwrite {
        return Err(Error::Input(format!("{}: already exists (pass --overwrite to replace it)", out.display())));
    }
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).ok_or_else(|| Error::Input(format!("{}: not a directory name", out.display())))?;
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    }
    std::fs::create_dir(&tmp).map_err(|e| Error::io(&tmp, e))?;
    let result = write_into(parts, &tmp).and_then(|summary| {
        if out.exists() {
            std::fs::remove_dir_all(out).map_err(|e| Error::io(out, e))?;
        }
        std::fs::rename(&tmp, out).map_err(|e| Error::io(out, e))?;
        Ok(ExportSummary { dir: out.to_path_buf(), ..summary })
    });
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

fn write_into(parts: &Parts, dir: &Path) -> Result<ExportSummary> {
    let weights = dir.join(WEIGHTS_FILE);
    let named: Vec<(&str, &tch::Tensor)> = parts.tensors.iter().map(|(k, v)| (k.as_str(), v)).collect();
    let meta = HashMap::from([("format".to_string(), FORMAT.to_string()), ("format_version".to_string(), FORMAT_VERSION.to_string())]);
    st_io::write(&weights, &named, meta)?;
    let bytes = std::fs::metadata(&weights).map_err(|e| Error::io(&weights, e))?.len();
    let sha256 = sha256_file(&weights)?;
    let doc = ExportDoc {
        format: FORMAT.into(),
        format_version: FORMAT_VERSION,
        model: parts.spec.clone(),
        files: BTreeMap::from([(WEIGHTS_FILE.to_string(), FileInfo { sha256: sha256.clone(), bytes })]),
        training: parts.training.clone(),
    };
    let config = dir.join(CONFIG_FILE);
    let mut text = serde_json::to_string_pretty(&doc).map_err(|e| Error::format(&config, e.to_string()))?;
    text.push('\n');
    st_io::write_atomic(&config, text.as_bytes())?;
    st_io::write_atomic(&dir.join(CARD_FILE), model_card(&doc).as_bytes())?;
    Ok(ExportSummary { dir: dir.to_path_buf(), tensors: parts.tensors.len(), bytes, sha256, steps: parts.training["steps"].clone() })
}

fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).map(|s| s.trim_matches('"').to_string()).unwrap_or_default()
}

/// `README.md`: what the encoder is, what it was trained on, how well it did, how to load it.
pub fn model_card(doc: &ExportDoc) -> String {
    let m = &doc.model;
    let t = &doc.training;
    let field = |k: &str| t.get(k).map(|v| v.as_str().map(str::to_string).unwrap_or_else(|| v.to_string())).unwrap_or_else(|| "unknown".into());
    let kind = if m.predictor.is_some() { "with a temporal predictor (VideoSAUR-style)" } else { "(DINOSAUR-style image model)" };
    let backbone = match m.backbone.kind {
        BackboneKind::Dinov2 => format!("DINOv2 D={}, {} blocks, patch {}, pos-embed interpolation `{:?}`", m.backbone.embed_dim, m.backbone.depth, m.backbone.patch_size, m.backbone.interpolation),
        BackboneKind::ColorPatches => format!("color_patches (CPU stand-in), {} channels, patch {}", m.backbone.embed_dim, m.backbone.patch_size),
    };
    let mut s = format!(
        "# {name}\n\nFrozen backbone → slot attention {kind}; K = {k} slots of dim {d} (K can be changed at call time).\n\n\
         | | |\n|---|---|\n| input | {h}×{w} RGB, mean {mean:?}, std {std:?} |\n| backbone | {backbone} |\n\
         | slot attention | {i0} iterations on frame 0, {i1} after |\n| decoder | {dec} |\n| numerics | `{num}` |\n\
         | training data | {mix} |\n| training steps | {steps} |\n",
        name = field("name"),
        k = m.slots.num_slots,
        d = m.slots.dim,
        h = m.input.resolution[0],
        w = m.input.resolution[1],
        mean = m.input.mean,
        std = m.input.std,
        i0 = m.corrector.iters_first,
        i1 = m.corrector.iters,
        dec = m.decoder.as_ref().map_or("not exported".into(), |d| json(&d.kind)),
        num = json(&m.numerics),
        mix = field("mixture"),
        steps = field("steps"),
    );
    if let Some(metrics) = t.get("metrics").and_then(|v| v.as_object()) {
        for (k, v) in metrics {
            let v = match v.as_f64() {
                Some(x) if !v.is_i64() && !v.is_u64() => format!("{x:.5}"),
                _ => v.to_string(),
            };
            s.push_str(&format!("| {k} | {v} |\n"));
        }
    }
    s.push_str("\n```python\nimport spotlight_encoder\nslots, masks = spotlight_encoder.load(\"<this dir>\").encode(frames)  # (B,T,K,D), (B,T,K,h,w)\n```\n");
    s
}
