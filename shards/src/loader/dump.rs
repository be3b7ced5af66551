//! Pictures of what the trainer sees (`spotlight clips dump`): one PNG strip per clip (T frames side by side,
//! and a second row with the ground-truth masks overlaid when the batch has masks), optionally an animated GIF.

use std::path::{Path, PathBuf};

use super::batch::Batch;
use super::error::{LoaderError, Result};
use crate::image::{Pixels, encode_png};

/// Distinct colours for instance ids 1.. (id 0 = background stays unpainted).
const PALETTE: [[u8; 3]; 8] =
    [[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240], [240, 50, 230]];

/// Frame `t` of clip `i` as interleaved RGB, masks blended in at 50 % when `overlay`.
pub fn frame_rgb(batch: &Batch, i: usize, t: usize, overlay: bool) -> Result<Vec<u8>> {
    let frames = batch.frames_u8.as_ref().ok_or_else(|| LoaderError::Config("dump needs u8 frames (output = u8 or both)".into()))?;
    let plane = batch.plane();
    let at = (i * batch.t + t) * 3 * plane;
    let mask = match (&batch.masks, overlay) {
        (Some(m), true) => Some(&m[(i * batch.t + t) * plane..][..plane]),
        _ => None,
    };
    let mut rgb = vec![0u8; 3 * plane];
    for p in 0..plane {
        for c in 0..3 {
            let v = frames[at + c * plane + p];
            rgb[3 * p + c] = match mask.map(|m| m[p]) {
                Some(id) if id > 0 => ((v as u16 + PALETTE[(id as usize - 1) % PALETTE.len()][c] as u16) / 2) as u8,
                _ => v,
            };
        }
    }
    Ok(rgb)
}

/// Clip `i` as one image: T frames in a row; with masks, the overlaid frames in a second row.
pub fn strip(batch: &Batch, i: usize) -> Result<Pixels> {
    let rows: Vec<bool> = if batch.masks.is_some() { vec![false, true] } else { vec![false] };
    let (w, h) = (batch.w, batch.h);
    let width = w * batch.t;
    let mut data = vec![0u8; width * h * rows.len() * 3];
    for (r, &overlay) in rows.iter().enumerate() {
        for t in 0..batch.t {
            let rgb = frame_rgb(batch, i, t, overlay)?;
            for y in 0..h {
                let dst = ((r * h + y) * width + t * w) * 3;
                data[dst..dst + 3 * w].copy_from_slice(&rgb[y * w * 3..(y + 1) * w * 3]);
            }
        }
    }
    Ok(Pixels { width: width as u32, height: (h * rows.len()) as u32, channels: 3, data })
}

/// Writes `clip-<id>.png` (and `clip-<id>.gif` when `gif`) for every clip of the batch into `dir`
/// (temp name + rename, so a visible file is complete). Returns the paths written.
pub fn write_batch(batch: &Batch, dir: &Path, gif: bool) -> Result<Vec<PathBuf>> {
    let io = |p: &Path, e: std::io::Error| LoaderError::Shards(crate::Error::Io { path: p.display().to_string(), source: e });
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    let mut out = Vec::new();
    for (i, m) in batch.meta.iter().enumerate() {
        let png = encode_png(&strip(batch, i)?)?;
        out.push(write_atomic(&dir.join(format!("clip-{:06}.png", m.clip_id)), &png).map_err(|(p, e)| io(&p, e))?);
        if gif {
            let bytes = gif_bytes(batch, i)?;
            out.push(write_atomic(&dir.join(format!("clip-{:06}.gif", m.clip_id)), &bytes).map_err(|(p, e)| io(&p, e))?);
        }
    }
    Ok(out)
}

/// Animated GIF of clip `i` (masks overlaid when present), 5 frames per second.
fn gif_bytes(batch: &Batch, i: usize) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    {
        let mut enc = image::codecs::gif::GifEncoder::new_with_speed(&mut bytes, 10);
        enc.set_repeat(image::codecs::gif::Repeat::Infinite).map_err(gif_err)?;
        for t in 0..batch.t {
            let rgb = frame_rgb(batch, i, t, true)?;
            let rgba: Vec<u8> = rgb.chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 255]).collect();
            let buf = image::RgbaImage::from_raw(batch.w as u32, batch.h as u32, rgba)
                .ok_or_else(|| LoaderError::Config("GIF frame size mismatch".into()))?;
            let delay = image::Delay::from_numer_denom_ms(200, 1);
            enc.encode_frame(image::Frame::from_parts(buf, 0, 0, delay)).map_err(gif_err)?;
        }
    }
    Ok(bytes)
}

fn gif_err(e: image::ImageError) -> LoaderError {
    LoaderError::Shards(crate::Error::Image { reason: format!("GIF encode: {e}") })
}

fn write_atomic(path: &Path, bytes: &[u8]) -> std::result::Result<PathBuf, (PathBuf, std::io::Error)> {
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    std::fs::write(&tmp, bytes).and_then(|_| std::fs::rename(&tmp, path)).map_err(|e| (path.to_path_buf(), e))?;
    Ok(path.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strip_lays_frames_out_and_overlays_masks() {
        // 1 clip, 2 frames of 2 × 1: frame 0 all 10, frame 1 all 200; mask id 1 on the right pixel of frame 1.
        let batch = Batch {
            b: 1, t: 2, h: 1, w: 2,
            frames_u8: Some([vec![10u8; 6], vec![200u8; 6]].concat()),
            frames_f32: None,
            masks: Some(vec![0, 0, 0, 1]),
            meta: vec![],
        };
        let s = strip(&batch, 0).unwrap();
        assert_eq!((s.width, s.height), (4, 2));
        assert_eq!(&s.data[..12], &[10, 10, 10, 10, 10, 10, 200, 200, 200, 200, 200, 200]);
        // Second row: the overlaid pixel is (200 + palette[0]) / 2.
        assert_eq!(&s.data[21..24], &[215, 112, 137]);
        assert_eq!(&s.data[18..21], &[200, 200, 200]);
    }
}
