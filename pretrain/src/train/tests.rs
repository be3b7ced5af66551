//! Trainer tests on the procedural source: exact resume, checkpoint atomicity, NaN stop, learning.
use super::*;
use crate::train::eval::{EvalOptions, evaluate};

fn small_config() -> PretrainConfig {
    let mut cfg = PretrainConfig::default();
    cfg.data.synthetic.resolution = 32;
    cfg.data.synthetic.batch_size = 4;
    cfg.data.synthetic.clip_len = 2;
    cfg.model.slot_dim = 32;
    cfg.model.feature_mlp_hidden = 32;
    cfg.model.slot_mlp_hidden = 64;
    cfg.model.decoder_hidden = vec![64];
    cfg.backbone.dim = 16;
    cfg.loss.similarity_weight = 0.1;
    cfg.optim.schedule.warmup_steps = 2;
    cfg.train.log_every = 1;
    cfg.train.checkpoint_every = 3;
    cfg
}

fn opts(dir: &Path, resume: bool) -> RunOptions {
    RunOptions { run_dir: dir.to_path_buf(), device: Device::Cpu, resume, stop: Arc::new(AtomicBool::new(false)) }
}

fn losses(dir: &Path) -> Vec<(u64, u64)> {
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap_or_default();
    text.lines()
        .map(|l| serde_json::from_str::<StepReport>(l).map(|r| (r.step, r.loss.to_bits())).unwrap_or((0, 0)))
        .collect()
}

#[test]
fn resume_continues_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let (full, split) = (tmp.path().join("full"), tmp.path().join("split"));
    Trainer::new(small_config(), opts(&full, false)).unwrap().run(8, |_| {}).unwrap();
    // k = 5 steps, then the process "dies" (trainer dropped) after its last checkpoint (step 3) plus two
    // unsaved steps; resume restarts from step 3 and must replay steps 4..8 identically.
    {
        let mut t = Trainer::new(small_config(), opts(&split, false)).unwrap();
        t.run(5, |_| {}).unwrap();
    }
    std::fs::remove_dir_all(split.join("checkpoints").join("step-00000005")).unwrap();
    let mut t = Trainer::new(small_config(), opts(&split, true)).unwrap();
    assert_eq!(t.step(), 3);
    t.run(8, |_| {}).unwrap();
    let (a, b) = (losses(&full), losses(&split));
    assert_eq!(a.len(), 8);
    assert_eq!(a, b, "loss sequence after resume differs");
}

#[test]
fn interrupted_save_leaves_previous_checkpoint_usable() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    Trainer::new(small_config(), opts(&dir, false)).unwrap().run(3, |_| {}).unwrap();
    let ck = checkpoint::checkpoints_dir(&dir);
    // A save killed half-way: a temp dir with a truncated model, and a renamed dir lacking state.json.
    std::fs::create_dir_all(ck.join(".step-00000006.tmp-999")).unwrap();
    std::fs::write(ck.join(".step-00000006.tmp-999").join(checkpoint::MODEL_FILE), b"trunc").unwrap();
    std::fs::create_dir_all(ck.join("step-00000009")).unwrap();
    std::fs::write(ck.join("step-00000009").join(checkpoint::MODEL_FILE), b"trunc").unwrap();
    assert_eq!(checkpoint::latest(&dir).unwrap(), Some(ck.join("step-00000003")));
    let t = Trainer::new(small_config(), opts(&dir, true)).unwrap();
    assert_eq!(t.step(), 3);
}

#[test]
fn existing_run_without_resume_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    Trainer::new(small_config(), opts(tmp.path(), false)).unwrap().run(3, |_| {}).unwrap();
    let err = Trainer::new(small_config(), opts(tmp.path(), false)).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err.contains("--resume"), "{err}");
}

#[test]
fn non_finite_loss_stops_and_keeps_last_good_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let mut t = Trainer::new(small_config(), opts(tmp.path(), false)).unwrap();
    t.run(3, |_| {}).unwrap();
    let good = checkpoint::latest(tmp.path()).unwrap().unwrap();
    let before = std::fs::read(good.join(checkpoint::MODEL_FILE)).unwrap();
    tch::no_grad(|| {
        let _ = t.model.initializer.mean.fill_(f64::NAN);
    });
    let err = t.run(6, |_| {}).unwrap_err();
    match &err {
        TrainError::NonFinite { step, last_good, .. } => {
            assert_eq!(*step, 4);
            assert!(last_good.ends_with("step-00000003"), "{last_good}");
        }
        e => panic!("expected NonFinite, got {e}"),
    }
    assert_eq!(checkpoint::latest(tmp.path()).unwrap(), Some(good.clone()));
    assert_eq!(std::fs::read(good.join(checkpoint::MODEL_FILE)).unwrap(), before);
}

#[test]
fn changing_k_at_inference_and_eval_runs() {
    let tmp = tempfile::tempdir().unwrap();
    Trainer::new(small_config(), opts(tmp.path(), false)).unwrap().run(3, |_| {}).unwrap();
    let r = evaluate(&EvalOptions { checkpoint: tmp.path().into(), shards: Vec::new(), num_slots: Some(7), batches: 1, device: Device::Cpu }).unwrap();
    assert_eq!(r.num_slots, 7);
    assert_eq!(r.model.clips, 4);
    assert!((0.0..=1.0).contains(&r.model.mbo));
}

/// Learning test on configs/pretrain/tiny.toml (the embedded sample's held-out episodes, colour-patch backbone):
/// the feature-reconstruction loss must fall to under half its initial value (measured: 0.0193 → 0.0064).
/// Held-out FG-ARI / mBO are computed and printed next to the untrained model and a K-stripe partition, but
/// NOT asserted: in this budget the decoder collapses to one slot explaining the frame (measured FG-ARI 0.015
/// vs untrained 0.012 vs stripes 0.283), so object binding is not shown yet (see docs/configs.md).
#[test]
fn tiny_config_loss_falls() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/pretrain/tiny.toml");
    let cfg = PretrainConfig::load(&path).unwrap();
    let steps = cfg.train.steps;
    let tmp = tempfile::tempdir().unwrap();
    let mut t = Trainer::new(cfg, opts(tmp.path(), false)).unwrap();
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
    assert!(tmp.path().join("viz").join(format!("step-{steps:08}.png")).is_file());
}
