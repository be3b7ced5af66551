"""PyTorch reference for `spotlight bench train`: the same model (the PyTorch twin, built like the parity
reference), batch shape, colour-patch features, losses, clipping and Adam, timed in eager mode.
Frames are `torch.rand` (the Rust side renders procedural clips; both are a small share of a step).
Prints one JSON line: {"steps_per_s", "clips_per_s"}."""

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
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0)
    a = ap.parse_args()
    if a.threads > 0:
        torch.set_num_threads(a.threads)
    cfg = json.loads(a.config_json)
    m, d, bb, loss = cfg["model"], cfg["data"]["synthetic"], cfg["backbone"], cfg["loss"]
    dev = torch.device("cuda" if a.device == "cuda" else "cpu")
    r, p = d["resolution"], bb["patch"]
    n = (r // p) ** 2
    sim = loss["similarity_weight"] > 0
    c = dict(m, feature_dim=bb["dim"], decoder=m["decoder"])
    numerics = M.Numerics(gru_hidden=m["gru_hidden"], attn_renorm=m["attn_renorm"],
                          transformer_scale=m["transformer_scale"], eps=m["attn_eps"])
    model = Slots(c, numerics, n, sim).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg["optim"]["lr"])
    proj = torch.randn(3, bb["dim"], device=dev) * bb["sigma"]
    phase = torch.rand(bb["dim"], device=dev) * 2 * math.pi
    b, t = d["batch_size"], d["clip_len"]

    def step():
        frames = torch.rand(b * t, 3, r, r, device=dev)
        tok = F.avg_pool2d(frames, p).flatten(2).transpose(1, 2)
        feats = (torch.cos(tok @ proj + phase) * math.sqrt(2 / bb["dim"])).reshape(b, t, n, -1)
        noise = torch.randn(b, m["num_slots"], m["slot_dim"], device=dev)
        _, _, recon, _ = model(feats, noise)
        l = loss["feature_weight"] * M.feature_mse(recon[..., : bb["dim"]], feats)
        if sim and t > 1:
            l = l + loss["similarity_weight"] * M.temporal_similarity_loss(recon[..., bb["dim"]: bb["dim"] + n], feats, loss["similarity_temperature"])
        opt.zero_grad()
        l.backward()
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
    print(json.dumps({"steps_per_s": a.steps / dt, "clips_per_s": a.steps * b / dt}))


if __name__ == "__main__":
    main()
