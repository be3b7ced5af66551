//! Cross-module tests: Episode → writer → reader → Episode, atomicity, row groups, verify.

mod http;
mod roundtrip;
mod verify;

use bytes::Bytes;

use crate::episode::{Camera, Episode, Feature, Scope, Values};
use crate::image::{Pixels, encode_jpeg, encode_png};
use crate::manifest::SourceInfo;
use crate::writer::ShardInfo;

/// A small JPEG whose content depends on (episode, frame), so frames differ byte-wise.
pub(crate) fn frame(w: u32, h: u32, ep: u64, t: usize) -> Bytes {
    let data = (0..w * h).flat_map(|i| [((i + t as u32 * 7) % 255) as u8, (ep * 40 % 255) as u8, (i / w * 9 % 255) as u8]).collect();
    Bytes::from(encode_jpeg(&Pixels { width: w, height: h, channels: 3, data }, 85).unwrap())
}

pub(crate) fn mask(w: u32, h: u32, t: usize) -> Bytes {
    let data = (0..w * h).map(|i| ((i as usize + t) % 4) as u8).collect();
    Bytes::from(encode_png(&Pixels { width: w, height: h, channels: 1, data }).unwrap())
}

/// An episode with every kind of value: both cameras, a mask, step and episode features of every
/// `Values` kind, scalar and shaped.
pub(crate) fn episode(dataset: &str, index: u64, t: usize) -> Episode {
    let f = |x: usize| x as f32 * 0.25 - 1.0 + index as f32;
    Episode {
        dataset: dataset.into(),
        episode_index: index,
        fps: 5.0,
        task: (0..t).map(|i| if i == 0 { format!("pick up the block {index}") } else { "pick up the block".into() }).collect(),
        action: (0..t * 7).map(f).collect(),
        state: (0..t * 7).map(|x| -f(x)).collect(),
        state_dim: 7,
        cameras: vec![
            Camera { name: "image_0".into(), frames: (0..t).map(|i| frame(32, 24, index, i)).collect() },
            Camera { name: "image_1".into(), frames: (0..t).map(|i| frame(16, 16, index + 100, i)).collect() },
        ],
        masks: vec![Camera { name: "image_0".into(), frames: (0..t).map(|i| mask(32, 24, i)).collect() }],
        extra: vec![
            Feature { name: "observation.joint_position".into(), shape: vec![2, 3], scope: Scope::Step, values: Values::F32((0..t * 6).map(f).collect()) },
            Feature { name: "reward".into(), shape: vec![], scope: Scope::Step, values: Values::F32((0..t).map(f).collect()) },
            Feature { name: "is_first".into(), shape: vec![], scope: Scope::Step, values: Values::Bool((0..t).map(|i| i == 0).collect()) },
            Feature { name: "observation.counts".into(), shape: vec![2], scope: Scope::Step, values: Values::I64((0..t as i64 * 2).collect()) },
            Feature { name: "language_instruction_2".into(), shape: vec![], scope: Scope::Step, values: Values::Str((0..t).map(|i| format!("step {i} ü")).collect()) },
            Feature { name: "observation.depth".into(), shape: vec![], scope: Scope::Step, values: Values::Bytes((0..t).map(|i| Bytes::from(vec![i as u8, 0, 255])).collect()) },
            Feature { name: "episode_metadata.file_path".into(), shape: vec![], scope: Scope::Episode, values: Values::Str(vec![format!("/data/ep{index}.npy")]) },
            Feature { name: "episode_metadata.has_image_1".into(), shape: vec![], scope: Scope::Episode, values: Values::Bool(vec![true]) },
            Feature { name: "episode_metadata.calib".into(), shape: vec![3], scope: Scope::Episode, values: Values::F32(vec![1.0, 2.0, f(3)]) },
            Feature { name: "episode_metadata.id".into(), shape: vec![], scope: Scope::Episode, values: Values::I64(vec![index as i64 * 1000]) },
            Feature { name: "episode_metadata.blob".into(), shape: vec![2], scope: Scope::Episode, values: Values::Bytes(vec![Bytes::from_static(b"\x00\xff"), Bytes::from_static(b"x")]) },
            Feature { name: "action.original".into(), shape: vec![7], scope: Scope::Step, values: Values::F32((0..t * 7).map(|x| f(x) * 2.0).collect()) },
        ],
    }
}

pub(crate) fn info(dataset: &str) -> ShardInfo {
    ShardInfo {
        dataset: dataset.into(),
        split: "train".into(),
        adapter: "bridge".into(),
        fps: 5.0,
        source: SourceInfo { url: "file:///src/bridge_dataset/1.0.0".into(), name: dataset.into(), version: "1.0.0".into() },
        source_file: format!("{dataset}-train.tfrecord-00000-of-00001"),
        weight: 1.0,
    }
}
