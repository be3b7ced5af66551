"""videosaur / DINOSAUR checkpoint import: models whose state_dict equals the spec's key lists exactly are saved as
Lightning-style .ckpt files, converted by scripts/convert_videosaur.py, and loaded with spotlight_encoder.load."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

import spotlight_encoder
from spotlight_encoder.config import (
    BackboneConfig, CorrectorConfig, DecoderConfig, ExportError, InputConfig, ModelConfig, PredictorConfig,
    SlotsConfig,
)

ROOT = Path(__file__).resolve().parents[2]
KEYS = ROOT.parent / "shared" / "reference" / "model-keys"
SCRIPT = ROOT / "scripts" / "convert_videosaur.py"


def key_list(name: str) -> dict:
    out = {}
    for line in (KEYS / name).read_text().splitlines():
        key, shape = line.split("\t")[:2]
        out[key] = tuple(ast.literal_eval(shape))
    return out


class Wrap(nn.Module):
    """videosaur's MapOverTime / ScanOverTime: the wrapped module sits under `.module`."""

    def __init__(self, module):
        super().__init__()
        self.module = module


def randomized(model: nn.Module, seed: int) -> nn.Module:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.05)
    return model


def ytvis_dinov2_model():
    """configs/videosaur/ytvis_dinov2.yml: B/14 at 518, K=7, Ds=64, predictor 1 block, allocator 3, renderer 1024^3."""
    cfg = ModelConfig(
        backbone=BackboneConfig(interpolation="antialias"), slots=SlotsConfig(num_slots=7, dim=64),
        corrector=CorrectorConfig(iters_first=3, iters=2), predictor=PredictorConfig(n_blocks=1, n_heads=4),
        decoder=DecoderConfig(kind="slot_mixer", hidden_dims=[1024] * 3, n_blocks=3, feature_channels=768,
                              similarity_channels=True),
        input=InputConfig(resolution=[518, 518]))
    model = randomized(spotlight_encoder.SlotModel(cfg), 11).eval()
    videosaur = nn.Module()
    videosaur.initializer = model.initializer
    videosaur.encoder = Wrap(model.encoder)
    videosaur.processor = Wrap(model.processor)
    videosaur.decoder = Wrap(model.decoder)
    return model, videosaur


def dinosaur_coco_model():
    """configs/dinosaur/coco_base14_dinov2.yml: 224 px (16x16), K=7, Ds=256, SA MLP 1024, MLP decoder 2048^3."""
    cfg = ModelConfig(
        backbone=BackboneConfig(interpolation="antialias"), slots=SlotsConfig(num_slots=7, dim=256),
        corrector=CorrectorConfig(iters_first=3, iters=3, mlp_hidden=1024), predictor=None,
        decoder=DecoderConfig(kind="mlp", hidden_dims=[2048] * 3, feature_channels=768, similarity_channels=False),
        input=InputConfig(resolution=[224, 224]))
    model = randomized(spotlight_encoder.SlotModel(cfg), 12).eval()
    return model, model


def lightning_ckpt(module: nn.Module, path: Path) -> Path:
    torch.save({"epoch": 3, "global_step": 1200, "pytorch-lightning_version": "1.8.6",
                "state_dict": module.state_dict(), "optimizer_states": [], "lr_schedulers": [], "callbacks": {},
                "hyper_parameters": {"note": "written by test_export_convert"}}, path)
    return path


# A tiny video model (ViT with 2 blocks of width 32 at 56x42 px) for the error-path tests.
SMALL = ModelConfig(backbone=BackboneConfig(embed_dim=32, depth=2, num_heads=2, pos_grid=4),
                    slots=SlotsConfig(num_slots=3, dim=16), predictor=PredictorConfig(n_heads=2),
                    decoder=DecoderConfig(hidden_dims=[32], n_blocks=1, n_heads=2, feature_channels=32),
                    input=InputConfig(resolution=[56, 42]))


def convert(ckpt: Path, out: Path, *extra) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), str(ckpt), str(out), *extra], capture_output=True, text=True)


@pytest.mark.parametrize("builder,keys", [(ytvis_dinov2_model, "keys_videosaur_ytvis_dinov2.txt"),
                                          (dinosaur_coco_model, "keys_dinosaur_coco_base14_dinov2.txt")])
def test_reference_modules_have_exactly_the_released_keys(builder, keys):
    _, released_layout = builder()
    ours = {k: tuple(v.shape) for k, v in released_layout.state_dict().items()}
    assert ours == key_list(keys)


