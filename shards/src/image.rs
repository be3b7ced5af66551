//! Image helpers shared by ingest (`--resize`) and the clip loader: JPEG decode (zune-jpeg), PNG decode
//! (image), resize (fast_image_resize, SIMD), JPEG encode (jpeg-encoder, SIMD) and PNG encode (image).
//! No per-pixel loops here: the libraries do the work.

use fast_image_resize as fir;

use crate::episode::ImageFormat;
use crate::error::{Error, Result};

/// Largest accepted width/height: bounds the allocation a corrupt header can ask for.
pub const MAX_SIDE: usize = 16384;

/// Interleaved 8-bit pixels, row-major `height × width × channels` (3 = RGB, 1 = gray).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pixels {
    pub width: u32,
    pub height: u32,
    pub channels: u8,
    pub data: Vec<u8>,
}

/// Resampling filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Filter {
    /// Nearest neighbour (the only correct choice for label masks).
    Nearest,
    /// Bilinear (antialiased when shrinking), the default for frames.
    #[default]
    Bilinear,
    /// Lanczos3: sharper, slower.
    Lanczos3,
}

fn err(reason: impl Into<String>) -> Error {
    Error::Image { reason: reason.into() }
}

/// Width and height from the header only (cheap; no pixel decode).
pub fn dimensions(bytes: &[u8]) -> Result<(u32, u32)> {
    match ImageFormat::sniff(bytes) {
        Some(ImageFormat::Jpeg) => {
            let mut d = zune_jpeg::JpegDecoder::new_with_options(zune_jpeg::zune_core::bytestream::ZCursor::new(bytes), jpeg_options(3));
            d.decode_headers().map_err(|e| err(format!("JPEG header: {e:?}")))?;
            let (w, h) = d.dimensions().ok_or_else(|| err("JPEG without dimensions"))?;
            Ok((w as u32, h as u32))
        }
        Some(ImageFormat::Png) => {
            let r = image::ImageReader::with_format(std::io::Cursor::new(bytes), image::ImageFormat::Png);
            r.into_dimensions().map_err(|e| err(format!("PNG header: {e}")))
        }
        None => Err(err("neither JPEG nor PNG (magic bytes)")),
    }
}

fn jpeg_options(channels: u8) -> zune_jpeg::zune_core::options::DecoderOptions {
    let cs = if channels == 1 { zune_jpeg::zune_core::colorspace::ColorSpace::Luma } else { zune_jpeg::zune_core::colorspace::ColorSpace::RGB };
    zune_jpeg::zune_core::options::DecoderOptions::default()
        .jpeg_set_out_colorspace(cs)
        .set_max_width(MAX_SIDE)
        .set_max_height(MAX_SIDE)
}

/// Decodes a JPEG or PNG into RGB.
pub fn decode_rgb(bytes: &[u8]) -> Result<Pixels> {
    decode(bytes, 3)
}

/// Decodes an 8-bit grayscale PNG (instance masks: values are labels, never converted from colour).
pub fn decode_mask(bytes: &[u8]) -> Result<Pixels> {
    if ImageFormat::sniff(bytes) != Some(ImageFormat::Png) {
        return Err(err("mask is not a PNG"));
    }
    let img = decode_png(bytes)?;
    match img {
        image::DynamicImage::ImageLuma8(g) => {
            let (width, height) = g.dimensions();
            Ok(Pixels { width, height, channels: 1, data: g.into_raw() })
        }
        other => Err(err(format!("mask PNG must be 8-bit grayscale, got {:?}", other.color()))),
    }
}

fn decode_png(bytes: &[u8]) -> Result<image::DynamicImage> {
    let mut r = image::ImageReader::with_format(std::io::Cursor::new(bytes), image::ImageFormat::Png);
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE as u32);
    limits.max_image_height = Some(MAX_SIDE as u32);
    r.limits(limits);
    r.decode().map_err(|e| err(format!("PNG: {e}")))
}

