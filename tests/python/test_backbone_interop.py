"""`spotlight embed` / `spotlight features` outputs read from plain Python (safetensors + json) and
checked against HF transformers `Dinov2Model` run here on the same pixels."""

import json
import os
import subprocess
import sys

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file

sys.path.insert(0, os.path.dirname(__file__))
import ref_backbone  # noqa: E402
import ref_backbone_shards  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BIN = os.path.join(ROOT, "target", "debug", "spotlight")


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    assert os.path.exists(BIN), f"{BIN} is missing: run scripts/setup.sh (cargo build --workspace --all-targets)"
    out = tmp_path_factory.mktemp("ref")
    torch.manual_seed(1)
    model = ref_backbone.hf_model(ref_backbone.CASES["swiglu"] | dict(swiglu=False))
    model.save_pretrained(out / "hf")
    return out, model


def run(*args):
    res = subprocess.run([BIN, *map(str, args)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return res.stdout


def test_embed_matches_hf_dinov2model(model_dir):
    out, model = model_dir
    sd = {k: v.detach() for k, v in model.state_dict().items()}
    official = ref_backbone.hf_to_official(sd, model.config.num_hidden_layers)
    refs = {}
    ref_backbone.write_images(out, official, model.config.num_attention_heads, refs)
    # HF's own interpolation (bicubic, no antialias) so HF's forward is the reference.
    feats = out / "feats.safetensors"
    run("embed", "--backbone", out / "hf", "--device", "cpu", "--interpolation", "bicubic", "--layer", "normed",
        "--out", feats, "--images", out / "img0.png", out / "img1.png")
    got = load_file(feats)
    with safe_open(feats, "pt") as f:
        meta = f.metadata()
    assert meta["layer"] == "normed" and meta["resolution"] == "224" and meta["interpolation"] == "bicubic"
    from PIL import Image
    import numpy as np

    x = torch.cat([ref_backbone.center_crop_input(torch.from_numpy(np.array(Image.open(out / f"img{i}.png"))), 224)
                   for i in range(2)])
    with torch.no_grad():
        hf = model(pixel_values=x).last_hidden_state
    assert got["features"].shape == (2, 256, model.config.hidden_size)
    assert (got["features"] - hf[:, 1:]).abs().max().item() < 1e-4
    assert (got["cls"] - hf[:, 0]).abs().max().item() < 1e-4


def test_feature_cache_is_plain_safetensors_and_json(model_dir, tmp_path):
    out, _ = model_dir
    shards = tmp_path / "shards"
    ref_backbone_shards.write(str(shards))
    cache = tmp_path / "cache"
    run("features", "--backbone", out / "hf", "--device", "cpu", "--shards", shards, "--out", cache,
        "--resolution", "28", "--dtype", "f16", "--camera", "wrist")
    manifest = json.loads((cache / "features.json").read_text())
    assert manifest["format"] == "spotlight-features" and manifest["grid"] == [2, 2]
    assert {c["camera"] for c in manifest["chunks"]} == {"wrist"}
    assert sum(c["frames"] for c in manifest["chunks"]) == manifest["frames"] == 20
    for c in manifest["chunks"]:
        t = load_file(cache / c["path"])
        n = c["frames"]
        assert t["features"].dtype == torch.float16 and t["features"].shape == (n, 4, manifest["embed_dim"])
        assert t["cls"].shape == (n, manifest["embed_dim"])
        want_ep = [e for e, k in c["episodes"] for _ in range(k)]
        want_fr = [f for _, k in c["episodes"] for f in range(k)]
        assert t["episode_index"].tolist() == want_ep and t["frame_index"].tolist() == want_fr
