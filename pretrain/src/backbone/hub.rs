//! Hugging Face hub ids resolved through the standard local cache
//! (`$HF_HUB_CACHE` or `$HF_HOME/hub` or `~/.cache/huggingface/hub`, then
//! `models--<org>--<name>/refs/<rev>` → `snapshots/<commit>/`).
//!
//! Hand-written on purpose: the `hf-hub` crate (1.0) pulls reqwest + hf-xet, far too heavy for a 2-core CI
//! that never reaches the hub anyway. Spotlight reads the cache that `hf download` / `huggingface_hub`
//! fill; it never downloads, and a missing model is an error that says how to fetch it.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A parsed hub spec: `org/name` or `org/name@revision` (branch, tag or 40-hex commit).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HubId {
    pub repo: String,
    pub revision: String,
}

impl HubId {
    /// `None` when `spec` cannot be a hub id (absolute/relative paths, file names, more than one `/`).
    pub fn parse(spec: &str) -> Option<Self> {
        let (repo, revision) = match spec.split_once('@') {
            Some((r, rev)) if !rev.is_empty() => (r, rev),
            Some(_) => return None,
            None => (spec, "main"),
        };
        let (org, name) = repo.split_once('/')?;
        let ok = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) && !s.starts_with('.');
        if !ok(org) || !ok(name) {
            return None;
        }
        Some(Self { repo: repo.to_string(), revision: revision.to_string() })
    }
}

/// The hub cache directory, honouring `HF_HUB_CACHE`, `HF_HOME` and `XDG_CACHE_HOME` like `huggingface_hub`.
pub fn cache_dir() -> PathBuf {
    let var = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from);
    if let Some(p) = var("HF_HUB_CACHE").or_else(|| var("HUGGINGFACE_HUB_CACHE")) {
        return p;
    }
    if let Some(home) = var("HF_HOME") {
        return home.join("hub");
    }
    let xdg = var("XDG_CACHE_HOME").or_else(|| var("HOME").map(|h| h.join(".cache"))).unwrap_or_else(|| PathBuf::from(".cache"));
    xdg.join("huggingface").join("hub")
}

fn offline() -> bool {
    ["HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE"]
        .iter()
        .any(|k| std::env::var(k).is_ok_and(|v| matches!(v.to_ascii_lowercase().as_str(), "1" | "true" | "yes" | "on")))
}

/// The snapshot directory of `id` in the cache at `cache` (see [`cache_dir`]).
pub fn resolve_in(cache: &Path, id: &HubId) -> Result<PathBuf> {
    let repo_dir = cache.join(format!("models--{}", id.repo.replace('/', "--")));
    let is_commit = id.revision.len() == 40 && id.revision.chars().all(|c| c.is_ascii_hexdigit());
    let commit = if is_commit {
        Some(id.revision.clone())
    } else {
        std::fs::read_to_string(repo_dir.join("refs").join(&id.revision)).ok().map(|s| s.trim().to_string())
    };
    if let Some(commit) = commit {
        let snap = repo_dir.join("snapshots").join(&commit);
        if snap.is_dir() {
            return Ok(snap);
        }
    }
    let mode = if offline() { "HF_HUB_OFFLINE is set and it" } else { "it" };
    Err(Error::Hub(format!(
        "hub model `{}` (revision `{}`): {mode} is not in the local Hugging Face cache {} (looked for {}); \
         spotlight reads the cache but never downloads. Fetch it with `hf download {} --revision {}` \
         (or `python -c \"from huggingface_hub import snapshot_download; snapshot_download('{}')\"`) using the same \
         HF_HOME / HF_HUB_CACHE, or pass the path of a checkpoint file instead",
        id.repo,
        id.revision,
        cache.display(),
        repo_dir.join("refs").join(&id.revision).display(),
        id.repo,
        id.revision,
        id.repo
    )))
}

/// [`resolve_in`] on the environment's cache.
pub fn resolve(id: &HubId) -> Result<PathBuf> {
    resolve_in(&cache_dir(), id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_hub_ids_but_not_paths() {
        assert_eq!(HubId::parse("facebook/dinov2-base"), Some(HubId { repo: "facebook/dinov2-base".into(), revision: "main".into() }));
        assert_eq!(HubId::parse("facebook/dinov2-small@v1.0").map(|h| h.revision), Some("v1.0".into()));
        for p in ["/abs/path.pth", "./w.safetensors", "a/b/c", "w.pth", "../x/y", "facebook/"] {
            assert_eq!(HubId::parse(p), None, "{p}");
        }
    }

    #[test]
    fn missing_model_error_says_how_to_get_it() {
        let dir = tempfile::tempdir().unwrap();
        let err = resolve_in(dir.path(), &HubId::parse("facebook/dinov2-base").unwrap()).unwrap_err().to_string();
        assert!(err.contains("hf download facebook/dinov2-base") && err.contains("not in the local Hugging Face cache"), "{err}");
    }
}