@pytest.fixture(scope="module")
def ytvis(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ytvis")
    model, videosaur = ytvis_dinov2_model()
    ckpt = lightning_ckpt(videosaur, tmp / "ytvis_dinov2.ckpt")
    done = convert(ckpt, tmp / "export", "--mixture", "YT-VIS 2021", "--steps", "100000")
    assert done.returncode == 0, done.stderr
    return model, tmp / "export"


def test_converted_ytvis_loads_with_videosaur_numerics(ytvis):
    model, export = ytvis
    loaded = spotlight_encoder.load(export)
    cfg = loaded.cfg
    assert (cfg.slots.num_slots, cfg.slots.dim, cfg.corrector.iters_first, cfg.corrector.iters) == (7, 64, 3, 2)
    assert cfg.input.resolution == [518, 518] and cfg.backbone.interpolation == "antialias"
    assert (cfg.numerics.gru_hidden, cfg.numerics.transformer_scale) == ("normed", "videosaur")
    assert (cfg.decoder.kind, cfg.decoder.feature_channels, cfg.decoder.similarity_channels) == ("slot_mixer", 768, True)
    ref = model.state_dict()
    got = loaded.state_dict()
    assert got.keys() == ref.keys() and all(torch.equal(got[k], ref[k]) for k in ref)
    # A 2-frame clip (predictor used) with K changed at call time; same seed -> same initial slots -> same output.
    clip = torch.randint(0, 256, (1, 2, 3, 518, 518), dtype=torch.uint8)
    slots, masks = loaded.encode(clip, num_slots=4, seed=3)
    assert slots.shape == (1, 2, 4, 64) and masks.shape == (1, 2, 4, 37, 37)
    assert torch.allclose(masks.sum(dim=2), torch.ones(1, 2, 37, 37), atol=1e-5)
    with torch.no_grad():
        ref_out = model(model.prepare(clip), num_slots=4, generator=torch.Generator().manual_seed(3))
    assert (slots - ref_out["slots"]).abs().max() < 1e-6
    card = (export / "README.md").read_text()
    assert "YT-VIS 2021" in card and "100000" in card


def test_converted_dinosaur_coco_loads(tmp_path):
    model, _ = dinosaur_coco_model()
    done = convert(lightning_ckpt(model, tmp_path / "coco.ckpt"), tmp_path / "export")
    assert done.returncode == 0, done.stderr
    loaded = spotlight_encoder.load(tmp_path / "export")
    cfg = loaded.cfg
    assert cfg.predictor is None and cfg.corrector.mlp_hidden == 1024 and cfg.input.resolution == [224, 224]
    assert (cfg.decoder.kind, cfg.decoder.hidden_dims, cfg.decoder.feature_channels) == ("mlp", [2048] * 3, 768)
    images = torch.rand(2, 224, 224, 3)  # channels-last float images
    slots, masks = loaded.encode(images, noise=torch.zeros(2, 7, 256))
    with torch.no_grad():
        ref = model(model.prepare(images), noise=torch.zeros(2, 7, 256))
    assert slots.shape == (2, 1, 7, 256) and masks.shape == (2, 1, 7, 16, 16)
    assert (slots - ref["slots"]).abs().max() < 1e-6
    assert (masks.flatten(-2) - ref["decoder_masks"]).abs().max() < 1e-6


def test_conversion_errors_are_clear(tmp_path):
    torch.save({"weights": {}}, tmp_path / "bad.ckpt")
    done = convert(tmp_path / "bad.ckpt", tmp_path / "out1")
    assert done.returncode == 1 and "no 'state_dict'" in done.stderr
    state = randomized(spotlight_encoder.SlotModel(SMALL), 15).state_dict()
    state["decoder.extra"] = torch.zeros(3)
    del state["processor.corrector.to_q.weight"]
    torch.save({"state_dict": state}, tmp_path / "odd.ckpt")
    done = convert(tmp_path / "odd.ckpt", tmp_path / "out2")
    assert done.returncode == 1
    assert "missing (1): processor.corrector.to_q.weight" in done.stderr
    assert "unexpected (1): decoder.extra" in done.stderr
    assert not (tmp_path / "out2").exists()


# --- loading errors ---------------------------------------------------------------------------------------------


def small_export(tmp_path: Path) -> Path:
    return spotlight_encoder.save(randomized(spotlight_encoder.SlotModel(SMALL), 13), tmp_path / "export")


def test_roundtrip_and_missing_decoder(tmp_path):
    model = randomized(spotlight_encoder.SlotModel(SMALL), 14).eval()
    x = torch.rand(2, 3, 3, 56, 42)
    full = spotlight_encoder.load(spotlight_encoder.save(model, tmp_path / "a"))
    lean = spotlight_encoder.load(spotlight_encoder.save(model, tmp_path / "b", include_decoder=False))
    assert lean.decoder is None
    ref = model.encode(x, seed=1)
    assert torch.equal(full.encode(x, seed=1).masks, ref.masks)
    with torch.no_grad():
        sa = model(model.prepare(x), generator=torch.Generator().manual_seed(1))["corrector_masks"]
    assert torch.equal(lean.encode(x, seed=1).masks.flatten(-2), sa)  # no decoder: slot-attention masks
    assert not list(tmp_path.glob(".*tmp*"))


def test_unknown_version_and_config_keys(tmp_path):
    export = small_export(tmp_path)
    doc = json.loads((export / "config.json").read_text())
    doc["format_version"] = 2
    (export / "config.json").write_text(json.dumps(doc))
    with pytest.raises(ExportError, match="unknown format_version 2"):
        spotlight_encoder.load(export)
    doc["format_version"] = 1
    doc["model"]["slots"]["heads"] = 4
    (export / "config.json").write_text(json.dumps(doc))
    with pytest.raises(ExportError, match=r"unknown key\(s\) \['heads'\] in model.slots"):
        spotlight_encoder.load(export)
    doc["model"]["slots"] = {"num_slots": "7"}
    (export / "config.json").write_text(json.dumps(doc))
    with pytest.raises(ExportError, match="model.slots.num_slots = '7' is not a int"):
        spotlight_encoder.load(export)


def test_corrupted_weights_are_rejected(tmp_path):
    export = small_export(tmp_path)
    weights = export / "encoder.safetensors"
    data = bytearray(weights.read_bytes())
    data[-5] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(ExportError, match="sha256 mismatch"):
        spotlight_encoder.load(export)
    weights.write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(ExportError, match="truncated"):
        spotlight_encoder.load(export)
    doc = json.loads((export / "config.json").read_text())
    del doc["files"]  # without checksums the safetensors reader itself must catch the truncation
    (export / "config.json").write_text(json.dumps(doc))
    with pytest.raises(ExportError, match="not a readable safetensors file"):
        spotlight_encoder.load(export)
