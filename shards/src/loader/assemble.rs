//! Turning a list of drawn clips into a [`Batch`]: read the clips' rows (in parallel), then decode and
//! preprocess every frame in parallel straight into its slot of the batch buffers. Work is split by clip/frame
//! index, never by thread, and the first error in clip order is the one reported, so results and errors do not
//! depend on the thread count.

use std::sync::Arc;

use rayon::prelude::*;

use super::batch::{Batch, ClipMeta};
use super::config::{LoaderConfig, ResizeFilter};
use super::error::{LoaderError, Result};
use super::index::DatasetIndex;
use super::preprocess::{self, CropBox};
use super::rows::{ClipRequest, ClipRows, RowSource, image_column, mask_column, read_clip};
use super::sampler::ClipSpec;

/// Everything batch assembly needs, shared with the worker thread.
pub struct Assembler {
    pub datasets: Arc<Vec<DatasetIndex>>,
    pub source: Arc<dyn RowSource>,
    pub clip_len: usize,
    pub resolution: u32,
    pub short_side: u32,
    pub filter: ResizeFilter,
    pub want_u8: bool,
    pub want_f32: bool,
    pub with_masks: bool,
    /// Read and decode the image column (false for `output = "none"`).
    pub with_frames: bool,
    lut: Box<[[f32; 256]; 3]>,
}

/// Output slots of one frame in the batch buffers.
struct FrameOut<'a> {
    clip: usize,
    t: usize,
    u8: Option<&'a mut [u8]>,
    f32: Option<&'a mut [f32]>,
    mask: Option<&'a mut [u8]>,
}

impl Assembler {
    pub fn new(cfg: &LoaderConfig, datasets: Arc<Vec<DatasetIndex>>, source: Arc<dyn RowSource>) -> Self {
        Self {
            datasets,
            source,
            clip_len: cfg.clip_len,
            resolution: cfg.resolution,
            short_side: cfg.short_side(),
            filter: cfg.filter,
            want_u8: cfg.output.wants_u8(),
            want_f32: cfg.output.wants_f32(),
            with_masks: cfg.with_masks,
            with_frames: cfg.output.wants_frames(),
            lut: Box::new(preprocess::f32_lut(cfg.normalize)),
        }
    }

    /// Reads, decodes and preprocesses `specs` into one batch (call inside the loader's rayon pool).
    pub fn assemble(&self, specs: &[ClipSpec]) -> Result<Batch> {
        let clips: Vec<ClipRows> = first_error(specs.par_iter().map(|s| self.read_rows(s)).collect())?;
        let (b, t, r) = (specs.len(), self.clip_len, self.resolution as usize);
        let n = b * t;
        let mut frames_u8 = self.want_u8.then(|| vec![0u8; n * 3 * r * r]);
        let mut frames_f32 = self.want_f32.then(|| vec![0f32; n * 3 * r * r]);
        let mut masks = self.with_masks.then(|| vec![0u8; n * r * r]);
        let outs: Vec<FrameOut> = {
            let mut u8s = split(frames_u8.as_deref_mut(), 3 * r * r, n);
            let mut f32s = split(frames_f32.as_deref_mut(), 3 * r * r, n);
            let mut ms = split(masks.as_deref_mut(), r * r, n);
            (0..n).map(|f| FrameOut { clip: f / t, t: f % t, u8: u8s[f].take(), f32: f32s[f].take(), mask: ms[f].take() }).collect()
        };
        let offsets: Vec<(u32, u32)> =
            first_error(outs.into_par_iter().map(|o| self.frame(&specs[o.clip], &clips[o.clip], o)).collect())?;
        let meta = specs
            .iter()
            .zip(clips)
            .enumerate()
            .map(|(i, (s, c))| self.meta(s, c, offsets[i * t]))
            .collect();
        Ok(Batch { b, t, h: r, w: r, frames_u8, frames_f32, masks, meta })
    }

