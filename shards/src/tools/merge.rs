//! `spotlight shards merge`: combine job-array worker manifests (one root) or whole roots into one
//! `manifest.json`.

use crate::error::Result;
use crate::manifest::{MANIFEST_FILE, Manifest};
use crate::storage::Location;

/// Everything a root knows about its shards: `manifest.json`, `manifest.worker-*.json`, and the `_done`
/// records (which also cover workers that crashed before writing their manifest), merged.
pub fn root_manifests(root: &Location) -> Result<Manifest> {
    let mut parts = Vec::new();
    // Object stores without listing (plain HTTP) fall back to `manifest.json` alone.
    match root.list("") {
        Ok(objects) => {
            for o in objects {
                let top_manifest = !o.path.contains('/') && o.path.starts_with("manifest") && o.path.ends_with(".json");
                if top_manifest {
                    parts.push((root.url_of(&o.path), Manifest::read(root, &o.path)?));
                }
            }
            parts.push((format!("{} (_done records)", root.url()), Manifest::from_done_records(root)?));
        }
        Err(_) => parts.push((root.url_of(MANIFEST_FILE), Manifest::read(root, MANIFEST_FILE)?)),
    }
    Manifest::merge(parts)
}

/// Merges `inputs` into `out/manifest.json` and returns the result. Shard paths stay relative when
/// their file lies under `out`, and become absolute URLs otherwise.
pub fn merge_roots(inputs: &[Location], out: &Location) -> Result<Manifest> {
    let mut parts = Vec::new();
    for root in inputs {
        let mut m = root_manifests(root)?;
        m.make_absolute(root);
        m.make_relative_to(out);
        parts.push((root.url().to_string(), m));
    }
    let merged = Manifest::merge(parts)?;
    merged.write(out, MANIFEST_FILE)?;
    Ok(merged)
}
