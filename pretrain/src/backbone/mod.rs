//! DINOv2 ViT backbones on libtorch: module tree = official checkpoint keys, loading of official `.pth`,
//! HF and timm safetensors (one key-mapping table), hub ids via the local HF cache, the three
//! position-embedding rules, and ImageNet preprocessing (model-spec.md §0–1).
//!
//! ```no_run
//! use spotlight_pretrain::backbone::{Dinov2, preprocess};
//! let model = Dinov2::load("facebook/dinov2-base", tch::Device::Cpu, tch::Kind::Float)?;
//! let x = preprocess::normalize_imagenet(&tch::Tensor::rand([1, 3, 224, 224], tch::kind::FLOAT_CPU));
//! let out = model.forward(&x)?; // out.prenorm: [1, 256, 768]
//! # Ok::<(), spotlight_pretrain::backbone::Error>(())
//! ```

pub mod bench;
pub mod config;
pub mod dinov2;
pub mod hub;
pub mod keys;
pub mod load;
pub mod preprocess;
pub mod st_io;

pub use config::{Dinov2Config, Ffn, HfConfig, Interpolation};
pub use dinov2::{Dinov2, Dinov2Output, Layer, LoadOptions};
pub use crate::error::{Error, Result};
