"""PyTorch reference for `spotlight bench train`: the same model (the PyTorch twin, built like the parity
reference), batch shape, frozen features, losses, clipping and Adam, timed in eager mode.

The Rust side passes the step's shapes (`--shape-json`, from `pretrain::train::bench`): the backbone is the
colour-patch map, a DINOv2 of the same architecture (random weights: timing only; no_grad, bf16 autocast when
the run is bf16), or `cache` (precomputed features: the slot model's step alone). Frames are `torch.rand`
(data loading is a small share of a step). Prints one JSON line: {"steps_per_s", "clips_per_s"}."""

import argparse
import json
import math
import os
import sys
import time

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(__file__))
from pretrain_parity_ref import Slots  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "python"))
from spotlight_encoder import model as M  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config-json", required=True)
    ap.add_argument("--shape-json", required=True)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0)
    a = ap.parse_args()
    if a.threads > 0:
        torch.set_num_threads(a.threads)
    cfg, shape = json.loads(a.config_json), json.loads(a.shape_json)
    m, bb, loss = cfg["model"], shape["backbone"], cfg["loss"]
    dev = torch.device("cuda" if a.device == "cuda" else "cpu")
    h, w, dim = shape["height"], shape["width"], shape["feature_dim"]
    n = shape["grid"][0] * shape["grid"][1]
    b, t, accum = shape["batch_size"], shape["clip_len"], shape["grad_accum"]
    bf16 = shape["precision"] == "bf16" and dev.type == "cuda"
    sim = loss["similarity_weight"] > 0
    c = dict(m, feature_dim=dim, decoder=m["decoder"])
    numerics = M.Numerics(gru_hidden=m["gru_hidden"], attn_renorm=m["attn_renorm"],
                          transformer_scale=m["transformer_scale"], eps=m["attn_eps"])
    model = Slots(c, numerics, n, sim).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg["optim"]["lr"])
    if bb["kind"] == "color_patches":
        p = bb["patch"]
        proj = torch.randn(3, dim, device=dev) * bb["sigma"]
        phase = torch.rand(dim, device=dev) * 2 * math.pi

        def features(frames):
            tok = F.avg_pool2d(frames, p).flatten(2).transpose(1, 2)
            if bb["chroma"]:
                tok = tok - tok.mean(dim=-1, keepdim=True)
            return torch.cos(tok @ proj + phase) * math.sqrt(2 / dim), None
    elif bb["kind"] == "dinov2":
        vit = M.Dinov2(embed_dim=bb["embed_dim"], depth=bb["depth"], num_heads=bb["num_heads"], patch_size=bb["patch"],
                       pos_grid=bb["pos_grid"], num_register_tokens=bb["registers"], interpolation="antialias").to(dev).eval()
        if bf16:
            vit = vit.to(torch.bfloat16)

        def features(frames):
            with torch.no_grad():
                out = vit(frames.to(torch.bfloat16) if bf16 else frames)
            return out.features.float(), out.keys.float()
    else:  # precomputed features (the trainer's feature cache): one fixed random batch
        cached = torch.randn(b * t, n, dim, device=dev)

        def features(frames):
            return cached, cached

    def step():
        opt.zero_grad()
        for _ in range(accum):
            frames = torch.rand(b * t, 3, h, w, device=dev) if bb["kind"] != "cache" else None
            tokens, keys = features(frames)
            feats = tokens.reshape(b, t, n, -1)
            keys = feats if keys is None else keys.reshape(b, t, n, -1)
            noise = torch.randn(b, m["num_slots"], m["slot_dim"], device=dev)
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=bf16):
                _, _, recon, _ = model(feats, noise)
            recon = recon.float()
            l = loss["feature_weight"] * M.feature_mse(recon[..., :dim], feats)
            if sim and t > 1:
                l = l + loss["similarity_weight"] * M.temporal_similarity_loss(recon[..., dim: dim + n], keys, loss["similarity_temperature"])
            (l / accum).backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg["optim"]["grad_clip"])
        opt.step()

    for _ in range(3):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(a.steps):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    dt = time.perf_counter() - t0
    print(json.dumps({"steps_per_s": a.steps / dt, "clips_per_s": a.steps * b * accum / dt}))


if __name__ == "__main__":
    main()
