//! Export round trips and refusals on a tiny random model (color_patches backbone, SlotMixer decoder).
use super::format::*;
use super::write::write_export;
use super::{Encoder, Parts};
use crate::backbone::Interpolation;
use crate::model::{DecoderKind, IoDims, ModelConfig};
use tch::{Device, Kind, Tensor};

/// A 16×16 px video model: color_patches (patch 4, 12 channels) → 3 slots of dim 8 → SlotMixer.
pub(crate) fn tiny_spec() -> ExportModel {
    let cfg = ModelConfig {
        num_slots: 3,
        slot_dim: 8,
        feature_mlp_hidden: 16,
        decoder: DecoderKind::SlotMixer,
        decoder_hidden: vec![16],
        allocator_blocks: 1,
        heads: 2,
        ..Default::default()
    };
    let io = IoDims { feature_dim: 12, num_patches: 16, sim_outputs: 16 };
    let backbone = BackboneSpec {
        kind: BackboneKind::ColorPatches,
        embed_dim: 12,
        depth: 0,
        num_heads: 0,
        patch_size: 4,
        pos_grid: 0,
        num_register_tokens: 0,
        layerscale: false,
        interpolation: Interpolation::Antialias,
        weights: "embedded".into(),
        weights_sha256: None,
        color_sigma: 4.0,
        color_seed: 7,
        color_chroma: true,
    };
    ExportModel::from_trainer(&cfg, io, backbone, InputSpec { resolution: [16, 16], mean: [0.0; 3], std: [1.0; 3] })
}

fn tiny_parts() -> Parts {
    let mut parts = Parts::random(tiny_spec(), 1).unwrap();
    parts.training = serde_json::json!({"name": "tiny", "steps": 5});
    parts
}

fn frames() -> Tensor {
    // From our own generator: the same frames however other tests use libtorch's global one.
    let mut rng = <crate::train::rng::Pcg as rand::SeedableRng>::seed_from_u64(3);
    crate::train::rng::normal_tensor(&mut rng, &[2, 3, 3, 16, 16]).sigmoid()
}

#[test]
fn export_directory_round_trips_bit_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let parts = tiny_parts();
    let direct = Encoder::build(parts.shallow_clone(), Device::Cpu).unwrap();
    let summary = write_export(&parts, &dir.path().join("export"), false).unwrap();
    assert_eq!(summary.tensors, parts.tensors.len());
    let loaded = Encoder::open(&dir.path().join("export"), Device::Cpu).unwrap();
    assert_eq!(loaded.spec(), &parts.spec);
    // K = 5 at call time, not the trained 3.
    let noise = super::inputs::slot_noise(4, 2, 5, 8);
    let (a, b) = (direct.encode(&frames(), &noise).unwrap(), loaded.encode(&frames(), &noise).unwrap());
    assert_eq!(a.slots.size(), [2, 3, 5, 8]);
    assert_eq!(a.masks.size(), [2, 3, 5, 4, 4]);
    assert!(a.slots.equal(&b.slots) && a.masks.equal(&b.masks) && a.sa_masks.equal(&b.sa_masks));
    let one_by_one = loaded.encode_batched(&frames(), &noise, 1).unwrap();
    let err = (&one_by_one.slots - &a.slots).abs().max().double_value(&[]);
    assert!(err < 1e-5, "batched encode differs by {err}");
    let sums = a.masks.sum_dim_intlist(2, false, Kind::Float);
    assert!((sums - 1.0).abs().max().double_value(&[]) < 1e-5);
    let card = std::fs::read_to_string(dir.path().join("export").join(CARD_FILE)).unwrap();
    assert!(card.contains("# tiny") && card.contains("| training steps | 5 |"), "{card}");
    // Nothing temporary is left next to the export; a second write without overwrite is refused.
    let names: Vec<String> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["export"]);
    let err = write_export(&parts, &dir.path().join("export"), false).err().unwrap().to_string();
    assert!(err.contains("already exists"), "{err}");
}

