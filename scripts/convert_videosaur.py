#!/usr/bin/env python
"""Convert a released videosaur / DINOSAUR-DINOv2 PyTorch-Lightning `.ckpt` into a Spotlight export directory
(encoder.safetensors + config.json + README.md) that `spotlight encode` and `spotlight_encoder.load` read with the
videosaur numerics.

    python scripts/convert_videosaur.py ytvis_dinov2.ckpt exports/videosaur_ytvis_dinov2
    python scripts/convert_videosaur.py coco_dinosaur_base14_dinov2.ckpt exports/dinosaur_coco --num-slots 7

Key mapping (model-spec.md §3.6): weights live in `checkpoint["state_dict"]`; video models wrap encoder, processor
and decoder in MapOverTime/ScanOverTime, so `encoder.module.X` -> `encoder.X`, `processor.module.X` ->
`processor.X`, `decoder.module.X` -> `decoder.X`; every other key (initializer.*, encoder.backbone.model.* with
official DINOv2 names, output_transform, corrector, predictor, decoder) keeps its name. Backbone `norm.*` and
`mask_token` (never in released files, unused by the feature path) are dropped.

What the weights cannot tell (number of slots, attention heads, iterations, input normalisation) comes from the
released configs' values (configs/videosaur/*.yml, configs/dinosaur/coco_base14_dinov2.yml) and can be overridden.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

import torch

from spotlight_encoder.config import (
    BackboneConfig, CorrectorConfig, DecoderConfig, ExportError, FeatureMLPConfig, InputConfig, ModelConfig,
    PredictorConfig, SlotsConfig,
)
from spotlight_encoder.encoder import SlotModel
from spotlight_encoder.export import load_state_strict, save, sha256_file
from spotlight_encoder.model import OCL, VIDEOSAUR

WRAPPED = re.compile(r"^(encoder|processor|decoder)\.module\.")
DROPPED = ("encoder.backbone.model.norm.weight", "encoder.backbone.model.norm.bias", "encoder.backbone.model.mask_token")


def read_checkpoint(path: Path, unsafe_pickle: bool) -> dict:
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=not unsafe_pickle)
    except Exception as e:  # pickle errors come in many types
        hint = "" if unsafe_pickle else " (if you trust the file, retry with --unsafe-pickle)"
        raise ExportError(f"{path}: cannot read checkpoint: {e}{hint}") from e
    state = ckpt.get("state_dict") if isinstance(ckpt, dict) else None
    if not isinstance(state, dict):
        raise ExportError(f"{path}: no 'state_dict' entry; not a PyTorch-Lightning checkpoint")
    return state


def map_keys(state: dict) -> dict:
    out = {}
    for key, value in state.items():
        new = WRAPPED.sub(r"\1.", key)
        if new in DROPPED:
            continue
        if new in out:
            raise ExportError(f"key {key!r} maps onto {new!r}, which is already present")
        out[new] = value
    return out


def _count(state: dict, prefix: str) -> int:
    pat = re.compile(re.escape(prefix) + r"(\d+)\.")
    return len({m.group(1) for k in state if (m := pat.match(k))})


def _shape(state: dict, key: str) -> tuple:
    if key not in state:
        raise ExportError(f"checkpoint has no {key!r}; not a videosaur/DINOSAUR DINOv2 model")
    return tuple(state[key].shape)


def infer_config(s: dict, args) -> ModelConfig:
    bb = "encoder.backbone.model."
    embed_dim = _shape(s, bb + "cls_token")[-1]
    n_pos = _shape(s, bb + "pos_embed")[1] - 1
    backbone = BackboneConfig(
        embed_dim=embed_dim, depth=_count(s, bb + "blocks."), num_heads=args.backbone_heads or embed_dim // 64,
        patch_size=_shape(s, bb + "patch_embed.proj.weight")[-1], pos_grid=math.isqrt(n_pos),
        num_register_tokens=_shape(s, bb + "register_tokens")[1] if bb + "register_tokens" in s else 0,
        layerscale=bb + "blocks.0.ls1.gamma" in s, interpolation=args.interpolation,
    )
    slot_dim = _shape(s, "encoder.output_transform.layers.3.weight")[0]
    video = any(k.startswith("processor.predictor.") for k in s)
    mlp_key = "processor.corrector.mlp.layers.1.weight"
    corrector = CorrectorConfig(iters_first=args.iters_first, iters=args.iters or (2 if video else 3),
                                mlp_hidden=_shape(s, mlp_key)[0] if mlp_key in s else None)
    predictor = None
    if video:
        predictor = PredictorConfig(n_blocks=_count(s, "processor.predictor.blocks."), n_heads=args.predictor_heads,
                                    hidden_dim=_shape(s, "processor.predictor.blocks.0.linear1.weight")[0])
    decoder, n_patches = None, None
    if "decoder.pos_emb" in s:
        pos = _shape(s, "decoder.pos_emb")
        n_patches = pos[-2]
        if len(pos) == 4:  # DINOSAUR MLPDecoder: pos_emb (1, 1, N, D), mlp.layers.{0,2,..}
            idx = sorted(int(m.group(1)) for k in s if (m := re.match(r"decoder\.mlp\.layers\.(\d+)\.weight", k)))
            hidden = [_shape(s, f"decoder.mlp.layers.{i}.weight")[0] for i in idx[:-1]]
            out = _shape(s, f"decoder.mlp.layers.{idx[-1]}.weight")[0] - 1
            decoder = DecoderConfig(kind="mlp", hidden_dims=hidden, feature_channels=out, similarity_channels=False)
        else:  # SlotMixer: channels = [features | similarity logits]; MOVi models predict similarities only
            idx = sorted(int(m.group(1)) for k in s if (m := re.match(r"decoder\.renderer\.layers\.(\d+)\.weight", k)))
            out = _shape(s, "decoder.output_transform.weight")[0]
            if out == embed_dim + n_patches:
                feat, sim = embed_dim, True
            elif out == n_patches:
                feat, sim = 0, True
            elif out == embed_dim:
                feat, sim = embed_dim, False
            else:
                raise ExportError(f"decoder.output_transform has {out} outputs; expected {embed_dim}, {n_patches} "
                                  f"or {embed_dim + n_patches} (features / similarities / both)")
            decoder = DecoderConfig(kind="slot_mixer", hidden_dims=[_shape(s, f"decoder.renderer.layers.{i}.weight")[0]
                                                                    for i in idx],
                                    n_blocks=_count(s, "decoder.allocator.blocks."), n_heads=args.allocator_heads,
                                    feature_channels=feat, similarity_channels=sim)
    if args.resolution:
        resolution = list(args.resolution)
    else:
        side = math.isqrt(n_patches) if n_patches else backbone.pos_grid
        resolution = [side * backbone.patch_size] * 2
    norm = InputConfig(resolution=resolution)
    if args.movi_normalization:  # configs/inference/movi_c.yml use_movi_normalization (spec §0 item 14)
        norm.mean, norm.std = [0.5] * 3, [0.5] * 3
    return ModelConfig(backbone=backbone, feature_mlp=FeatureMLPConfig(
        hidden_dim=_shape(s, "encoder.output_transform.layers.1.weight")[0]),
        slots=SlotsConfig(num_slots=args.num_slots, dim=slot_dim), corrector=corrector, predictor=predictor,
        decoder=decoder, input=norm, numerics=VIDEOSAUR if args.numerics == "videosaur" else OCL).validate()


def convert(ckpt: Path, out: Path, args) -> Path:
    state = map_keys(read_checkpoint(ckpt, args.unsafe_pickle))
    cfg = infer_config(state, args)
    model = SlotModel(cfg)
    load_state_strict(model, state, str(ckpt))
    digest = sha256_file(ckpt)
    training = {"name": args.name or ckpt.stem, "source": "videosaur checkpoint converted by convert_videosaur.py",
                "checkpoint": ckpt.name, "checkpoint_sha256": digest, "mixture": args.mixture, "steps": args.steps}
    return save(model, out, training=training, overwrite=args.overwrite)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", type=Path, help="Lightning .ckpt (videosaur or DINOSAUR-DINOv2)")
    p.add_argument("out", type=Path, help="export directory to write")
    p.add_argument("--num-slots", type=int, default=7, help="default K (released: ytvis 7, coco 7, movi_c 11)")
    p.add_argument("--iters-first", type=int, default=3, help="slot-attention iterations on frame 0")
    p.add_argument("--iters", type=int, default=None, help="iterations on later frames (default 2 video, 3 image)")
    p.add_argument("--predictor-heads", type=int, default=4)
    p.add_argument("--allocator-heads", type=int, default=4)
    p.add_argument("--backbone-heads", type=int, default=None, help="default embed_dim / 64 (DINOv2)")
    p.add_argument("--resolution", type=int, nargs=2, metavar=("H", "W"), help="default: decoder grid x patch")
    p.add_argument("--interpolation", choices=("antialias", "official", "bicubic"), default="antialias",
                   help="pos-embed resampling; videosaur used timm's antialiased rule")
    p.add_argument("--numerics", choices=("videosaur", "ocl"), default="videosaur")
    p.add_argument("--movi-normalization", action="store_true", help="mean = std = 0.5 instead of ImageNet")
    p.add_argument("--name", default=None)
    p.add_argument("--mixture", default="unknown", help="training data, for the model card")
    p.add_argument("--steps", default="unknown", help="training steps, for the model card")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--unsafe-pickle", action="store_true",
                   help="allow arbitrary pickled objects in the .ckpt (only for files you trust)")
    args = p.parse_args(argv)
    try:
        out = convert(args.checkpoint, args.out, args)
    except ExportError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
