"""Export directory I/O (format version 1, see docs/export.md):

    <dir>/encoder.safetensors   weights, keys = SlotModel state_dict keys; header metadata carries the format
    <dir>/config.json           {"format", "format_version", "model": ModelConfig, "files": {name: sha256, bytes},
                                 "training": free-form provenance}
    <dir>/README.md             model card

`load` is strict: unknown format/version, a checksum mismatch, a truncated file, and any missing, unexpected or
mis-shaped tensor are errors that name the file and the keys.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Optional, Union

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from .config import FORMAT, FORMAT_VERSION, ExportError, ModelConfig, from_dict, to_dict
from .encoder import SlotModel

WEIGHTS = "encoder.safetensors"
CONFIG = "config.json"
CARD = "README.md"
BACKBONE_PREFIX = "encoder.backbone.model."


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    return h.hexdigest()


def read_config(export_dir: Union[str, Path]) -> tuple:
    """-> (ModelConfig, the whole config.json dict). Checks format name and version."""
    path = Path(export_dir) / CONFIG
    if not path.is_file():
        raise ExportError(f"{path}: missing; not a Spotlight export directory")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ExportError(f"{path}: not valid JSON: {e}") from e
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else None
        raise ExportError(f"{path}: format is {found!r}, expected {FORMAT!r}")
    version = doc.get("format_version")
    if version != FORMAT_VERSION:
        raise ExportError(f"{path}: unknown format_version {version!r}; this spotlight_encoder reads version "
                          f"{FORMAT_VERSION} (upgrade the package for newer exports)")
    try:
        cfg = from_dict(ModelConfig, doc.get("model"), "model").validate()
    except ExportError as e:
        raise ExportError(f"{path}: {e}") from e
    return cfg, doc


def _read_tensors(path: Path, expected_version: int) -> dict:
    if not path.is_file():
        raise ExportError(f"{path}: missing")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, RuntimeError) as e:
        raise ExportError(f"{path}: not a readable safetensors file ({e})") from e
    if "format_version" in meta and meta["format_version"] != str(expected_version):
        raise ExportError(f"{path}: header format_version {meta['format_version']!r} != config.json's "
                          f"{expected_version}")
    return tensors


def _check_files(export_dir: Path, doc: dict) -> None:
    files = doc.get("files", {})
    if not isinstance(files, dict):
        raise ExportError(f"{export_dir / CONFIG}: 'files' must be an object")
    for name, info in files.items():
        path = export_dir / name
        if not path.is_file():
            raise ExportError(f"{path}: listed in config.json but missing")
        size = path.stat().st_size
        if "bytes" in info and size != info["bytes"]:
            raise ExportError(f"{path}: {size} bytes, config.json says {info['bytes']} (truncated or replaced)")
        if "sha256" in info and sha256_file(path) != info["sha256"]:
            raise ExportError(f"{path}: sha256 mismatch with config.json (file corrupted or replaced)")


def _load_backbone(export_dir: Path, cfg: ModelConfig) -> dict:
    """Backbone stored outside the export: a safetensors with official DINOv2 key names."""
    ref = Path(cfg.backbone.weights)
    path = ref if ref.is_absolute() else export_dir / ref
    if cfg.backbone.weights_sha256 and path.is_file() and sha256_file(path) != cfg.backbone.weights_sha256:
        raise ExportError(f"{path}: backbone weights sha256 differs from config.json backbone.weights_sha256")
    tensors = _read_tensors(path, FORMAT_VERSION)
    # Official hub files also hold the final norm and mask token, which the feature path never uses.
    return {BACKBONE_PREFIX + k: v for k, v in tensors.items() if k not in ("norm.weight", "norm.bias", "mask_token")}


def load_state_strict(model: torch.nn.Module, tensors: dict, source: str) -> None:
    """load_state_dict with an error that lists every missing / unexpected / mis-shaped key."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    shapes = sorted(f"{k}: file {tuple(tensors[k].shape)} vs model {tuple(expected[k].shape)}"
                    for k in set(expected) & set(tensors) if tensors[k].shape != expected[k].shape)
    if missing or unexpected or shapes:
        parts = []
        for label, keys in (("missing", missing), ("unexpected", unexpected), ("shape mismatch", shapes)):
            if keys:
                shown = ", ".join(keys[:20]) + (f", … ({len(keys) - 20} more)" if len(keys) > 20 else "")
                parts.append(f"{label} ({len(keys)}): {shown}")
        raise ExportError(f"{source}: weights do not match config.json: " + "; ".join(parts))
    model.load_state_dict({k: v.to(expected[k].dtype) for k, v in tensors.items()}, strict=True)


