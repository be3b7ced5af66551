//! Training losses (videosaur/losses.py, modules/utils.py `FeatureTimeSimilarity`; model-spec §3.4).
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

/// Loss weights and the temporal-similarity temperature (`[loss]` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossConfig {
    /// Weight of the feature-reconstruction MSE.
    pub feature_weight: f64,
    /// Weight of the temporal-similarity cross-entropy (0 disables it and its decoder outputs).
    pub similarity_weight: f64,
    /// Softmax temperature τ of the similarity targets (videosaur ytvis_dinov2 0.15).
    pub similarity_temperature: f64,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self { feature_weight: 1.0, similarity_weight: 0.0, similarity_temperature: 0.15 }
    }
}

/// `MSE(recon[..., :D], target)`, mean over every element. `recon` (…, P, ≥D), `target` (…, P, D).
pub fn feature_mse(recon: &Tensor, target: &Tensor) -> Tensor {
    let d = *target.size().last().unwrap_or(&0);
    recon.narrow(-1, 0, d).to_kind(Kind::Float).mse_loss(&target.to_kind(Kind::Float), tch::Reduction::Mean)
}

/// Soft targets (B, T−1, P, P) from block-12 keys (B, T, P, Dk): cosine similarity of patch i at t to
/// patch j at t+1, negatives → −inf, ÷ τ, softmax over j; rows with no positive similarity → uniform.
pub fn similarity_targets(keys: &Tensor, temperature: f64) -> Tensor {
    let t = keys.size()[1];
    let k = keys.to_kind(Kind::Float);
    let k = &k / k.norm_scalaropt_dim(2.0, [-1i64].as_slice(), true).clamp_min(1e-12);
    let sim = k.narrow(1, 0, t - 1).matmul(&k.narrow(1, 1, t - 1).transpose(-2, -1));
    let neg = sim.lt(0.0);
    let logits = sim.masked_fill(&neg, f64::NEG_INFINITY) / temperature;
    let empty = neg.all_dims(-1, true);
    logits.masked_fill(&empty, 0.0).softmax(-1, None)
}

/// Cross-entropy with probability targets, mean over (B, T−1, P). `recon` (B, T, P, out), the logits
/// are `recon[:, :T−1, :, offset:offset+P]` (the prediction of the last frame has no target).
pub fn similarity_ce(recon: &Tensor, keys: &Tensor, offset: i64, temperature: f64) -> Tensor {
    let s = keys.size();
    let (t, p) = (s[1], s[2]);
    let target = similarity_targets(keys, temperature);
    let logits = recon.narrow(1, 0, t - 1).narrow(-1, offset, p).to_kind(Kind::Float);
    -(target * logits.log_softmax(-1, None)).sum_dim_intlist(-1, false, None).mean(None)
}
