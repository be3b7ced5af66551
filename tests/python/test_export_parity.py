"""`spotlight encode` (Rust, tch) against spotlight_encoder (plain PyTorch) on the same export and the same
input files: slots and masks agree to <= 1e-5 (fp32, CPU). The exports are small random DINOv2 slot models
written by the Python package; interpolation off the stored grid, registers, both decoders, both numerics
presets and the image-resize rule are all exercised. Needs target/debug/spotlight (scripts/setup.sh builds it)."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from safetensors import safe_open
from safetensors.torch import load_file

import spotlight_encoder
from spotlight_encoder.config import (
    BackboneConfig, CorrectorConfig, DecoderConfig, FeatureMLPConfig, InputConfig, ModelConfig, PredictorConfig, SlotsConfig,
)
from spotlight_encoder.model import OCL, VIDEOSAUR

ROOT = Path(__file__).resolve().parents[2]
BIN = ROOT / "target" / "debug" / "spotlight"
TOL = 1e-5


def randomize(model: torch.nn.Module, seed: int) -> torch.nn.Module:
    """O(1) activations: fan-in scaled matrices, norms/LayerScale near 1, small biases and tokens."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            r = torch.randn(p.shape, generator=g)
            if p.dim() >= 2 and "pos_emb" not in name and "token" not in name and "initializer" not in name:
                p.copy_(r / p.shape[-1] ** 0.5 if p.dim() == 2 else r * 0.05)
            elif ("norm" in name and name.endswith("weight")) or "gamma" in name:
                p.copy_(1 + 0.1 * r)
            else:
                p.copy_(0.1 * r)
    return model.eval()


def video_config():
    return ModelConfig(
        backbone=BackboneConfig(embed_dim=32, depth=2, num_heads=2, pos_grid=3, num_register_tokens=4,
                                interpolation="antialias"),
        feature_mlp=FeatureMLPConfig(48),
        slots=SlotsConfig(num_slots=5, dim=16), corrector=CorrectorConfig(iters_first=3, iters=2),
        predictor=PredictorConfig(n_blocks=1, n_heads=2),
        decoder=DecoderConfig(kind="slot_mixer", hidden_dims=[40, 40], n_blocks=2, n_heads=2, feature_channels=32,
                              similarity_channels=True),
        input=InputConfig(resolution=[56, 56]), numerics=VIDEOSAUR)


def image_config():
    return ModelConfig(
        backbone=BackboneConfig(embed_dim=32, depth=2, num_heads=4, pos_grid=4, interpolation="official"),
        feature_mlp=FeatureMLPConfig(48), slots=SlotsConfig(num_slots=4, dim=24),
        corrector=CorrectorConfig(iters_first=3, iters=3, mlp_hidden=48), predictor=None,
        decoder=DecoderConfig(kind="mlp", hidden_dims=[64, 64], feature_channels=32, similarity_channels=False),
        input=InputConfig(resolution=[42, 42]), numerics=OCL)


