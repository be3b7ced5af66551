//! Slot-mask pictures: frames with the argmax slot of every pixel overlaid in a fixed colour per slot
//! index. Slot k keeps its index through time (the predictor carries it), so colours are stable
//! over a clip. `<name>.png`: a grid, one row per clip, one column per frame (original | overlay);
//! `<name>.gif`: the same rows animated over time.
use crate::train::data::Clips;
use crate::error::{Error, Result};
use image::{Frame, Rgb, RgbImage, RgbaImage};
use std::path::Path;

/// 16 well-separated colours (Tableau-like); slot k uses PALETTE[k % 16].
const PALETTE: [[u8; 3]; 16] = [
    [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75],
    [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207], [174, 199, 232], [255, 187, 120],
    [152, 223, 138], [255, 152, 150], [197, 176, 213], [196, 156, 148],
];

fn pixel(clips: &Clips, c: usize, t: usize, y: usize, x: usize, mean_std: Option<([f32; 3], [f32; 3])>) -> [f32; 3] {
    let plane = clips.h * clips.w;
    let base = (c * clips.t + t) * 3 * plane + y * clips.w + x;
    let mut rgb = [clips.frames[base], clips.frames[base + plane], clips.frames[base + 2 * plane]];
    if let Some((m, s)) = mean_std {
        for i in 0..3 {
            rgb[i] = rgb[i] * s[i] + m[i];
        }
    }
    rgb
}

/// Renders one clip row at time t: [frame | overlay] for each clip.
fn render_row(clips: &Clips, labels: &[u16], c: usize, t: usize, img: &mut RgbImage, ox: u32, oy: u32) {
    let (h, w) = (clips.h, clips.w);
    let plane = h * w;
    for y in 0..h {
        for x in 0..w {
            let rgb = pixel(clips, c, t, y, x, None);
            let px = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
            let orig = [px(rgb[0]), px(rgb[1]), px(rgb[2])];
            let k = labels[(c * clips.t + t) * plane + y * w + x] as usize;
            let col = PALETTE[k % PALETTE.len()];
            let mix = |a: u8, b: u8| ((a as u16 + b as u16) / 2) as u8;
            img.put_pixel(ox + x as u32, oy + y as u32, Rgb(orig));
            img.put_pixel(ox + (w + x) as u32, oy + y as u32, Rgb([mix(orig[0], col[0]), mix(orig[1], col[1]), mix(orig[2], col[2])]));
        }
    }
}

/// Writes `<dir>/<name>.png` and `<dir>/<name>.gif` for the first `max_clips` clips. `labels` (B·T·H·W).
pub fn write_pictures(dir: &Path, name: &str, clips: &Clips, labels: &[u16], max_clips: usize) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    if labels.len() != clips.b * clips.t * clips.h * clips.w {
        return Err(Error::Other(format!("viz: {} labels for a {}×{}×{}×{} batch", labels.len(), clips.b, clips.t, clips.h, clips.w)));
    }
    let n = clips.b.min(max_clips.max(1));
    let (cw, ch) = (2 * clips.w as u32 + 4, clips.h as u32 + 4);
    let mut grid = RgbImage::from_pixel(cw * clips.t as u32, ch * n as u32, Rgb([255, 255, 255]));
    for c in 0..n {
        for t in 0..clips.t {
            render_row(clips, labels, c, t, &mut grid, cw * t as u32, ch * c as u32);
        }
    }
    let png = dir.join(format!("{name}.png"));
    let tmp = dir.join(format!(".{name}.png.tmp"));
    grid.save_with_format(&tmp, image::ImageFormat::Png).map_err(|e| Error::Other(format!("{}: {e}", png.display())))?;
    std::fs::rename(&tmp, &png).map_err(|e| Error::io(&png, e))?;

    let gif = dir.join(format!("{name}.gif"));
    let tmp = dir.join(format!(".{name}.gif.tmp"));
    let file = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    let mut enc = image::codecs::gif::GifEncoder::new(file);
    enc.set_repeat(image::codecs::gif::Repeat::Infinite).map_err(|e| Error::Other(format!("{}: {e}", gif.display())))?;
    for t in 0..clips.t {
        let mut img = RgbImage::from_pixel(cw, ch * n as u32, Rgb([255, 255, 255]));
        for c in 0..n {
            render_row(clips, labels, c, t, &mut img, 0, ch * c as u32);
        }
        let rgba: RgbaImage = image::DynamicImage::ImageRgb8(img).to_rgba8();
        let frame = Frame::from_parts(rgba, 0, 0, image::Delay::from_numer_denom_ms(400, 1));
        enc.encode_frame(frame).map_err(|e| Error::Other(format!("{}: {e}", gif.display())))?;
    }
    drop(enc);
    std::fs::rename(&tmp, &gif).map_err(|e| Error::io(&gif, e))
}
