//! A frozen, CPU-cheap "backbone" for learning tests and demos: mean colour of each patch lifted by a
//! fixed random Fourier map, `cos(W·rgb + b)`; with `chroma`, of the patch colour minus its grey level
//! (`rgb − mean(rgb)`), so light/dark texture and shading of grey surfaces (the fixtures' striped,
//! noisy table) map to nearly one feature while saturated objects stay far apart — the property DINOv2
//! features have on real scenes (measured on the embedded sample: the plain map's slots partition the
//! table's stripes instead of finding objects; docs/configs.md).
//!
//! Why: random ViT weights give features that are not object-consistent (learning-test.md), and real
//! DINOv2 is minutes per batch on 2 cores. Flat-coloured fixture objects give every patch of an object
//! nearly the same colour, so these features are object-consistent and low-noise while still being a
//! non-trivial reconstruction target (dim ≫ 3). W and b come from a seeded PCG stream, so they are the
//! same on every machine and never need to be stored.
use rand::{Rng, SeedableRng};
use tch::{Device, Kind, Tensor};

#[derive(Debug)]
pub struct ColorPatches {
    patch: i64,
    chroma: bool,
    proj: Tensor,
    phase: Tensor,
}

impl ColorPatches {
    /// `dim` output channels, frequencies ~ N(0, sigma²) per RGB channel (on [0,1] colour).
    pub fn new(patch: i64, dim: i64, sigma: f64, seed: u64, chroma: bool, device: Device) -> Self {
        let mut rng = crate::train::rng::Pcg::seed_from_u64(seed);
        let w: Vec<f32> = (0..3 * dim).map(|_| (sigma * crate::train::rng::normal(&mut rng)) as f32).collect();
        let b: Vec<f32> = (0..dim).map(|_| rng.random::<f32>() * std::f32::consts::TAU).collect();
        Self {
            patch,
            chroma,
            proj: Tensor::from_slice(&w).view([3, dim]).to_device(device),
            phase: Tensor::from_slice(&b).to_device(device),
        }
    }

    pub fn patch(&self) -> i64 {
        self.patch
    }

    pub fn chroma(&self) -> bool {
        self.chroma
    }

    pub fn dim(&self) -> i64 {
        self.phase.size()[0]
    }

    /// The fixed map (3, dim) and phases (dim): the export stores them so plain PyTorch can run it.
    pub fn tensors(&self) -> (&Tensor, &Tensor) {
        (&self.proj, &self.phase)
    }

    /// `frames` (N, 3, H, W) in [0, 1] → tokens (N, (H/p)·(W/p), dim), row-major patch order.
    pub fn forward(&self, frames: &Tensor) -> Tensor {
        let p = self.patch;
        let pooled = frames.to_kind(Kind::Float).avg_pool2d([p, p], [p, p], [0, 0], false, true, None::<i64>);
        let mut tokens = pooled.flatten(2, 3).transpose(1, 2); // (N, h·w, 3)
        if self.chroma {
            tokens = &tokens - tokens.mean_dim(-1, true, None);
        }
        let scale = (2.0 / self.phase.size()[0] as f64).sqrt();
        (tokens.matmul(&self.proj) + &self.phase).cos() * scale
    }
}
