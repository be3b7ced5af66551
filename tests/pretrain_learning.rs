//! The learning test, in its own test binary (own process): `tiny.toml` sets `train.threads = 1`, which is
//! process-global in libtorch and would change the thread count (and so the float sums) of tests running
//! beside it.
use spotlight_pretrain::train::eval::{EvalOptions, evaluate};
use spotlight_pretrain::train::{PretrainConfig, RunOptions, Trainer};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use tch::Device;

/// Learning test on configs/pretrain/tiny.toml: 1500 steps (95 s on one core) on the embedded sample's
/// training episodes, scored on 64 clips of its held-out episodes.
///
/// Asserted: the feature loss falls below half its initial value (mean of the first vs last 20 steps, measured 0.0099 → 0.00074), and the
/// decoder masks' FG-ARI beats the trivial baseline of the same architecture untrained (same seed, same
/// slot noise, same clips) by ≥ 0.10 (measured 0.222 vs 0.044; mBO 0.061 vs 0.032). Printed, not asserted:
/// the ceiling of masks on this 8×8 grid (the truth pooled to it) scores FG-ARI 0.254 / mBO 0.339, and K
/// vertical stripes 0.441 / 0.077 (FG-ARI ignores the background, so a partition that never gives object
/// edges to a background slot beats even the truth on this grid). mBO says the masks are still far from
/// object masks: learning, not object discovery at the level of a long GPU run (docs/configs.md).
#[test]
fn tiny_config_learns_on_the_embedded_sample() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/pretrain/tiny.toml");
    let cfg = PretrainConfig::load(&path).unwrap();
    let steps = cfg.train.steps;
    let tmp = tempfile::tempdir().unwrap();
    let mut t = Trainer::new(cfg, RunOptions { run_dir: tmp.path().to_path_buf(), device: Device::Cpu, resume: false, stop: Arc::new(AtomicBool::new(false)) }).unwrap();
    let (mut first, mut last) = (Vec::new(), Vec::new());
    t.run(steps, |r| {
        if r.step <= 20 {
            first.push(r.loss)
        }
        if r.step > steps - 20 {
            last.push(r.loss)
        }
    })
    .unwrap();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let r = evaluate(&EvalOptions { checkpoint: tmp.path().into(), shards: Vec::new(), num_slots: None, batches: 4, device: Device::Cpu }).unwrap();
    eprintln!("loss {:.5} -> {:.5}; eval {}", mean(&first), mean(&last), serde_json::to_string_pretty(&r).unwrap_or_default());
    assert!(mean(&last) < 0.5 * mean(&first), "loss did not halve: {} -> {}", mean(&first), mean(&last));
    assert_eq!(r.model.clips, 64);
    assert!(r.model.fg_ari >= r.untrained.fg_ari + 0.10, "FG-ARI {:.3} does not beat the untrained model's {:.3} by 0.10", r.model.fg_ari, r.untrained.fg_ari);
    assert!(tmp.path().join("viz").join(format!("step-{steps:08}.png")).is_file());
}

