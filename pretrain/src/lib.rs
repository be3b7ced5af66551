//! Temporal DINOSAUR on libtorch (tch): DINOv2 backbone, slot model, trainer, export.
//! The module tree mirrors the checkpoint key tree.

/// `.ctx(|| "what")` on tch's fallible (`f_*`) calls, for an error enum with a `Torch { context, source }`
/// variant: defines `TorchContext` in the invoking module (one definition instead of one per error type).
macro_rules! torch_context {
    ($err:ident) => {
        pub(crate) trait TorchContext<T> {
            fn ctx(self, context: impl FnOnce() -> String) -> std::result::Result<T, $err>;
        }
        impl<T> TorchContext<T> for std::result::Result<T, tch::TchError> {
            fn ctx(self, context: impl FnOnce() -> String) -> std::result::Result<T, $err> {
                self.map_err(|source| $err::Torch { context: context(), source })
            }
        }
    };
}
pub(crate) use torch_context;

pub mod backbone;
pub mod export;
pub mod features;
pub mod losses;
pub mod metrics;
pub mod model;
pub mod optim;
pub mod train;
pub mod viz;