def load(export_dir: Union[str, Path], device: Union[str, torch.device] = "cpu") -> SlotModel:
    """Load an export directory into an eval-mode SlotModel (strict key matching)."""
    export_dir = Path(export_dir)
    cfg, doc = read_config(export_dir)
    _check_files(export_dir, doc)
    tensors = _read_tensors(export_dir / WEIGHTS, FORMAT_VERSION)
    if cfg.backbone.weights != "embedded":
        tensors.update(_load_backbone(export_dir, cfg))
    model = SlotModel(cfg)
    load_state_strict(model, tensors, str(export_dir / WEIGHTS))
    return model.to(device).eval()


def render_card(cfg: ModelConfig, training: dict) -> str:
    """README.md model card: what it is, what it was trained on, how well it does, how to use it."""
    t = training or {}
    lines = [f"# {t.get('name', 'Spotlight slot encoder')}", "",
             "Frozen DINOv2 features -> slot attention"
             + (" with a temporal predictor (VideoSAUR-style)" if cfg.predictor else " (DINOSAUR-style)")
             + f"; K = {cfg.slots.num_slots} slots of dim {cfg.slots.dim} (K can be changed at call time).", "",
             "| | |", "|---|---|",
             f"| input | {cfg.input.resolution[0]}x{cfg.input.resolution[1]} RGB, mean {cfg.input.mean}, "
             f"std {cfg.input.std} |",
             f"| backbone | DINOv2 D={cfg.backbone.embed_dim}, {cfg.backbone.depth} blocks, patch "
             f"{cfg.backbone.patch_size}, pos-embed interpolation `{cfg.backbone.interpolation}` |",
             f"| slot attention | {cfg.corrector.iters_first} iterations on frame 0, {cfg.corrector.iters} after |",
             f"| decoder | {cfg.decoder.kind if cfg.decoder else 'not exported'} |",
             f"| numerics | {to_dict(cfg.numerics)} |",
             f"| training data | {t.get('mixture', 'unknown')} |",
             f"| training steps | {t.get('steps', 'unknown')} |"]
    for k, v in (t.get("metrics") or {}).items():
        lines.append(f"| {k} | {v} |")
    lines += ["", "```python", "import spotlight_encoder",
              "slots, masks = spotlight_encoder.load(\"<this dir>\").encode(frames)  # (B,T,K,D), (B,T,K,h,w)",
              "```", ""]
    return "\n".join(lines)


def save(model: SlotModel, out_dir: Union[str, Path], training: Optional[dict] = None,
         include_decoder: bool = True, overwrite: bool = False) -> Path:
    """Write an export directory atomically (a temp directory renamed into place)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise ExportError(f"{out_dir}: already exists (pass overwrite=True)")
    cfg = model.cfg
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    if not include_decoder:
        state = {k: v for k, v in state.items() if not k.startswith("decoder.")}
        cfg = dataclasses.replace(cfg, decoder=None)
    if cfg.backbone.weights != "embedded":
        state = {k: v for k, v in state.items() if not k.startswith(BACKBONE_PREFIX)}
    tmp = out_dir.with_name(f".{out_dir.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        save_file(state, str(tmp / WEIGHTS), metadata={"format": FORMAT, "format_version": str(FORMAT_VERSION)})
        doc = {"format": FORMAT, "format_version": FORMAT_VERSION, "model": to_dict(cfg),
               "files": {WEIGHTS: {"sha256": sha256_file(tmp / WEIGHTS), "bytes": (tmp / WEIGHTS).stat().st_size}},
               "training": training or {}}
        (tmp / CONFIG).write_text(json.dumps(doc, indent=2) + "\n")
        (tmp / CARD).write_text(render_card(cfg, training or {}))
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
