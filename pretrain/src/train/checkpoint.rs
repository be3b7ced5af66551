//! Atomic checkpoints: `RUN_DIR/checkpoints/step-NNNNNNNN/{model,optimizer}.safetensors + state.json`.
//!
//! A checkpoint is written into a hidden temp directory, every file and the directory are fsynced, then
//! the directory is renamed into place and the parent fsynced; `state.json` is written last, so a
//! directory without it is never considered. A killed save therefore leaves only an ignored temp dir and
//! the previous checkpoint stays the newest complete one.
use crate::error::{Error, Result, TorchContext};
use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use tch::Tensor;

pub const MODEL_FILE: &str = "model.safetensors";
pub const OPTIM_FILE: &str = "optimizer.safetensors";
pub const STATE_FILE: &str = "state.json";

pub fn checkpoints_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

fn fsync(path: &Path) -> Result<()> {
    File::open(path).and_then(|f| f.sync_all()).map_err(|e| Error::io(path, e))
}

/// Writes one checkpoint and prunes old ones down to `keep`. Returns its directory.
pub fn save(
    run_dir: &Path,
    step: u64,
    model: &[(String, Tensor)],
    optim: &[(String, Tensor)],
    state: &serde_json::Value,
    keep: usize,
) -> Result<PathBuf> {
    let root = checkpoints_dir(run_dir);
    std::fs::create_dir_all(&root).map_err(|e| Error::io(&root, e))?;
    let name = format!("step-{step:08}");
    let tmp = root.join(format!(".{name}.tmp-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    }
    std::fs::create_dir(&tmp).map_err(|e| Error::io(&tmp, e))?;
    for (file, tensors) in [(MODEL_FILE, model), (OPTIM_FILE, optim)] {
        let path = tmp.join(file);
        let cpu: Vec<(String, Tensor)> = tensors.iter().map(|(n, t)| (n.clone(), t.to_device(tch::Device::Cpu).contiguous())).collect();
        Tensor::write_safetensors(&cpu, &path).ctx(|| format!("writing {}", path.display()))?;
        fsync(&path)?;
    }
    let state_path = tmp.join(STATE_FILE);
    let text = serde_json::to_vec_pretty(state).map_err(|e| Error::ckpt(&state_path, e.to_string()))?;
    std::fs::write(&state_path, text).map_err(|e| Error::io(&state_path, e))?;
    fsync(&state_path)?;
    fsync(&tmp)?;
    let dst = root.join(&name);
    if dst.exists() {
        std::fs::remove_dir_all(&dst).map_err(|e| Error::io(&dst, e))?;
    }
    std::fs::rename(&tmp, &dst).map_err(|e| Error::io(&dst, e))?;
    fsync(&root)?;
    prune(&root, keep)?;
    Ok(dst)
}

/// Complete checkpoints (have `state.json`, not temp), oldest first.
pub fn list(run_dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let root = checkpoints_dir(run_dir);
    let mut out = Vec::new();
    let entries = match std::fs::read_dir(&root) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(Error::io(&root, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(&root, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(step) = name.strip_prefix("step-").and_then(|s| s.parse::<u64>().ok())
            && entry.path().join(STATE_FILE).is_file()
        {
            out.push((step, entry.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// The newest complete checkpoint of a run, if any.
pub fn latest(run_dir: &Path) -> Result<Option<PathBuf>> {
    Ok(list(run_dir)?.pop().map(|(_, p)| p))
}

fn prune(root: &Path, keep: usize) -> Result<()> {
    let run_dir = root.parent().unwrap_or(root);
    let all = list(run_dir)?;
    let n = all.len().saturating_sub(keep);
    for (_, p) in all.into_iter().take(n) {
        std::fs::remove_dir_all(&p).map_err(|e| Error::io(&p, e))?;
    }
    Ok(())
}

/// A loaded checkpoint: tensors by name and the JSON state.
pub struct Loaded {
    pub dir: PathBuf,
    pub model: BTreeMap<String, Tensor>,
    pub optim: BTreeMap<String, Tensor>,
    pub state: serde_json::Value,
}

pub fn load(dir: &Path) -> Result<Loaded> {
    let read = |file: &str| -> Result<BTreeMap<String, Tensor>> {
        let path = dir.join(file);
        if !path.is_file() {
            return Err(Error::ckpt(dir, format!("missing {file}")));
        }
        Ok(Tensor::read_safetensors(&path).ctx(|| format!("reading {}", path.display()))?.into_iter().collect())
    };
    let state_path = dir.join(STATE_FILE);
    let text = std::fs::read(&state_path).map_err(|e| Error::io(&state_path, e))?;
    let state = serde_json::from_slice(&text).map_err(|e| Error::ckpt(&state_path, e.to_string()))?;
    Ok(Loaded { dir: dir.to_path_buf(), model: read(MODEL_FILE)?, optim: read(OPTIM_FILE)?, state })
}

/// Resolves `--checkpoint`: a run directory (newest checkpoint) or one checkpoint directory.
pub fn resolve(path: &Path) -> Result<PathBuf> {
    if path.join(STATE_FILE).is_file() {
        return Ok(path.to_path_buf());
    }
    latest(path)?.ok_or_else(|| Error::ckpt(path, "no complete checkpoint (checkpoints/step-*/state.json) found"))
}
