//! Temporal DINOSAUR on libtorch (tch): DINOv2 backbone, slot model, trainer, export.
//! The module tree mirrors the checkpoint key tree.

pub mod backbone;
pub mod features;
