//! AdamW written with tensor ops so that its state (m, v, step) can be checkpointed — tch's
//! `nn::Optimizer` exposes no state (rust-crates.md §6). Update rule = `torch.optim.AdamW`
//! (non-fused, non-amsgrad); Adam is `weight_decay = 0`. Plus warmup + exponential decay schedules.
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use tch::{Kind, Tensor};

/// `[optim]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Peak learning rate (after warmup).
    pub lr: f64,
    /// Adam β1.
    pub beta1: f64,
    /// Adam β2.
    pub beta2: f64,
    /// Adam ε.
    pub eps: f64,
    /// Decoupled weight decay (AdamW); 0 = plain Adam (what DINOSAUR/VideoSAUR use).
    pub weight_decay: f64,
    /// Clip the global gradient L2 norm to this value; 0 disables clipping.
    pub grad_clip: f64,
    /// Micro-batches accumulated per optimizer step (the loss is averaged over them).
    pub grad_accum: usize,
    /// Learning-rate schedule.
    pub schedule: ScheduleConfig,
}

impl Default for OptimConfig {
    fn default() -> Self {
        Self { lr: 4e-4, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0, grad_clip: 1.0, grad_accum: 1, schedule: ScheduleConfig::default() }
    }
}

/// Which exponential-decay formula (model-spec §0.15).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DecayFormula {
    /// videosaur: `rate ^ ((step − warmup) / (decay_steps − warmup))`.
    Videosaur,
    /// ocl: `rate ^ ((step − warmup) / decay_steps)`.
    Ocl,
}

/// Linear warmup from 0, then exponential decay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleConfig {
    /// Steps of linear warmup (factor = step / warmup_steps); 0 = none.
    pub warmup_steps: u64,
    /// Decay horizon in steps (see `formula`); 0 = no decay.
    pub decay_steps: u64,
    /// Decay base (0.5 = halve every horizon).
    pub decay_rate: f64,
    /// `videosaur` or `ocl`.
    pub formula: DecayFormula,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self { warmup_steps: 0, decay_steps: 0, decay_rate: 0.5, formula: DecayFormula::Videosaur }
    }
}

impl ScheduleConfig {
    /// Multiplier of the peak lr at optimizer step `step` (0-based: the first update uses `factor(0)`).
    pub fn factor(&self, step: u64) -> f64 {
        let (s, w) = (step as f64, self.warmup_steps as f64);
        let warm = if self.warmup_steps > 0 && step < self.warmup_steps { s / w } else { 1.0 };
        let horizon = match self.formula {
            DecayFormula::Videosaur => self.decay_steps as f64 - w,
            DecayFormula::Ocl => self.decay_steps as f64,
        };
        let decay = if self.decay_steps > 0 && horizon > 0.0 {
            self.decay_rate.powf((s - w).max(0.0) / horizon)
        } else {
            1.0
        };
        warm * decay
    }
}

/// AdamW over named fp32 parameters; state keyed by parameter name.
#[derive(Debug)]
pub struct AdamW {
    cfg: OptimConfig,
    params: Vec<(String, Tensor)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Optimizer steps taken.
    pub step: u64,
}

impl AdamW {
    /// `params` in a fixed (sorted) order; state starts at zero.
    pub fn new(cfg: &OptimConfig, params: BTreeMap<String, Tensor>) -> Self {
        let params: Vec<(String, Tensor)> = params.into_iter().collect();
        let m = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let v = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Self { cfg: cfg.clone(), params, m, v, step: 0 }
    }

