//! The library side of `spotlight shards inspect | verify | merge`.

mod inspect;
mod merge;
mod verify;

pub use inspect::{ColumnInfo, DatasetSummary, Inspection, inspect};
pub use merge::{merge_roots, root_manifests};
pub use verify::{VerifyReport, verify};

use crate::error::Result;
use crate::manifest::{MANIFEST_FILE, Manifest};
use crate::storage::Location;

/// A root's manifest: `manifest.json`, or (while an ingest is still running or after a crash) the
/// merge of its `_done` records. The flag says which.
pub fn load_manifest(root: &Location) -> Result<(Manifest, bool)> {
    if root.exists(MANIFEST_FILE)? {
        return Ok((Manifest::read(root, MANIFEST_FILE)?, true));
    }
    Ok((Manifest::from_done_records(root)?, false))
}
