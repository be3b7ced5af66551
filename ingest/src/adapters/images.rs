//! The `images` source: a plain folder of JPEG/PNG files (e.g. COCO train2017) → one single-frame
//! episode per image, camera `image`, zero action, 0-D state, the file name kept as an extra column.

use bytes::Bytes;
use spotlight_shards::{Camera, Episode, Feature, ImageFormat, Scope, Values};

use crate::error::{decode_bail, DecodeError};

/// Camera name of image-folder episodes.
pub const CAMERA: &str = "image";
/// File extensions picked up from the folder (case-insensitive); anything else is ignored.
pub const EXTENSIONS: [&str; 3] = ["jpg", "jpeg", "png"];

/// Whether `path` looks like an image by its extension.
pub fn is_image_path(path: &str) -> bool {
    path.rsplit_once('.').is_some_and(|(_, ext)| EXTENSIONS.iter().any(|e| e.eq_ignore_ascii_case(ext)))
}

/// One image file → one episode of one frame.
pub fn image_episode(dataset: &str, episode_index: u64, file_name: &str, bytes: Bytes) -> Result<Episode, DecodeError> {
    if ImageFormat::sniff(&bytes).is_none() {
        decode_bail!("not a JPEG or PNG ({} bytes)", bytes.len());
    }
    Ok(Episode {
        dataset: dataset.to_string(),
        episode_index,
        fps: super::AdapterKind::Images.fps(),
        task: vec![String::new()],
        action: vec![0.0; 7],
        state: Vec::new(),
        state_dim: 0,
        cameras: vec![Camera { name: CAMERA.into(), frames: vec![bytes] }],
        masks: Vec::new(),
        extra: vec![Feature { name: "file_name".into(), shape: Vec::new(), scope: Scope::Episode, values: Values::Str(vec![file_name.to_string()]) }],
    })
}
