//! Weight files → named CPU tensors: safetensors (official/timm/HF, also sharded HF repos) and torch
//! zip pickles (`torch.save(state_dict)`, the official hub `.pth`). A spec is a file, a directory laid
//! out like `save_pretrained`, or a hub id found in the local HF cache.

use super::config::HfConfig;
use crate::error::{Error, Result};
use super::hub::{self, HubId};
use std::path::{Path, PathBuf};
use tch::Tensor;

/// Where a backbone's weights (and optional HF `config.json`) live.
#[derive(Debug, Clone)]
pub struct WeightFiles {
    /// Weight files, read in order (several for a sharded HF repo).
    pub files: Vec<PathBuf>,
    /// HF `config.json` next to the weights, when there is one.
    pub config: Option<PathBuf>,
}

/// HF file names tried in a directory, best first.
const DIR_FILES: &[&str] = &["model.safetensors", "pytorch_model.bin"];

/// Resolves a spec: an existing file, a directory, or a hub id (`org/name[@rev]`) in the HF cache.
pub fn resolve(spec: &str) -> Result<WeightFiles> {
    let path = Path::new(spec);
    if path.is_file() {
        let config = path.parent().map(|p| p.join("config.json")).filter(|c| c.is_file());
        return Ok(WeightFiles { files: vec![path.to_path_buf()], config });
    }
    if path.is_dir() {
        return from_dir(path);
    }
    match HubId::parse(spec) {
        Some(id) => from_dir(&hub::resolve(&id)?),
        None => Err(Error::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or directory (and not a hub id `org/name`)"))),
    }
}

fn from_dir(dir: &Path) -> Result<WeightFiles> {
    let config = Some(dir.join("config.json")).filter(|c| c.is_file());
    let index = dir.join("model.safetensors.index.json");
    if index.is_file() {
        let text = std::fs::read_to_string(&index).map_err(|e| Error::io(&index, e))?;
        #[derive(serde::Deserialize)]
        struct Index {
            weight_map: std::collections::BTreeMap<String, String>,
        }
        let idx: Index = serde_json::from_str(&text).map_err(|e| Error::format(&index, e.to_string()))?;
        let mut files: Vec<PathBuf> = idx.weight_map.into_values().map(|f| dir.join(f)).collect();
        files.sort();
        files.dedup();
        return Ok(WeightFiles { files, config });
    }
    match DIR_FILES.iter().map(|f| dir.join(f)).find(|p| p.is_file()) {
        Some(f) => Ok(WeightFiles { files: vec![f], config }),
        None => Err(Error::format(dir, format!("directory holds none of {DIR_FILES:?} or model.safetensors.index.json"))),
    }
}

pub fn read_hf_config(path: &Path) -> Result<HfConfig> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::format(path, format!("config.json: {e}")))
}

/// Reads every tensor of one file onto the CPU, in its stored dtype.
pub fn read_tensors(path: &Path) -> Result<Vec<(String, Tensor)>> {
    let mut head = [0u8; 9];
    {
        use std::io::Read;
        let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let n = f.read(&mut head).map_err(|e| Error::io(path, e))?;
        if n < head.len() {
            return Err(Error::format(path, format!("only {n} bytes: not a weight file")));
        }
    }
    // safetensors first: its 8-byte little-endian header length may well start with 0x80 (any length ≡ 128 mod 256).
    if head[8] == b'{' {
        read_safetensors(path)
    } else if head.starts_with(b"PK\x03\x04") {
        read_torch_zip(path)
    } else if head[0] == 0x80 {
        Err(Error::format(
            path,
            "legacy (pre-1.6, non-zip) torch pickle; convert once with \
             `python -c \"import torch,sys; torch.save(torch.load(sys.argv[1], map_location='cpu'), sys.argv[2])\" IN OUT.pth` \
             (recent torch writes the zip format) or save it as safetensors",
        ))
    } else {
        Err(Error::format(path, format!("neither safetensors nor a torch zip archive (first bytes {head:02x?})")))
    }
}

/// `torch.save(state_dict)` zip archives, read by libtorch itself (`torch::jit::_load_parameters`
/// behind tch's `loadz_multi`), so every storage layout torch writes is handled by torch.
fn read_torch_zip(path: &Path) -> Result<Vec<(String, Tensor)>> {
    Tensor::loadz_multi(path).map_err(|e| {
        // libtorch appends a C++ stack trace; its first line is the reason.
        let e = e.to_string();
        let e = e.lines().next().unwrap_or_default();
        Error::format(
            path,
            format!(
                "libtorch could not read this torch zip archive as a flat {{name: tensor}} dict ({e}); \
                 nested checkpoints (e.g. Lightning `.ckpt` with `state_dict`) need a one-time conversion: \
                 `python -c \"import torch,sys; from safetensors.torch import save_file; c=torch.load(sys.argv[1], map_location='cpu'); \
                 save_file({{k: v.contiguous() for k, v in c.get('state_dict', c).items()}}, sys.argv[2])\" IN OUT.safetensors`"
            ),
        )
    })
}

fn read_safetensors(path: &Path) -> Result<Vec<(String, Tensor)>> {
    Ok(super::st_io::read(path)?.tensors.into_iter().collect())
}