    /// Reads (and checks) the rows of one clip, frames still encoded.
    pub fn read_rows(&self, s: &ClipSpec) -> Result<ClipRows> {
        let ds = &self.datasets[s.dataset];
        let ep = ds.episodes[s.episode as usize];
        let first = ep.row_start + s.start;
        read_clip(
            self.source.as_ref(),
            &ClipRequest {
                url: &ds.shard_urls[ep.shard],
                rows: first..first + ds.span(self.clip_len),
                stride: ds.stride,
                episode_index: ep.episode_index,
                first_frame: s.start as u64,
                camera: &ds.cameras[s.camera],
                with_masks: self.with_masks,
                with_frames: self.with_frames,
                state_dim: ds.state_dim,
            },
        )
    }

    /// Decodes and preprocesses frame `o.t` of a clip into its output slots; returns the crop offset
    /// ((0, 0) without frames: the offset needs the decoded size).
    fn frame(&self, s: &ClipSpec, c: &ClipRows, o: FrameOut) -> Result<(u32, u32)> {
        let (r, ds) = (self.resolution, &self.datasets[s.dataset]);
        let camera = &ds.cameras[s.camera];
        let ep = ds.episodes[s.episode as usize];
        let bad = |column: String, reason: String| LoaderError::BadFrame {
            url: ds.shard_urls[ep.shard].clone(),
            row: c.rows[o.t],
            episode: ep.episode_index,
            frame: c.frame_indices[o.t],
            column,
            reason,
        };
        let mut offset = (0, 0);
        if let Some(bytes) = c.frames.get(o.t) {
            let img = crate::image::decode_rgb(bytes).map_err(|e| bad(image_column(camera), e.to_string()))?;
            let cb = CropBox::new(img.width, img.height, self.short_side, r, s.crop_frac);
            let rgb = preprocess::resize_crop_rgb(&img, &cb, r, self.filter).map_err(|e| bad(image_column(camera), e))?;
            if let Some(dst) = o.u8 {
                preprocess::write_planar_u8(&rgb, r as usize, s.flip, dst);
            }
            if let Some(dst) = o.f32 {
                preprocess::write_planar_f32(&rgb, r as usize, s.flip, &self.lut, dst);
            }
            offset = cb.offset;
        }
        if let (Some(dst), Some(ms)) = (o.mask, &c.masks) {
            let m = crate::image::decode_mask(&ms[o.t]).map_err(|e| bad(mask_column(camera), e.to_string()))?;
            let mb = CropBox::new(m.width, m.height, self.short_side, r, s.crop_frac);
            preprocess::mask_nearest(&m, &mb, r, s.flip, dst);
        }
        Ok(offset)
    }

    fn meta(&self, s: &ClipSpec, c: ClipRows, crop_offset: (u32, u32)) -> ClipMeta {
        let ds = &self.datasets[s.dataset];
        ClipMeta {
            clip_id: s.clip_id,
            dataset: ds.name.clone(),
            episode_index: ds.episodes[s.episode as usize].episode_index,
            camera: ds.cameras[s.camera].clone(),
            frame_indices: c.frame_indices,
            stride: ds.stride,
            fps: ds.native_fps / ds.stride as f32,
            actions: c.actions,
            states: c.states,
            state_dim: ds.state_dim,
            instruction: c.instruction,
            flipped: s.flip,
            crop_offset,
        }
    }
}

/// `n` disjoint mutable chunks of `chunk` elements (or `n` Nones when the buffer is not wanted).
fn split<T>(buf: Option<&mut [T]>, chunk: usize, n: usize) -> Vec<Option<&mut [T]>> {
    match buf {
        Some(b) => b.chunks_mut(chunk).map(Some).collect(),
        None => (0..n).map(|_| None).collect(),
    }
}

/// The values in order, or the error with the lowest index (deterministic whatever thread failed first).
fn first_error<T>(results: Vec<Result<T>>) -> Result<Vec<T>> {
    results.into_iter().collect()
}