fn decode(bytes: &[u8], channels: u8) -> Result<Pixels> {
    match ImageFormat::sniff(bytes) {
        Some(ImageFormat::Jpeg) => {
            let mut d = zune_jpeg::JpegDecoder::new_with_options(zune_jpeg::zune_core::bytestream::ZCursor::new(bytes), jpeg_options(channels));
            d.decode_headers().map_err(|e| err(format!("JPEG header: {e:?}")))?;
            let (w, h) = d.dimensions().ok_or_else(|| err("JPEG without dimensions"))?;
            let size = d.output_buffer_size().ok_or_else(|| err("JPEG output size overflows"))?;
            let mut data = vec![0u8; size];
            d.decode_into(&mut data).map_err(|e| err(format!("JPEG: {e:?}")))?;
            if data.len() != w * h * channels as usize {
                return Err(err(format!("JPEG decoded to {} bytes, expected {w}×{h}×{channels}", data.len())));
            }
            Ok(Pixels { width: w as u32, height: h as u32, channels, data })
        }
        Some(ImageFormat::Png) => {
            let img = decode_png(bytes)?;
            let (width, height) = (img.width(), img.height());
            let data = if channels == 1 { img.into_luma8().into_raw() } else { img.into_rgb8().into_raw() };
            Ok(Pixels { width, height, channels, data })
        }
        None => Err(err("neither JPEG nor PNG (magic bytes)")),
    }
}

/// A reusable resizer (keeps its scratch buffers between calls; one per thread).
#[derive(Default)]
pub struct Resizer {
    inner: fir::Resizer,
}

impl std::fmt::Debug for Resizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Resizer")
    }
}

impl Resizer {
    pub fn new() -> Self {
        Self::default()
    }

    /// Resizes to `width × height` (aspect ratio not preserved; crop first if you need that).
    pub fn resize(&mut self, src: &Pixels, width: u32, height: u32, filter: Filter) -> Result<Pixels> {
        let pixel = match src.channels {
            1 => fir::PixelType::U8,
            3 => fir::PixelType::U8x3,
            c => return Err(err(format!("resize supports 1 or 3 channels, got {c}"))),
        };
        if width == 0 || height == 0 {
            return Err(err("resize target must be at least 1×1"));
        }
        let src_img = fir::images::ImageRef::new(src.width, src.height, &src.data, pixel).map_err(|e| err(format!("resize source: {e}")))?;
        let mut dst = fir::images::Image::new(width, height, pixel);
        let alg = match filter {
            Filter::Nearest => fir::ResizeAlg::Nearest,
            Filter::Bilinear => fir::ResizeAlg::Convolution(fir::FilterType::Bilinear),
            Filter::Lanczos3 => fir::ResizeAlg::Convolution(fir::FilterType::Lanczos3),
        };
        let opts = fir::ResizeOptions::new().resize_alg(alg);
        self.inner.resize(&src_img, &mut dst, &opts).map_err(|e| err(format!("resize: {e}")))?;
        Ok(Pixels { width, height, channels: src.channels, data: dst.into_vec() })
    }
}

/// Encodes RGB (or gray) pixels as a baseline JPEG, 4:2:0 for colour.
pub fn encode_jpeg(px: &Pixels, quality: u8) -> Result<Vec<u8>> {
    let (w, h) = (u16::try_from(px.width).map_err(|_| err("JPEG width > 65535"))?, u16::try_from(px.height).map_err(|_| err("JPEG height > 65535"))?);
    let color = match px.channels {
        1 => jpeg_encoder::ColorType::Luma,
        3 => jpeg_encoder::ColorType::Rgb,
        c => return Err(err(format!("JPEG encode supports 1 or 3 channels, got {c}"))),
    };
    let mut out = Vec::with_capacity(px.data.len() / 8);
    let mut enc = jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100));
    enc.set_sampling_factor(jpeg_encoder::SamplingFactor::F_2_2);
    enc.encode(&px.data, w, h, color).map_err(|e| err(format!("JPEG encode: {e}")))?;
    Ok(out)
}

/// Encodes pixels as PNG (lossless; used for masks).
pub fn encode_png(px: &Pixels) -> Result<Vec<u8>> {
    let color = match px.channels {
        1 => image::ExtendedColorType::L8,
        3 => image::ExtendedColorType::Rgb8,
        c => return Err(err(format!("PNG encode supports 1 or 3 channels, got {c}"))),
    };
    let mut out = Vec::new();
    image::ImageEncoder::write_image(image::codecs::png::PngEncoder::new(&mut out), &px.data, px.width, px.height, color)
        .map_err(|e| err(format!("PNG encode: {e}")))?;
    Ok(out)
}

