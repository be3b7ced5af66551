//! Per-frame preprocessing (after `crate::image` decodes): short-side resize + crop (one fused resize over the crop box) → optional
//! horizontal flip → planar [3, H, W] u8 / f32 (ImageNet mean/std). Masks use the same geometry with nearest
//! neighbour. The geometry is exactly "resize the whole frame so its short side is S, then crop R × R at the
//! offset": fast_image_resize's crop box keeps the filter support outside the box (like PIL's `resize(box=)`).

use std::cell::RefCell;

use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer, images::{Image, ImageRef}};

use super::config::ResizeFilter;
use crate::image::Pixels;

/// ImageNet statistics on [0, 1] RGB (model-spec §1.5).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Where the R × R output window lies, in the resized frame and in source pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropBox {
    /// Size of the whole frame after the short-side resize.
    pub resized: (u32, u32),
    /// Offset (left, top) of the window in the resized frame.
    pub offset: (u32, u32),
    /// The window in source pixel coordinates: left, top, width, height.
    pub src: (f64, f64, f64, f64),
}

impl CropBox {
    /// Frame `w × h` resized so its short side is `short` (long side rounded), window `res` placed at
    /// `floor(frac · (free + 1))` of the `free` pixels to spare: uniform over all offsets for frac ∈ [0, 1),
    /// the centre (`free / 2` for even `free`) for 0.5.
    pub fn new(w: u32, h: u32, short: u32, res: u32, frac: (f64, f64)) -> Self {
        let s = w.min(h).max(1) as f64;
        let rw = if w <= h { short } else { ((w as f64 * short as f64 / s).round() as u32).max(res) };
        let rh = if h < w { short } else { ((h as f64 * short as f64 / s).round() as u32).max(res) };
        let place = |free: u32, f: f64| (((free + 1) as f64 * f) as u32).min(free);
        let offset = (place(rw - res, frac.0), place(rh - res, frac.1));
        let (sx, sy) = (w as f64 / rw as f64, h as f64 / rh as f64);
        let src = (offset.0 as f64 * sx, offset.1 as f64 * sy, res as f64 * sx, res as f64 * sy);
        Self { resized: (rw, rh), offset, src }
    }

    /// Source pixel (x, y) that output pixel (ox, oy) samples with nearest neighbour (pixel centres, like
    /// PyTorch's `nearest-exact`).
    fn nearest(&self, w: u32, h: u32, ox: u32, oy: u32) -> (u32, u32) {
        let (sx, sy) = (w as f64 / self.resized.0 as f64, h as f64 / self.resized.1 as f64);
        let x = ((self.offset.0 + ox) as f64 + 0.5) * sx;
        let y = ((self.offset.1 + oy) as f64 + 0.5) * sy;
        ((x as u32).min(w - 1), (y as u32).min(h - 1))
    }
}

thread_local! {
    // A Resizer keeps scratch buffers; one per worker thread avoids reallocating them per frame.
    static RESIZER: RefCell<Resizer> = RefCell::new(Resizer::new());
}

/// Resizes the crop window of an RGB frame to `res × res` (interleaved RGB out).
pub fn resize_crop_rgb(frame: &Pixels, cb: &CropBox, res: u32, filter: ResizeFilter) -> Result<Vec<u8>, String> {
    let src = ImageRef::new(frame.width, frame.height, &frame.data, PixelType::U8x3).map_err(|e| e.to_string())?;
    let mut dst = Image::new(res, res, PixelType::U8x3);
    let alg = ResizeAlg::Convolution(match filter {
        ResizeFilter::Bicubic => FilterType::CatmullRom,
        ResizeFilter::Bilinear => FilterType::Bilinear,
        ResizeFilter::Lanczos3 => FilterType::Lanczos3,
    });
    let (l, t, w, h) = cb.src;
    let opts = ResizeOptions::new().resize_alg(alg).crop(l, t, w, h);
    RESIZER.with(|r| r.borrow_mut().resize(&src, &mut dst, &opts)).map_err(|e| e.to_string())?;
    Ok(dst.into_vec())
}

/// Nearest-neighbour resize + crop of a gray mask into `dst` (res × res), flipped when asked.
pub fn mask_nearest(mask: &Pixels, cb: &CropBox, res: u32, flip: bool, dst: &mut [u8]) {
    for oy in 0..res {
        for ox in 0..res {
            let (x, y) = cb.nearest(mask.width, mask.height, ox, oy);
            let col = if flip { res - 1 - ox } else { ox };
            dst[(oy * res + col) as usize] = mask.data[(y * mask.width + x) as usize];
        }
    }
}

/// Interleaved RGB (res × res) → planar [3, res, res] u8, flipped when asked.
pub fn write_planar_u8(rgb: &[u8], res: usize, flip: bool, dst: &mut [u8]) {
    planar(rgb, res, flip, dst, |_, v| v);
}

/// Interleaved RGB → planar [3, res, res] f32 through a per-channel lookup table (see [`f32_lut`]).
pub fn write_planar_f32(rgb: &[u8], res: usize, flip: bool, lut: &[[f32; 256]; 3], dst: &mut [f32]) {
    planar(rgb, res, flip, dst, |c, v| lut[c][v as usize]);
}