    pub fn lr(&self) -> f64 {
        self.cfg.lr * self.cfg.schedule.factor(self.step)
    }

    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
    }

    /// Global L2 norm of all gradients (fp64 accumulate; parameters without a gradient count as 0).
    pub fn grad_norm(&self) -> f64 {
        let mut sq = 0.0;
        for (_, p) in &self.params {
            let g = p.grad();
            if g.defined() {
                sq += g.to_kind(Kind::Double).square().sum(None).double_value(&[]);
            }
        }
        sq.sqrt()
    }

    /// Scales gradients so their global norm is at most `grad_clip` (torch `clip_grad_norm_` rule:
    /// coef = max / (norm + 1e-6), applied only when < 1). Returns the norm before clipping.
    pub fn clip(&mut self) -> f64 {
        let norm = self.grad_norm();
        if self.cfg.grad_clip > 0.0 && norm.is_finite() {
            let coef = self.cfg.grad_clip / (norm + 1e-6);
            if coef < 1.0 {
                for (_, p) in &mut self.params {
                    let mut g = p.grad();
                    if g.defined() {
                        let _ = g.g_mul_scalar_(coef);
                    }
                }
            }
        }
        norm
    }

    /// One AdamW update with the scheduled lr; returns the lr used.
    pub fn step(&mut self) -> f64 {
        let lr = self.lr();
        self.step += 1;
        let c = &self.cfg;
        let t = self.step as i32;
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2_sqrt = (1.0 - c.beta2.powi(t)).sqrt();
        tch::no_grad(|| {
            for ((_, p), (m, v)) in self.params.iter_mut().zip(self.m.iter_mut().zip(self.v.iter_mut())) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                if c.weight_decay != 0.0 {
                    let _ = p.g_mul_scalar_(1.0 - lr * c.weight_decay);
                }
                let _ = m.lerp_(&g, 1.0 - c.beta1);
                let _ = v.g_mul_scalar_(c.beta2);
                let _ = v.addcmul_(&(&g * (1.0 - c.beta2)), &g);
                let denom = v.sqrt() / bc2_sqrt + c.eps;
                let _ = p.g_sub_(&(&*m / &denom * (lr / bc1)));
            }
        });
        lr
    }

    /// State tensors named `m.<param>` / `v.<param>` (the step goes into the JSON side).
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.params.len());
        for ((name, _), (m, v)) in self.params.iter().zip(self.m.iter().zip(self.v.iter())) {
            out.push((format!("m.{name}"), m.shallow_clone()));
            out.push((format!("v.{name}"), v.shallow_clone()));
        }
        out
    }

    /// Restores m and v from `state_tensors` output; every parameter must be present with its shape.
    pub fn load_state(&mut self, step: u64, tensors: &BTreeMap<String, Tensor>) -> Result<(), String> {
        for ((name, p), (m, v)) in self.params.iter().zip(self.m.iter_mut().zip(self.v.iter_mut())) {
            for (prefix, dst) in [("m", &mut *m), ("v", &mut *v)] {
                let key = format!("{prefix}.{name}");
                let src = tensors.get(&key).ok_or_else(|| format!("missing optimizer tensor `{key}`"))?;
                if src.size() != p.size() {
                    return Err(format!("optimizer tensor `{key}` has shape {:?}, parameter has {:?}", src.size(), p.size()));
                }
                tch::no_grad(|| dst.copy_(&src.to_kind(Kind::Float).to_device(p.device())));
            }
        }
        self.step = step;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedules_follow_both_formulas() {
        let mut s = ScheduleConfig { warmup_steps: 10, decay_steps: 100, decay_rate: 0.5, formula: DecayFormula::Videosaur };
        assert_eq!(s.factor(0), 0.0);
        assert_eq!(s.factor(5), 0.5);
        assert_eq!(s.factor(10), 1.0);
        assert!((s.factor(100) - 0.5).abs() < 1e-15); // 0.5^((100-10)/(100-10))
        s.formula = DecayFormula::Ocl;
        assert!((s.factor(110) - 0.5).abs() < 1e-15); // 0.5^((110-10)/100)
        assert!((s.factor(60) - 0.5f64.powf(0.5)).abs() < 1e-15);
    }

    #[test]
    fn adamw_steps_match_torch_formula_and_state_round_trips() {
        let cfg = OptimConfig { lr: 0.1, weight_decay: 0.01, grad_clip: 0.0, ..OptimConfig::default() };
        let p = Tensor::from_slice(&[1.0f32, -2.0]).set_requires_grad(true);
        let mut opt = AdamW::new(&cfg, BTreeMap::from([("w".to_string(), p.shallow_clone())]));
        // Two steps with gradients g1 = (0.5, 0.5), g2 = (1, -1), computed by hand with torch.optim.AdamW's rule.
        let mut expect = [1.0f64, -2.0];
        let (mut m, mut v) = ([0.0f64; 2], [0.0f64; 2]);
        for (t, g) in [[0.5f64, 0.5], [1.0, -1.0]].iter().enumerate() {
            opt.zero_grad();
            let gt = Tensor::from_slice(&[g[0] as f32, g[1] as f32]);
            (&p * &gt).sum(Kind::Float).backward();
            opt.step();
            let t = (t + 1) as i32;
            for i in 0..2 {
                expect[i] *= 1.0 - 0.1 * 0.01;
                m[i] = 0.9 * m[i] + 0.1 * g[i];
                v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
                let denom = (v[i] / (1.0 - 0.999f64.powi(t))).sqrt() + 1e-8;
                expect[i] -= 0.1 / (1.0 - 0.9f64.powi(t)) * m[i] / denom;
            }
        }
        let got = Vec::<f32>::try_from(&p.detach()).unwrap();
        for i in 0..2 {
            assert!((got[i] as f64 - expect[i]).abs() < 1e-6, "{got:?} vs {expect:?}");
        }
        let saved: BTreeMap<String, Tensor> = opt.state_tensors().into_iter().collect();
        let mut fresh = AdamW::new(&cfg, BTreeMap::from([("w".to_string(), p.shallow_clone())]));
        fresh.load_state(opt.step, &saved).unwrap();
        assert_eq!(fresh.step, 2);
        assert!(fresh.load_state(2, &BTreeMap::new()).unwrap_err().contains("m.w"));
    }
}