def write_pngs(tmp: Path, n: int, h: int, w: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    paths = []
    for i in range(n):
        img = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
        img[h // 4 : h // 2, w // 3 : 2 * w // 3] = rng.integers(0, 256, size=3, dtype=np.uint8)  # a flat object
        paths.append(tmp / f"frame{i}.png")
        Image.fromarray(img).save(paths[-1])
    return paths


def read_pngs(paths) -> torch.Tensor:
    return torch.from_numpy(np.stack([np.asarray(Image.open(p).convert("RGB")) for p in paths]))  # (N, H, W, 3)


def rust_encode(checkpoint: Path, out: Path, *args) -> dict:
    done = subprocess.run([str(BIN), "encode", "--checkpoint", str(checkpoint), "--out", str(out), *map(str, args)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    with safe_open(str(out), framework="pt") as f:
        meta = json.loads(f.metadata()["metadata"])
    return {**load_file(str(out)), "meta": meta}


def assert_close(name, a, b):
    assert a.shape == b.shape, (name, a.shape, b.shape)
    err = (a - b).abs().max().item()
    assert err <= TOL, f"{name}: max abs error {err:.3g} > {TOL}"


def test_video_model_matches_rust(tmp_path):
    model = randomize(spotlight_encoder.SlotModel(video_config()), 21)
    export = spotlight_encoder.save(model, tmp_path / "export")
    frames = write_pngs(tmp_path, 3, 56, 56, seed=1)
    rust = rust_encode(export, tmp_path / "out.safetensors", "--video", *frames, "--num-slots", 4, "--seed", 5)
    assert rust["slots"].shape == (1, 3, 4, 16) and rust["masks"].shape == (1, 3, 4, 4, 4)
    loaded = spotlight_encoder.load(export)
    clip = read_pngs(frames).unsqueeze(0)  # (1, T, H, W, 3) uint8, channels-last
    ours = loaded.encode(clip, num_slots=4, noise=rust["init_noise"])
    assert_close("slots", ours.slots, rust["slots"])
    assert_close("masks", ours.masks, rust["masks"])
    with torch.no_grad():
        full = loaded(loaded.prepare(clip), noise=rust["init_noise"])
    assert_close("sa_masks", full["corrector_masks"].unflatten(-1, (4, 4)), rust["sa_masks"])
    assert rust["meta"]["num_slots"] == 4 and rust["meta"]["seed"] == 5


def test_image_model_with_resize_matches_rust(tmp_path):
    """Images of 50x64 px are resized + centre-cropped to 42x42 by both sides (short side, antialiased bicubic)."""
    model = randomize(spotlight_encoder.SlotModel(image_config()), 22)
    export = spotlight_encoder.save(model, tmp_path / "export")
    images = write_pngs(tmp_path, 2, 50, 64, seed=2)
    rust = rust_encode(export, tmp_path / "out.safetensors", "--images", *images, "--seed", 9,
                       "--overlays", tmp_path / "viz")
    assert rust["slots"].shape == (2, 1, 4, 24) and rust["masks"].shape == (2, 1, 4, 3, 3)
    ours = spotlight_encoder.load(export).encode(read_pngs(images), noise=rust["init_noise"])
    assert_close("slots", ours.slots, rust["slots"])
    assert_close("masks", ours.masks, rust["masks"])
    assert (tmp_path / "viz" / "encode.png").is_file()


def test_same_seed_same_slots_and_k_changes(tmp_path):
    model = randomize(spotlight_encoder.SlotModel(image_config()), 23)
    export = spotlight_encoder.save(model, tmp_path / "export")
    images = write_pngs(tmp_path, 1, 42, 42, seed=3)
    a = rust_encode(export, tmp_path / "a.safetensors", "--images", *images, "--seed", 1)
    b = rust_encode(export, tmp_path / "b.safetensors", "--images", *images, "--seed", 1)
    c = rust_encode(export, tmp_path / "c.safetensors", "--images", *images, "--seed", 1, "--num-slots", 9)
    assert torch.equal(a["slots"], b["slots"]) and torch.equal(a["init_noise"], b["init_noise"])
    assert c["slots"].shape == (1, 1, 9, 24)
    assert torch.allclose(c["masks"].sum(dim=2), torch.ones(1, 1, 3, 3), atol=1e-5)


@pytest.mark.parametrize("damage", ["version", "bytes"])
def test_rust_rejects_bad_exports(tmp_path, damage):
    export = spotlight_encoder.save(randomize(spotlight_encoder.SlotModel(image_config()), 24), tmp_path / "export")
    if damage == "version":
        doc = json.loads((export / "config.json").read_text())
        doc["format_version"] = 7
        (export / "config.json").write_text(json.dumps(doc))
        expect = "unknown format_version Some(7)"
    else:
        weights = export / "encoder.safetensors"
        data = bytearray(weights.read_bytes())
        data[100] ^= 0x55
        weights.write_bytes(bytes(data))
        expect = "sha256 mismatch"
    images = write_pngs(tmp_path, 1, 42, 42, seed=4)
    done = subprocess.run([str(BIN), "encode", "--checkpoint", str(export), "--out", str(tmp_path / "o.safetensors"),
                           "--images", *map(str, images)], capture_output=True, text=True)
    assert done.returncode != 0 and expect in done.stderr, done.stderr
    assert not (tmp_path / "o.safetensors").exists()


# --- a Rust training run: spotlight pretrain -> spotlight export -> Python ---------------------------------------

TINY_RUN = """
seed = 3
[data]
source = "synthetic"
[data.synthetic]
resolution = 32
clip_len = 3
batch_size = 2
[backbone]
kind = "color_patches"
patch = 8
dim = 24
[model]
num_slots = 4
slot_dim = 16
feature_mlp_hidden = 32
slot_mlp_hidden = 0
predictor_blocks = 1
heads = 2
decoder = "slot_mixer"
decoder_hidden = [32, 32]
allocator_blocks = 1
[loss]
similarity_weight = 0.1
[train]
steps = 2
log_every = 1
checkpoint_every = 2
"""


def run_cli(*args):
    done = subprocess.run([str(BIN), *map(str, args)], capture_output=True, text=True)
    assert done.returncode == 0, f"spotlight {args[0]}: {done.stderr}"
    return done.stdout


def test_rust_run_export_matches_python(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY_RUN)
    run_cli("pretrain", "--config", tmp_path / "tiny.toml", "--out", tmp_path / "run", "--steps", 2, "--device", "cpu")
    run_cli("export", "--checkpoint", tmp_path / "run", "--out", tmp_path / "export")
    export = tmp_path / "export"
    cfg, doc = spotlight_encoder.read_config(export)
    assert cfg.backbone.kind == "color_patches" and cfg.decoder.kind == "slot_mixer" and cfg.predictor is not None
    assert doc["training"]["steps"] == 2 and "training steps | 2" in (export / "README.md").read_text()
    frames = write_pngs(tmp_path, 3, 32, 32, seed=6)
    from_run = rust_encode(tmp_path / "run", tmp_path / "a.safetensors", "--video", *frames, "--seed", 2)
    from_export = rust_encode(export, tmp_path / "b.safetensors", "--video", *frames, "--seed", 2)
    for key in ("slots", "masks", "sa_masks", "init_noise"):
        assert torch.equal(from_run[key], from_export[key]), key
    ours = spotlight_encoder.load(export).encode(read_pngs(frames).unsqueeze(0), noise=from_export["init_noise"])
    assert_close("slots", ours.slots, from_export["slots"])
    assert_close("masks", ours.masks, from_export["masks"])
    # Refuses to overwrite an export unless asked.
    done = subprocess.run([str(BIN), "export", "--checkpoint", str(tmp_path / "run"), "--out", str(export)],
                          capture_output=True, text=True)
    assert done.returncode != 0 and "already exists" in done.stderr


DINOV2_RUN = """
seed = 4
[data.synthetic]
resolution = 70
clip_len = 2
batch_size = 2
[backbone]
kind = "dinov2"
weights = "{weights}"
[model]
num_slots = 3
slot_dim = 16
feature_mlp_hidden = 32
slot_mlp_hidden = 0
predictor_blocks = 1
heads = 2
decoder = "mlp"
decoder_hidden = [32]
[loss]
similarity_weight = 0.1
[train]
steps = 2
log_every = 1
checkpoint_every = 2
"""


def test_rust_dinov2_run_export_matches_python(tmp_path):
    """A tiny random DINOv2 (official keys, 2 blocks, D 64, stored 4x4 grid) as the live backbone of a Rust run at
    70 px (5x5 patches: the official +0.1 resampling rule), exported and reproduced by spotlight_encoder."""
    from safetensors.torch import save_file
    from spotlight_encoder.model import Dinov2

    dino = randomize(Dinov2(embed_dim=64, depth=2, num_heads=1, pos_grid=4, final_norm=True), 31)
    weights = tmp_path / "dinov2_tiny.safetensors"
    save_file({k: v.contiguous() for k, v in dino.state_dict().items()}, str(weights))
    (tmp_path / "dino.toml").write_text(DINOV2_RUN.format(weights=weights))
    run_cli("pretrain", "--config", tmp_path / "dino.toml", "--out", tmp_path / "run", "--device", "cpu")
    losses = [json.loads(l)["loss"] for l in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert len(losses) == 2 and all(np.isfinite(losses)), losses
    run_cli("export", "--checkpoint", tmp_path / "run", "--out", tmp_path / "export")
    export = tmp_path / "export"
    cfg, doc = spotlight_encoder.read_config(export)
    assert cfg.backbone.kind == "dinov2" and cfg.backbone.interpolation == "official" and cfg.backbone.pos_grid == 4
    assert doc["training"]["steps"] == 2
    frames = write_pngs(tmp_path, 2, 70, 70, seed=10)
    rust = rust_encode(export, tmp_path / "out.safetensors", "--video", *frames, "--seed", 4)
    assert rust["slots"].shape == (1, 2, 3, 16) and rust["masks"].shape == (1, 2, 3, 5, 5)
    loaded = spotlight_encoder.load(export)
    clip = read_pngs(frames).unsqueeze(0)
    ours = loaded.encode(clip, noise=rust["init_noise"])
    assert_close("slots", ours.slots, rust["slots"])
    assert_close("masks", ours.masks, rust["masks"])
    # The exported backbone is the file the run trained against (final norm dropped: features are pre-norm).
    tensors = load_file(str(export / "encoder.safetensors"))
    prefix = "encoder.backbone.model."
    for k, v in dino.state_dict().items():
        if not k.startswith("norm."):
            assert torch.equal(tensors[prefix + k], v), k


def test_converted_videosaur_checkpoint_runs_in_rust_with_videosaur_numerics(tmp_path):
    """A small model in videosaur's checkpoint layout (`.module.` wrappers, Lightning .ckpt) → convert_videosaur.py
    → `spotlight encode` agrees with the original PyTorch model it was built from."""
    from test_export_convert import Wrap, convert, lightning_ckpt

    model = randomize(spotlight_encoder.SlotModel(video_config()), 25)
    videosaur = torch.nn.Module()
    videosaur.initializer = model.initializer
    videosaur.encoder, videosaur.processor, videosaur.decoder = Wrap(model.encoder), Wrap(model.processor), Wrap(
        model.decoder)
    ckpt = lightning_ckpt(videosaur, tmp_path / "small_videosaur.ckpt")
    done = convert(ckpt, tmp_path / "export", "--backbone-heads", "2", "--predictor-heads", "2", "--allocator-heads", "2",
                   "--num-slots", "5")
    assert done.returncode == 0, done.stderr
    frames = write_pngs(tmp_path, 2, 56, 56, seed=7)
    rust = rust_encode(tmp_path / "export", tmp_path / "out.safetensors", "--video", *frames, "--seed", 8)
    ours = model.encode(read_pngs(frames).unsqueeze(0), noise=rust["init_noise"])
    assert_close("slots", ours.slots, rust["slots"])
    assert_close("masks", ours.masks, rust["masks"])
