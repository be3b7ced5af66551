"""`config.json` of an export: format version + the architecture needed to rebuild the model.

Parsing is strict: unknown keys, missing required keys and wrong types are errors naming the key path, so an
export from a newer Spotlight never loads into a silently different model.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any, Optional

from .model import Numerics

FORMAT = "spotlight-slot-encoder"
FORMAT_VERSION = 1
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class ExportError(ValueError):
    """An export directory that cannot be loaded (missing file, unknown version, bad config, key mismatch)."""


@dataclass
class BackboneConfig:
    """Frozen backbone: DINOv2 ViT (spec §1), or the trainer's `color_patches` stand-in (CPU tests/demos)."""

    kind: str = "dinov2"  # "dinov2" | "color_patches" (then only embed_dim = feature dim and patch_size matter)
    embed_dim: int = 768  # token width D (768 = ViT-B, 384 = ViT-S)
    depth: int = 12  # number of blocks; features = output of the last one, before the final norm
    num_heads: int = 12
    patch_size: int = 14
    pos_grid: int = 37  # side of the stored position-embedding grid (37 for the 518-px release)
    num_register_tokens: int = 0
    layerscale: bool = True  # ls1/ls2 (DINOv2); False for DINO v1
    # pos-embed resampling off the stored grid: "antialias" (timm/videosaur/_reg) | "official" (+0.1 offset,
    # hub models without registers) | "bicubic" (HF transformers 4.57 Dinov2Model)
    interpolation: str = "antialias"
    # "embedded": weights in encoder.safetensors under encoder.backbone.model.*; otherwise a path (relative to the
    # export dir) of a safetensors file with official DINOv2 key names, checked against `weights_sha256`.
    weights: str = "embedded"
    weights_sha256: Optional[str] = None
    # color_patches only: the Rust trainer redraws its map from (sigma, seed); Python uses the stored tensors.
    color_sigma: float = 4.0
    color_seed: int = 0
    color_chroma: bool = False  # the map takes rgb - mean(rgb) (hue/saturation only)


@dataclass
class FeatureMLPConfig:
    """`encoder.output_transform`: LN -> Linear(D, hidden) -> ReLU -> Linear(hidden, slots.dim)."""

    hidden_dim: int = 1536


@dataclass
class SlotsConfig:
    num_slots: int = 7  # default K; encode(num_slots=...) overrides it
    dim: int = 64  # slot dim Ds


@dataclass
class CorrectorConfig:
    """Slot attention."""

    iters_first: int = 3  # iterations on the first frame
    iters: int = 2  # iterations on later frames
    mlp_hidden: Optional[int] = None  # residual MLP hidden size (DINOSAUR: 4*Ds) or None


@dataclass
class PredictorConfig:
    """Transformer over the slots of frame t whose output initialises frame t+1."""

    n_blocks: int = 1
    n_heads: int = 4
    hidden_dim: Optional[int] = None  # None = 4 * slots.dim


@dataclass
class DecoderConfig:
    """Decoder; output channels = [feature_channels reconstructed features | P similarity logits if enabled]."""

    kind: str = "slot_mixer"  # "slot_mixer" (VideoSAUR) | "mlp" (DINOSAUR)
    hidden_dims: list = field(default_factory=lambda: [1024, 1024, 1024])  # renderer / MLP hidden sizes
    n_blocks: int = 3  # SlotMixer allocator blocks
    n_heads: int = 4  # SlotMixer allocator heads
    feature_channels: int = 768
    similarity_channels: bool = True


@dataclass
class InputConfig:
    resolution: list = field(default_factory=lambda: [518, 518])  # [H, W] fed to the backbone
    mean: list = field(default_factory=lambda: list(IMAGENET_MEAN))  # per-channel, on [0, 1] RGB
    std: list = field(default_factory=lambda: list(IMAGENET_STD))


@dataclass
class ModelConfig:
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    feature_mlp: FeatureMLPConfig = field(default_factory=FeatureMLPConfig)
    slots: SlotsConfig = field(default_factory=SlotsConfig)
    corrector: CorrectorConfig = field(default_factory=CorrectorConfig)
    predictor: Optional[PredictorConfig] = field(default_factory=PredictorConfig)  # None: image model
    decoder: Optional[DecoderConfig] = field(default_factory=DecoderConfig)  # None: no decoder exported
    input: InputConfig = field(default_factory=InputConfig)
    numerics: Numerics = field(default_factory=Numerics)

    @property
    def grid(self) -> tuple:
        h, w = self.input.resolution
        p = self.backbone.patch_size
        return h // p, w // p

    @property
    def n_patches(self) -> int:
        gh, gw = self.grid
        return gh * gw

    def validate(self) -> "ModelConfig":
        h, w = self.input.resolution
        p = self.backbone.patch_size
        if h % p or w % p or h <= 0 or w <= 0:
            raise ExportError(f"config: input.resolution {h}x{w} is not a positive multiple of patch_size {p}")
        if len(self.input.mean) != 3 or len(self.input.std) != 3:
            raise ExportError("config: input.mean and input.std must have 3 entries")
        if self.decoder is not None and self.decoder.kind not in ("slot_mixer", "mlp"):
            raise ExportError(f"config: decoder.kind = {self.decoder.kind!r}; expected 'slot_mixer' or 'mlp'")
        if self.backbone.interpolation not in ("antialias", "official", "bicubic"):
            raise ExportError(f"config: backbone.interpolation = {self.backbone.interpolation!r}; expected "
                              "'antialias', 'official' or 'bicubic'")
        if self.backbone.kind not in ("dinov2", "color_patches"):
            raise ExportError(f"config: backbone.kind = {self.backbone.kind!r}; expected 'dinov2' or 'color_patches'")
        return self


def to_dict(cfg: Any) -> Any:
    return dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else cfg


def from_dict(cls, data: Any, path: str = "model"):
    """Build dataclass `cls` from JSON data; unknown / missing keys and wrong types raise ExportError."""
    if not isinstance(data, dict):
        raise ExportError(f"config: {path} must be an object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ExportError(f"config: unknown key(s) {unknown} in {path}")
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = _convert(hints[name], value, f"{path}.{name}")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ExportError(f"config: {path}: {e}") from e


def _convert(hint, value, path):
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Union:  # Optional[X]
        if value is None:
            return None
        (hint,) = [a for a in args if a is not type(None)]
        return _convert(hint, value, path)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, path)
    if hint is bool:
        ok = isinstance(value, bool)
    elif hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif hint is str:
        ok = isinstance(value, str)
    elif hint is list:
        ok = isinstance(value, list)
    else:
        ok = True
    if not ok:
        raise ExportError(f"config: {path} = {value!r} is not a {getattr(hint, '__name__', hint)}")
    return float(value) if hint is float else value