#[test]
fn refuses_unknown_versions_corruption_and_key_mismatches() {
    let dir = tempfile::tempdir().unwrap();
    let export = dir.path().join("export");
    write_export(&tiny_parts(), &export, false).unwrap();
    let config = export.join(CONFIG_FILE);
    let original = std::fs::read_to_string(&config).unwrap();

    std::fs::write(&config, original.replace("\"format_version\": 1", "\"format_version\": 2")).unwrap();
    let err = Parts::from_export(&export).err().unwrap().to_string();
    assert!(err.contains("unknown format_version Some(2)"), "{err}");

    std::fs::write(&config, original.replace("\"num_slots\": 3", "\"num_slots\": 3, \"heads\": 2")).unwrap();
    let err = Parts::from_export(&export).err().unwrap().to_string();
    assert!(err.contains("unknown field `heads`"), "{err}");

    std::fs::write(&config, &original).unwrap();
    let weights = export.join(WEIGHTS_FILE);
    let mut bytes = std::fs::read(&weights).unwrap();
    let n = bytes.len();
    bytes[n - 3] ^= 0x40;
    std::fs::write(&weights, &bytes).unwrap();
    let err = Parts::from_export(&export).err().unwrap().to_string();
    assert!(err.contains("sha256 mismatch"), "{err}");

    let mut parts = tiny_parts();
    parts.tensors.remove("processor.corrector.to_q.weight");
    parts.tensors.insert("decoder.extra".into(), Tensor::zeros([2], (Kind::Float, Device::Cpu)));
    let err = Encoder::build(parts.shallow_clone(), Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("missing [\"processor.corrector.to_q.weight\"]"), "{err}");
    parts.tensors.insert("processor.corrector.to_q.weight".into(), Tensor::zeros([8, 8], (Kind::Float, Device::Cpu)));
    let err = Encoder::build(parts, Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("unexpected tensors (1), first decoder.extra"), "{err}");
}

#[test]
fn color_map_must_match_its_seed() {
    let mut parts = tiny_parts();
    parts.spec.backbone.color_seed = 8;
    let err = Encoder::build(parts, Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("differs from the map drawn from color_sigma/color_seed"), "{err}");
}

#[test]
fn decoder_less_exports_are_refused_with_a_reason() {
    let mut parts = tiny_parts();
    parts.spec.decoder = None;
    let err = Encoder::build(parts, Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("has no decoder"), "{err}");
}

#[test]
fn random_dinov2_export_round_trips_with_interpolation() {
    let mut spec = tiny_spec();
    spec.backbone = BackboneSpec {
        kind: BackboneKind::Dinov2,
        embed_dim: 12,
        depth: 2,
        num_heads: 2,
        patch_size: 4,
        pos_grid: 3, // the 16 px input has a 4×4 grid: the position table is resampled
        num_register_tokens: 4,
        layerscale: true,
        interpolation: Interpolation::Official,
        ..spec.backbone.clone()
    };
    let parts = Parts::random(spec, 2).unwrap();
    assert!(parts.tensors.contains_key("encoder.backbone.model.blocks.1.attn.qkv.weight"));
    assert!(!parts.tensors.keys().any(|k| k.starts_with("encoder.backbone.model.norm.")));
    let dir = tempfile::tempdir().unwrap();
    write_export(&parts, &dir.path().join("e"), false).unwrap();
    let noise = super::inputs::slot_noise(0, 2, 3, 8);
    let a = Encoder::build(parts, Device::Cpu).unwrap().encode(&frames(), &noise).unwrap();
    let b = Encoder::open(&dir.path().join("e"), Device::Cpu).unwrap().encode(&frames(), &noise).unwrap();
    assert_eq!(a.masks.size(), [2, 3, 3, 4, 4]);
    assert!(a.slots.equal(&b.slots) && a.masks.equal(&b.masks));
}
