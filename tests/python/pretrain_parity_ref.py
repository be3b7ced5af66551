"""Reference outputs of the PyTorch twin (python/spotlight_encoder/model.py) for the Rust parity tests
(pretrain/src/model/parity.rs). Writes, per case, `<case>.weights.safetensors` (checkpoint key names)
and `<case>.io.safetensors` (inputs + expected outputs). Random weights: default init + N(0, 0.1) noise
so LayerNorm affines and biases are exercised."""

import argparse
import json
import os
import sys

import torch
from safetensors.torch import save_file
from torch import nn

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "python"))
from spotlight_encoder import model as M  # noqa: E402


def perturb(module, gen):
    with torch.no_grad():
        for p in module.parameters():
            p.add_(torch.randn(p.shape, generator=gen) * 0.1)


class Slots(nn.Module):
    """Container whose state_dict keys are the checkpoint keys."""

    def __init__(self, c, numerics, n_patches, sim):
        super().__init__()
        d = c["slot_dim"]
        self.initializer = M.RandomInit(c["num_slots"], d)
        self.encoder = M.FeatureEncoder(M.TwoLayerMLP(c["feature_dim"], c["feature_mlp_hidden"], d))
        corrector = M.SlotAttention(d, d, c["iters"], c["slot_mlp_hidden"] or None, numerics)
        predictor = M.TransformerEncoder(d, c["predictor_blocks"], c["heads"], numerics=numerics) if c["predictor_blocks"] else None
        self.processor = M.LatentProcessor(corrector, predictor, c["iters_first"])
        out = c["feature_dim"] + (n_patches if sim else 0)
        if c["decoder"] == "mlp":
            self.decoder = M.MLPDecoder(d, out, n_patches, c["decoder_hidden"])
        else:
            self.decoder = M.SlotMixerDecoder(d, out, n_patches, c["allocator_blocks"], c["heads"], c["decoder_hidden"], numerics)

    def forward(self, feats, noise):
        b, t, p, _ = feats.shape
        f = self.encoder.output_transform(feats)
        init = self.initializer(b, noise=noise)
        slots, sa_masks = self.processor(init, f)
        k = slots.shape[2]
        recon, masks = self.decoder(slots.reshape(b * t, k, -1))
        return slots, sa_masks, recon.reshape(b, t, p, -1), masks.reshape(b, t, k, p)


def case(name, c, numerics, out_dir, seed):
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    b, t, p = c["batch"], c["frames"], c["patches"]
    sim = c["similarity"]
    m = Slots(c, numerics, p, sim)
    perturb(m, gen)
    feats = torch.randn(b, t, p, c["feature_dim"], generator=gen)
    keys = torch.randn(b, t, p, c["key_dim"], generator=gen)
    noise = torch.randn(b, c["num_slots"], c["slot_dim"], generator=gen)
    with torch.no_grad():
        slots, sa_masks, recon, masks = m(feats, noise)
        mse = M.feature_mse(recon[..., : c["feature_dim"]], feats)
        io = dict(features=feats, keys=keys, noise=noise, slots=slots, sa_masks=sa_masks, recon=recon, masks=masks,
                  feature_mse=mse.reshape(1))
        if sim and t > 1:
            logits = recon[..., c["feature_dim"]: c["feature_dim"] + p]
            io["similarity_ce"] = M.temporal_similarity_loss(logits, keys, c["temperature"]).reshape(1)
            io["similarity_targets"] = M.temporal_similarity_target(keys, c["temperature"])
    save_file({k: v.contiguous() for k, v in m.state_dict().items()}, os.path.join(out_dir, f"{name}.weights.safetensors"))
    save_file({k: v.contiguous() for k, v in io.items()}, os.path.join(out_dir, f"{name}.io.safetensors"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--cases", required=True, help="JSON: {name: {config..., numerics: {...}}}")
    a = ap.parse_args()
    torch.set_num_threads(1)
    for i, (name, c) in enumerate(json.loads(a.cases).items()):
        case(name, c, M.Numerics(**c["numerics"]), a.out, seed=i + 1)


if __name__ == "__main__":
    main()