fn planar<T>(rgb: &[u8], res: usize, flip: bool, dst: &mut [T], f: impl Fn(usize, u8) -> T) {
    let (r, rest) = dst.split_at_mut(res * res);
    let (g, b) = rest.split_at_mut(res * res);
    for (y, row) in rgb.chunks_exact(3 * res).enumerate() {
        for (x, px) in row.chunks_exact(3).enumerate() {
            let i = y * res + if flip { res - 1 - x } else { x };
            r[i] = f(0, px[0]);
            g[i] = f(1, px[1]);
            b[i] = f(2, px[2]);
        }
    }
}

/// u8 → f32 per channel: `v / 255`, then `(· − mean) / std` when normalising.
pub fn f32_lut(normalize: bool) -> [[f32; 256]; 3] {
    let mut lut = [[0.0; 256]; 3];
    for (c, row) in lut.iter_mut().enumerate() {
        for (v, out) in row.iter_mut().enumerate() {
            let x = v as f32 / 255.0;
            *out = if normalize { (x - IMAGENET_MEAN[c]) / IMAGENET_STD[c] } else { x };
        }
    }
    lut
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(width: u32, height: u32) -> Pixels {
        let data = (0..height).flat_map(|y| (0..width).flat_map(move |x| [(x * 3) as u8, (y * 5) as u8, ((x + y) % 251) as u8])).collect();
        Pixels { width, height, channels: 3, data }
    }

    #[test]
    fn crop_box_geometry() {
        // 320 × 256 → short side 224 → 280 × 224; centre window x in [28, 252).
        let cb = CropBox::new(320, 256, 224, 224, (0.5, 0.5));
        assert_eq!(cb.resized, (280, 224));
        assert_eq!(cb.offset, (28, 0));
        assert!((cb.src.0 - 32.0).abs() < 1e-9 && (cb.src.2 - 256.0).abs() < 1e-9);
        // Portrait, random fractions, short side larger than the window.
        let cb = CropBox::new(100, 200, 256, 224, (0.0, 0.999));
        assert_eq!(cb.resized, (256, 512));
        assert_eq!(cb.offset, (0, 288));
    }

    #[test]
    fn fused_crop_resize_equals_resize_then_crop() {
        let frame = gradient(96, 64);
        let cb = CropBox::new(96, 64, 40, 32, (0.25, 0.75));
        let fused = resize_crop_rgb(&frame, &cb, 32, ResizeFilter::Bicubic).unwrap();
        // Reference: resize the whole frame, then cut the window out.
        let (rw, rh) = cb.resized;
        let src = ImageRef::new(96, 64, &frame.data, PixelType::U8x3).unwrap();
        let mut full = Image::new(rw, rh, PixelType::U8x3);
        let opts = ResizeOptions::new().resize_alg(ResizeAlg::Convolution(FilterType::CatmullRom));
        Resizer::new().resize(&src, &mut full, &opts).unwrap();
        let full = full.into_vec();
        let mut worst = 0u8;
        for y in 0..32 {
            for x in 0..32 {
                for c in 0..3 {
                    let a = fused[((y * 32 + x) * 3 + c) as usize];
                    let b = full[(((y + cb.offset.1) * rw + x + cb.offset.0) * 3 + c) as usize];
                    worst = worst.max(a.abs_diff(b));
                }
            }
        }
        // Same filter taps up to float rounding of the crop borders: at most 1 level.
        assert!(worst <= 1, "max diff {worst}");
    }

    #[test]
    fn flip_and_planar_layout() {
        let rgb: Vec<u8> = (0..12).collect(); // 2 × 2 pixels
        let mut out = vec![0u8; 12];
        write_planar_u8(&rgb, 2, false, &mut out);
        assert_eq!(out, vec![0, 3, 6, 9, 1, 4, 7, 10, 2, 5, 8, 11]);
        write_planar_u8(&rgb, 2, true, &mut out);
        assert_eq!(out, vec![3, 0, 9, 6, 4, 1, 10, 7, 5, 2, 11, 8]);
        let lut = f32_lut(true);
        assert!((lut[0][255] - (1.0 - 0.485) / 0.229).abs() < 1e-6);
        assert!((lut[2][0] + 0.406 / 0.225).abs() < 1e-6);
    }

    #[test]
    fn nearest_mask_keeps_ids_and_flips_with_frames() {
        // 4 × 2 mask, left half id 1, right half id 2; resized to short side 4 → 8 × 4, centre crop 4.
        let mask = Pixels { width: 4, height: 2, channels: 1, data: vec![1, 1, 2, 2, 1, 1, 2, 2] };
        let cb = CropBox::new(4, 2, 4, 4, (0.5, 0.5));
        let mut out = vec![0u8; 16];
        mask_nearest(&mask, &cb, 4, false, &mut out);
        assert_eq!(&out[..4], &[1, 1, 2, 2]);
        mask_nearest(&mask, &cb, 4, true, &mut out);
        assert_eq!(&out[..4], &[2, 2, 1, 1]);
    }
}
