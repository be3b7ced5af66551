//! Trainer tests: exact resume, checkpoint atomicity, NaN stop, K at inference, the feature cache. The
//! learning test is tests/pretrain_learning.rs (its own process).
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
        Error::NonFinite { step, last_good, .. } => {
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

/// `backbone.kind = "feature_cache"`: a run on `spotlight features` output of a (random, tiny) DINOv2 gives
/// the same losses as the same run with that DINOv2 live (tolerance 1e-5 relative: both see the same decoded
/// pixels; only the float path of the ImageNet normalisation differs), similarity loss included; the loader
/// reads no pixels; augmentations the cache cannot hold and a cache without keys are refused by name.
#[test]
fn training_from_the_feature_cache_matches_the_live_backbone() {
    use crate::backbone::{Dinov2, Dinov2Config, st_io};
    use crate::features::{self, CacheDtype, FeatureConfig};
    use backbone::{BackboneConfig, BackboneKind};
    let tmp = tempfile::tempdir().unwrap();
    let emb = embedded::EmbeddedConfig { episodes: 6, steps_min: 4, steps_max: 6, size: 56, ..Default::default() };
    let (roots, _) = embedded::ensure(&emb, &tmp.path().join("sample")).unwrap();
    let weights = tmp.path().join("dino.safetensors");
    let arch = Dinov2Config { embed_dim: 32, depth: 2, num_heads: 2, mlp_hidden: 64, native_grid: 4, ..Default::default() };
    let dino = Dinov2::from_config_random(arch, 5, Device::Cpu).unwrap();
    let vars = dino.var_store().variables();
    st_io::write(&weights, &vars.iter().map(|(k, v)| (k.as_str(), v)).collect::<Vec<_>>(), Default::default()).unwrap();
    let model = Dinov2::load(weights.to_str().unwrap(), Device::Cpu, tch::Kind::Float).unwrap();
    let cache = tmp.path().join("features");
    let fc = FeatureConfig { backbone: weights.display().to_string(), resolution: 56, dtype: CacheDtype::F32, batch: 8, keys: true, ..Default::default() };
    let src = spotlight_shards::Location::parse(&roots[0]).unwrap();
    features::build(&fc, &model, &src, &cache).unwrap();

    let mut live = small_config();
    live.data.source = config::DataSource::Shards;
    live.data.shards = roots.clone();
    live.data.loader.clip_len = 2;
    live.data.loader.resolution = 56;
    live.data.loader.batch_size = 2;
    live.data.loader.normalize = true;
    live.backbone = BackboneConfig { kind: BackboneKind::Dinov2, weights: Some(weights.display().to_string()), ..Default::default() };
    let mut cached = live.clone();
    cached.backbone = BackboneConfig { kind: BackboneKind::FeatureCache, cache: Some(cache.display().to_string()), ..Default::default() };
    let run = |cfg: &PretrainConfig, name: &str| {
        let dir = tmp.path().join(name);
        Trainer::new(cfg.clone(), opts(&dir, false)).unwrap().run(3, |_| {}).unwrap();
        losses(&dir).into_iter().map(|(s, bits)| (s, f64::from_bits(bits))).collect::<Vec<_>>()
    };
    let (a, b) = (run(&live, "live"), run(&cached, "cached"));
    assert_eq!(a.len(), 3);
    for ((s, x), (_, y)) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 1e-5 * x.abs(), "step {s}: live loss {x} vs cached {y}");
    }
    // Scoring a cache-trained run reads its features from the cache too (the loader decodes masks only).
    let r = evaluate(&EvalOptions { checkpoint: tmp.path().join("cached"), shards: Vec::new(), num_slots: None, batches: 1, device: Device::Cpu }).unwrap();
    assert_eq!(r.model.clips, 2);
    // The cache-trained run exports the DINOv2 the cache names.
    let exported = crate::export::Parts::from_run(&tmp.path().join("cached")).unwrap();
    assert_eq!(exported.spec.backbone.embed_dim, 32);

    let refused = |cfg: PretrainConfig, name: &str| Trainer::new(cfg, opts(&tmp.path().join(name), false)).err().map(|e| e.to_string()).unwrap_or_default();
    let mut flip = cached.clone();
    flip.data.loader.hflip_prob = 0.5;
    let e = refused(flip, "flip");
    assert!(e.contains("hflip_prob = 0") && e.contains("backbone.cache"), "{e}");
    let no_keys = tmp.path().join("features-nokeys");
    features::build(&FeatureConfig { keys: false, ..fc }, &model, &src, &no_keys).unwrap();
    let mut sim = cached.clone();
    sim.backbone.cache = Some(no_keys.display().to_string());
    let e = refused(sim, "sim");
    assert!(e.contains("--keys"), "{e}");
}

/// `train.precision = "bf16"` (the CUDA recipe, run on the CPU): the slot model computes in bf16 while every
/// parameter, Adam moment and checkpoint tensor stays fp32; losses track the fp32 run (step 1, same weights
/// and data: within 2 %, bf16 has 8 mantissa bits) and resume is exact.
#[test]
fn bf16_keeps_fp32_master_weights_tracks_fp32_and_resumes_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let mut bf = small_config();
    bf.train.precision = config::Precision::Bf16;
    let (fp_dir, bf_dir, split) = (tmp.path().join("fp32"), tmp.path().join("bf16"), tmp.path().join("split"));
    Trainer::new(small_config(), opts(&fp_dir, false)).unwrap().run(4, |_| {}).unwrap();
    let mut t = Trainer::new(bf.clone(), opts(&bf_dir, false)).unwrap();
    let mut first = None;
    t.run(4, |r| {
        first.get_or_insert(r.loss);
    })
    .unwrap();
    assert!(t.vs.variables().values().all(|v| v.kind() == tch::Kind::Float), "a master weight is not fp32");
    assert!(t.opt.state_tensors().iter().all(|(_, v)| v.kind() == tch::Kind::Float), "optimizer state is not fp32");
    let ck = checkpoint::load(&checkpoint::latest(&bf_dir).unwrap().unwrap()).unwrap();
    assert!(ck.model.values().all(|v| v.kind() == tch::Kind::Float));
    let fp_first = f64::from_bits(losses(&fp_dir)[0].1);
    let bf_first = first.unwrap();
    assert!(bf_first != fp_first && (bf_first - fp_first).abs() <= 0.02 * fp_first, "bf16 {bf_first} vs fp32 {fp_first}");
    // 2 steps, stop, resume to 4: bit for bit.
    Trainer::new(bf.clone(), opts(&split, false)).unwrap().run(2, |_| {}).unwrap();
    Trainer::new(bf, opts(&split, true)).unwrap().run(4, |_| {}).unwrap();
    assert_eq!(losses(&bf_dir), losses(&split));
}