/// Re-encodes an encoded frame at `width × height`: JPEG stays JPEG (`quality`), PNG stays PNG
/// (lossless sources stay lossless). What `spotlight ingest --resize` does to every frame.
pub fn resize_encoded(resizer: &mut Resizer, bytes: &[u8], width: u32, height: u32, quality: u8) -> Result<Vec<u8>> {
    let px = decode_rgb(bytes)?;
    let small = resizer.resize(&px, width, height, Filter::Bilinear)?;
    match ImageFormat::sniff(bytes) {
        Some(ImageFormat::Png) => encode_png(&small),
        _ => encode_jpeg(&small, quality),
    }
}

/// Resizes an instance-mask PNG with nearest neighbour (labels must not blend) and re-encodes it.
pub fn resize_mask(resizer: &mut Resizer, bytes: &[u8], width: u32, height: u32) -> Result<Vec<u8>> {
    let m = decode_mask(bytes)?;
    encode_png(&resizer.resize(&m, width, height, Filter::Nearest)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: u32, h: u32) -> Pixels {
        let mut data = Vec::with_capacity((w * h * 3) as usize);
        for y in 0..h {
            for x in 0..w {
                data.extend_from_slice(&[(x * 255 / w) as u8, (y * 255 / h) as u8, 128]);
            }
        }
        Pixels { width: w, height: h, channels: 3, data }
    }

    fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>() / a.len() as f64
    }

    #[test]
    fn jpeg_round_trip_is_close_and_sized() {
        let px = gradient(64, 48);
        let jpg = encode_jpeg(&px, 95).unwrap();
        assert_eq!(ImageFormat::sniff(&jpg), Some(ImageFormat::Jpeg));
        assert_eq!(dimensions(&jpg).unwrap(), (64, 48));
        let back = decode_rgb(&jpg).unwrap();
        assert_eq!((back.width, back.height, back.data.len()), (64, 48, 64 * 48 * 3));
        assert!(mean_abs_diff(&back.data, &px.data) < 3.0, "q95 JPEG of a smooth gradient is within 3 levels");
    }

    #[test]
    fn png_round_trip_is_exact() {
        let px = gradient(10, 7);
        let png = encode_png(&px).unwrap();
        assert_eq!(dimensions(&png).unwrap(), (10, 7));
        assert_eq!(decode_rgb(&png).unwrap(), px);
        let mask = Pixels { width: 4, height: 2, channels: 1, data: vec![0, 1, 2, 3, 3, 2, 1, 0] };
        assert_eq!(decode_mask(&encode_png(&mask).unwrap()).unwrap(), mask);
        assert!(decode_mask(&png).unwrap_err().to_string().contains("8-bit grayscale"));
    }

    #[test]
    fn resize_matches_expected_values() {
        let mut r = Resizer::new();
        // 2×2 → 1×1 bilinear averages the four pixels.
        let px = Pixels { width: 2, height: 2, channels: 1, data: vec![0, 100, 200, 100] };
        assert_eq!(r.resize(&px, 1, 1, Filter::Bilinear).unwrap().data, vec![100]);
        // Nearest never invents labels.
        let mask = Pixels { width: 4, height: 4, channels: 1, data: (0..16).map(|i| (i % 3) as u8).collect() };
        let small = r.resize(&mask, 2, 2, Filter::Nearest).unwrap();
        assert!(small.data.iter().all(|v| *v < 3));
        let big = r.resize(&gradient(64, 48), 32, 24, Filter::Bilinear).unwrap();
        assert_eq!(big.data.len(), 32 * 24 * 3);
        let resized = resize_encoded(&mut r, &encode_jpeg(&gradient(64, 48), 90).unwrap(), 16, 12, 90).unwrap();
        assert_eq!(dimensions(&resized).unwrap(), (16, 12));
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        for bytes in [&b""[..], b"\xFF\xD8\xFF\x00garbage", b"\x89PNG\r\n\x1a\nxx", b"hello"] {
            assert!(decode_rgb(bytes).is_err());
            assert!(dimensions(bytes).is_err());
        }
    }
}
