//! Temporal DINOSAUR slot model. The module tree equals videosaur's checkpoint key tree with the
//! `.module.` wrappers of `MapOverTime`/`ScanOverTime` dropped (model-spec §3.6):
//!
//! | ours | videosaur video checkpoint |
//! |---|---|
//! | `initializer.{mean,log_std}` | same |
//! | `encoder.output_transform.layers.{0,1,3}` | `encoder.module.output_transform.…` |
//! | `processor.corrector.*` | `processor.module.corrector.*` |
//! | `processor.predictor.blocks.N.*` | `processor.module.predictor.…` |
//! | `decoder.*` | `decoder.module.*` |
//!
//! Image DINOSAUR checkpoints have no `.module.` at all, so they load unchanged (minus the backbone).
pub mod color_patches;
pub mod config;
pub mod decoder;
pub mod layers;
pub mod slot_attention;
pub mod transformer;

pub use config::{AttnRenorm, DecoderKind, GruHidden, IoDims, ModelConfig, TransformerScale};

use decoder::Decoder;
use layers::{Init, Mlp, MlpSpec};
use slot_attention::{Initializer, SlotAttention};
use tch::{Tensor, nn};
use transformer::TransformerEncoder;

/// Everything one forward over a clip produces (T = 1 for images).
#[derive(Debug)]
pub struct ModelOutput {
    /// Corrected slots per frame (B, T, K, Ds).
    pub slots: Tensor,
    /// Slot-attention masks (B, T, K, P).
    pub sa_masks: Tensor,
    /// Decoder output (B, T, P, feature_dim + sim_outputs).
    pub recon: Tensor,
    /// Decoder masks (B, T, K, P): what evaluation and pictures use (model-spec §3.7).
    pub masks: Tensor,
}

/// `processor`: corrector (slot attention) + optional predictor.
#[derive(Debug)]
pub struct Processor {
    pub corrector: SlotAttention,
    pub predictor: Option<TransformerEncoder>,
}

#[derive(Debug)]
pub struct SlotModel {
    pub config: ModelConfig,
    pub io: IoDims,
    pub initializer: Initializer,
    /// `encoder.output_transform`: LN → Linear → ReLU → Linear from backbone features to Ds.
    pub feature_mlp: Mlp,
    pub processor: Processor,
    pub decoder: Decoder,
}

impl SlotModel {
    /// Creates every parameter under `root` (a `VarStore` root: keys are exactly the checkpoint keys).
    pub fn new(root: &nn::Path, config: &ModelConfig, io: IoDims) -> Self {
        let d = config.slot_dim;
        let mlp_spec = MlpSpec {
            dims: vec![io.feature_dim, config.feature_mlp_hidden, d],
            initial_layer_norm: true,
            final_relu: false,
            residual: false,
            ln_eps: 1e-5,
            init: Init::TorchZeroBias,
        };
        let proc = root / "processor";
        let predictor = (config.predictor_blocks > 0).then(|| {
            TransformerEncoder::new(&proc / "predictor", d, config.predictor_blocks, config.heads, 4 * d, config.transformer_scale)
        });
        Self {
            config: config.clone(),
            io,
            initializer: Initializer::new(root / "initializer", d),
            feature_mlp: Mlp::new(root / "encoder" / "output_transform", &mlp_spec),
            processor: Processor { corrector: SlotAttention::new(&proc / "corrector", config), predictor },
            decoder: Decoder::new(root / "decoder", config, io),
        }
    }

    /// `features` (B, T, P, feature_dim) backbone tokens, `noise` (B, K, Ds) standard normal for the
    /// initial slots. The decoder decodes the corrected slots of each frame; the predictor output only
    /// initialises the next frame (model-spec §0.9).
    pub fn forward(&self, features: &Tensor, noise: &Tensor) -> ModelOutput {
        let s = features.size();
        let (b, t, p) = (s[0], s[1], s[2]);
        let f = self.feature_mlp.forward(features);
        let init = self.initializer.forward(noise);
        let mut slots = init.shallow_clone();
        let (mut all_slots, mut all_masks) = (Vec::new(), Vec::new());
        for ti in 0..t {
            let iters = if ti == 0 { self.config.iters_first } else { self.config.iters };
            let (corrected, masks) = self.processor.corrector.forward(&slots, &f.select(1, ti), iters);
            // Without a predictor every frame starts from the same initial slots (as the PyTorch twin).
            slots = match &self.processor.predictor {
                Some(pred) if ti + 1 < t => pred.forward(&corrected, None),
                Some(_) => corrected.shallow_clone(),
                None => init.shallow_clone(),
            };
            all_slots.push(corrected);
            all_masks.push(masks);
        }
        let slots = Tensor::stack(&all_slots, 1);
        let sa_masks = Tensor::stack(&all_masks, 1);
        let k = slots.size()[2];
        let dec = self.decoder.forward(&slots.reshape([b * t, k, self.config.slot_dim]));
        let out_dim = dec.recon.size()[2];
        ModelOutput {
            recon: dec.recon.reshape([b, t, p, out_dim]),
            masks: dec.masks.reshape([b, t, k, p]),
            slots,
            sa_masks,
        }
    }
}

#[cfg(test)]
mod parity;
