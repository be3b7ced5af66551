//! Image preprocessing of model-spec.md §1.5: RGB u8 → [0,1] → resize/crop → ImageNet normalization.

use crate::error::{Error, Result, TorchContext};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

/// ImageNet mean / std on [0,1] RGB (dinov2/data/transforms.py, timm `IMAGENET_DEFAULT_*`).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// `(x - mean) / std` per channel for `[N, 3, H, W]` images in [0,1].
pub fn normalize_imagenet(x: &Tensor) -> Tensor {
    let opts = (Kind::Float, x.device());
    let mean = Tensor::from_slice(&IMAGENET_MEAN).to_device(opts.1).view([1, 3, 1, 1]);
    let std = Tensor::from_slice(&IMAGENET_STD).to_device(opts.1).view([1, 3, 1, 1]);
    (x.to_kind(opts.0) - mean) / std
}

/// How a frame becomes a `size × size` model input.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum Crop {
    /// Short side → `size` (bicubic, antialiased, clamped to [0,1]), then a central `size × size` crop:
    /// videosaur's evaluation transform (`Resize(..., clamp_zero_one=True)` + central `CropResize`).
    Center,
    /// HF `BitImageProcessor` of the DINOv2 repos: short side → `size · 256/224`, central crop `size`.
    HfCenter,
    /// Resize to `size × size` ignoring aspect (no crop).
    Stretch,
}

/// `[H, W, 3]` RGB u8 pixels → `[1, 3, H, W]` float in [0,1].
pub fn rgb8_to_tensor(pixels: &[u8], height: usize, width: usize) -> Result<Tensor> {
    if pixels.len() != height * width * 3 || height == 0 || width == 0 {
        return Err(Error::Input(format!("{} bytes is not a {height}×{width} RGB image", pixels.len())));
    }
    let t = Tensor::from_slice(pixels).view([height as i64, width as i64, 3]);
    Ok(t.permute([2, 0, 1]).unsqueeze(0).to_kind(Kind::Float) / 255.0)
}

/// Resizes / crops `[N, 3, H, W]` in [0,1] to `[N, 3, size, size]` (values clamped to [0,1]).
pub fn resize_crop(x: &Tensor, size: i64, crop: Crop) -> Result<Tensor> {
    let s = x.size();
    if s.len() != 4 || size <= 0 {
        return Err(Error::Input(format!("resize_crop: images {s:?} to size {size}")));
    }
    let (h, w) = (s[2], s[3]);
    let scaled = |short: i64| -> (i64, i64) {
        // Rounding like torchvision's `Resize(int)`: the short side is exact, the long side is truncated.
        if h <= w { (short, (short as f64 * w as f64 / h as f64) as i64) } else { ((short as f64 * h as f64 / w as f64) as i64, short) }
    };
    let (th, tw) = match crop {
        Crop::Center => scaled(size),
        Crop::HfCenter => scaled(size * 256 / 224),
        Crop::Stretch => (size, size),
    };
    let resized = if (th, tw) == (h, w) {
        x.shallow_clone()
    } else {
        x.f_internal_upsample_bicubic2d_aa([th, tw], false, None, None).ctx(|| format!("resizing {s:?} to {th}×{tw}"))?
    };
    let (top, left) = ((th - size) / 2, (tw - size) / 2);
    Ok(resized.narrow(2, top, size).narrow(3, left, size).clamp(0.0, 1.0))
}

/// Decodes a JPEG/PNG (any format the `image` crate reads) to RGB u8 `(pixels, height, width)`.
pub fn decode_rgb8(bytes: &[u8]) -> Result<(Vec<u8>, usize, usize)> {
    let img = image::load_from_memory(bytes).map_err(|e| Error::Input(format!("image decode: {e}")))?.to_rgb8();
    let (w, h) = img.dimensions();
    Ok((img.into_raw(), h as usize, w as usize))
}

/// RGB u8 → normalized `[1, 3, size, size]` model input.
pub fn preprocess_rgb8(pixels: &[u8], height: usize, width: usize, size: i64, crop: Crop) -> Result<Tensor> {
    let x = rgb8_to_tensor(pixels, height, width)?;
    Ok(normalize_imagenet(&resize_crop(&x, size, crop)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalize_and_center_crop_values() {
        // A 2×4 image whose left half is white: after short side 2 → crop 2×2 from the middle.
        let mut px = vec![0u8; 2 * 4 * 3];
        for r in 0..2 {
            for c in 0..2 {
                for ch in 0..3 {
                    px[(r * 4 + c) * 3 + ch] = 255;
                }
            }
        }
        let y = preprocess_rgb8(&px, 2, 4, 2, Crop::Center).unwrap();
        assert_eq!(y.size(), [1, 3, 2, 2]);
        let white_r = (1.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0];
        let black_b = -IMAGENET_MEAN[2] / IMAGENET_STD[2];
        assert!((y.double_value(&[0, 0, 0, 0]) as f32 - white_r).abs() < 1e-5);
        assert!((y.double_value(&[0, 2, 1, 1]) as f32 - black_b).abs() < 1e-5);
        assert!(rgb8_to_tensor(&px, 3, 4).is_err());
    }
}
