//! Inputs and outputs of `spotlight encode`: image files, shard episodes, the slot-noise draw, the output
//! safetensors and PNG/GIF overlays.
use super::encoder::Encoded;
use crate::error::{Error, Result, TorchContext};
use crate::backbone::preprocess::{Crop, decode_rgb8, resize_crop, rgb8_to_tensor};
use crate::backbone::st_io;
use crate::train::data::Clips;
use rand::SeedableRng;
use spotlight_shards::{Location, Manifest, ShardReader};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tch::{Kind, Tensor};

/// Brings one RGB image `[1, 3, h, w]` in [0, 1] to `[1, 3, H, W]`. Square targets: short side → H
/// (bicubic, antialiased, clamped) and a central crop, videosaur's evaluation transform; other targets:
/// the same resize to exactly H × W. `spotlight_encoder` (Python) applies the identical rule.
pub fn fit(x: &Tensor, resolution: [i64; 2]) -> Result<Tensor> {
    let s = x.size();
    let [h, w] = resolution;
    if s[2] == h && s[3] == w {
        return Ok(x.shallow_clone());
    }
    if h == w {
        return resize_crop(x, h, Crop::Center);
    }
    Ok(x.f_internal_upsample_bicubic2d_aa([h, w], false, None, None).ctx(|| format!("resizing {s:?} to {h}×{w}"))?.clamp(0.0, 1.0))
}

/// Decodes one JPEG/PNG (bytes from `name`) → `[3, H, W]` in [0, 1] at `resolution`.
pub fn decode_frame(bytes: &[u8], name: &str, resolution: [i64; 2]) -> Result<Tensor> {
    let (px, h, w) = decode_rgb8(bytes).map_err(|e| Error::Input(format!("{name}: {e}")))?;
    Ok(fit(&rgb8_to_tensor(&px, h, w)?, resolution)?.squeeze_dim(0))
}

/// Image files → `[N, 3, H, W]`.
pub fn load_images(paths: &[PathBuf], resolution: [i64; 2]) -> Result<Tensor> {
    if paths.is_empty() {
        return Err(Error::Input("no image files given".into()));
    }
    let frames = paths
        .iter()
        .map(|p| {
            let bytes = std::fs::read(p).map_err(|e| Error::io(p, e))?;
            decode_frame(&bytes, &p.display().to_string(), resolution)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Tensor::stack(&frames, 0))
}

/// Clips from a shard root: the first `clip_len` frames of `camera` (default: the first camera) of up to
/// `max_clips` episodes, in manifest order. Returns `[N, T, 3, H, W]` and one "dataset/episode" label per clip.
pub fn load_shard_clips(root: &str, camera: Option<&str>, clip_len: usize, max_clips: usize, resolution: [i64; 2]) -> Result<(Tensor, Vec<String>)> {
    let loc = Location::parse(root).map_err(|e| Error::Input(format!("{root}: {e}")))?;
    let manifest = Manifest::read(&loc, "manifest.json").map_err(|e| Error::Input(format!("{root}: {e}")))?;
    let (mut clips, mut labels) = (Vec::new(), Vec::new());
    'shards: for (dataset, shard) in manifest.shards() {
        let reader = ShardReader::open(&loc, &shard.path).map_err(|e| Error::Input(e.to_string()))?;
        // One episode at a time (only those long enough are read), so memory stays bounded by one episode.
        for k in 0..shard.episode_frames.len() {
            if clips.len() >= max_clips {
                break 'shards;
            }
            let Some(rows) = shard.episode_rows(k).filter(|r| r.len() >= clip_len) else { continue };
            let episodes = reader.read_episodes(rows).map_err(|e| Error::Input(e.to_string()))?;
            let Some(episode) = episodes.first() else { continue };
            let cam = match camera {
                Some(name) => episode.cameras.iter().find(|c| c.name == name),
                None => episode.cameras.first(),
            };
            let Some(cam) = cam else {
                return Err(Error::Input(format!("{}: episode {} has no camera {:?}", shard.path, episode.episode_index, camera.unwrap_or("(any)"))));
            };
            let name = format!("{dataset}/{}", episode.episode_index);
            let frames = cam.frames.iter().take(clip_len).enumerate().map(|(i, b)| decode_frame(b, &format!("{name} frame {i}"), resolution)).collect::<Result<Vec<_>>>()?;
            clips.push(Tensor::stack(&frames, 0));
            labels.push(name);
        }
    }
    if clips.is_empty() {
        return Err(Error::Input(format!("{root}: no episode with at least {clip_len} frames")));
    }
    Ok((Tensor::stack(&clips, 0), labels))
}

/// Standard-normal initial-slot noise (B, K, D) from a seeded PCG stream (the trainer's generator), so the
/// same seed gives the same slots on every machine; it is written to the output for reuse.
pub fn slot_noise(seed: u64, b: i64, k: i64, d: i64) -> Tensor {
    let mut rng = crate::train::rng::Pcg::seed_from_u64(seed);
    crate::train::rng::normal_tensor(&mut rng, &[b, k, d])
}

/// The output file: `slots`, `masks`, `sa_masks`, `init_noise`, and JSON `metadata` in the header.
pub fn write_encoded(path: &Path, enc: &Encoded, noise: &Tensor, metadata: &serde_json::Value) -> Result<()> {
    let tensors: Vec<(&str, &Tensor)> = vec![("slots", &enc.slots), ("masks", &enc.masks), ("sa_masks", &enc.sa_masks), ("init_noise", noise)];
    let meta = HashMap::from([("format".to_string(), "spotlight-encode/1".to_string()), ("metadata".to_string(), metadata.to_string())]);
    st_io::write(path, &tensors, meta)
}

/// `<dir>/encode.png` (+ `.gif`): every clip's frames with the argmax decoder slot overlaid.
pub fn write_overlays(dir: &Path, frames: &Tensor, enc: &Encoded) -> Result<()> {
    let s = frames.size();
    let (b, t, h, w) = (s[0], s[1], s[3], s[4]);
    let m = enc.masks.size();
    let grid = (m[3], m[4]);
    let labels = crate::train::eval::masks_to_labels(&enc.masks.flatten(3, 4), grid, (h, w));
    let data = Vec::<f32>::try_from(frames.to_kind(Kind::Float).contiguous().flatten(0, -1)).ctx(|| "frames to host".into())?;
    let clips = Clips { b: b as usize, t: t as usize, h: h as usize, w: w as usize, frames: data, masks: None, refs: Vec::new() };
    crate::viz::write_pictures(dir, "encode", &clips, &labels, b as usize)
}
