"""The whole pixels -> slots model built from a `ModelConfig`, and the `encode` entry point policies call."""

from __future__ import annotations

from typing import NamedTuple, Optional

import torch
import torch.nn.functional as F
from torch import nn

from .config import ExportError, ModelConfig
from .model import (
    ColorPatches,
    Dinov2,
    FeatureEncoder,
    LatentProcessor,
    MLPDecoder,
    RandomInit,
    SlotAttention,
    SlotMixerDecoder,
    TransformerEncoder,
    TwoLayerMLP,
    feature_mse,
    temporal_similarity_loss,
)


def fit(x: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(N, 3, h0, w0) in [0, 1] -> (N, 3, h, w), as pretrain/src/export/inputs.rs `fit`: square targets resize the
    short side to h (bicubic, antialiased; the long side truncated like torchvision) and crop the centre
    (videosaur's evaluation transform); other targets resize to exactly h x w. Results are clamped to [0, 1]."""
    h0, w0 = x.shape[-2:]
    if (h0, w0) == (h, w):
        return x
    if h != w:
        return F.interpolate(x, size=(h, w), mode="bicubic", align_corners=False, antialias=True).clamp(0.0, 1.0)
    th, tw = (h, int(h * w0 / h0)) if h0 <= w0 else (int(h * h0 / w0), h)
    if (th, tw) != (h0, w0):
        x = F.interpolate(x, size=(th, tw), mode="bicubic", align_corners=False, antialias=True)
    top, left = (th - h) // 2, (tw - h) // 2
    return x[..., top : top + h, left : left + h].clamp(0.0, 1.0)


class Encoded(NamedTuple):
    """slots (B, T, K, Ds); masks (B, T, K, h, w) on the patch grid (decoder masks when the export has a decoder,
    else slot-attention masks; each sums to 1 over K)."""

    slots: torch.Tensor
    masks: torch.Tensor


def build_modules(cfg: ModelConfig, with_backbone: bool = True) -> dict:
    """The four top-level children of SlotModel, built from the config."""
    b, s = cfg.backbone, cfg.slots
    backbone = None
    if with_backbone and b.kind == "color_patches":
        backbone = ColorPatches(b.patch_size, b.embed_dim, chroma=b.color_chroma)
    elif with_backbone:
        backbone = Dinov2(
            embed_dim=b.embed_dim, depth=b.depth, num_heads=b.num_heads, patch_size=b.patch_size,
            pos_grid=b.pos_grid, num_register_tokens=b.num_register_tokens, interpolation=b.interpolation,
            layerscale=b.layerscale,
        )
    encoder = FeatureEncoder(TwoLayerMLP(b.embed_dim, cfg.feature_mlp.hidden_dim, s.dim), backbone)
    corrector = SlotAttention(s.dim, s.dim, cfg.corrector.iters, cfg.corrector.mlp_hidden, cfg.numerics)
    predictor = None
    if cfg.predictor is not None:
        p = cfg.predictor
        predictor = TransformerEncoder(s.dim, p.n_blocks, p.n_heads, p.hidden_dim, cfg.numerics)
    decoder = None
    if cfg.decoder is not None:
        d = cfg.decoder
        out_dim = d.feature_channels + (cfg.n_patches if d.similarity_channels else 0)
        if d.kind == "mlp":
            decoder = MLPDecoder(s.dim, out_dim, cfg.n_patches, d.hidden_dims)
        else:
            decoder = SlotMixerDecoder(s.dim, out_dim, cfg.n_patches, d.n_blocks, d.n_heads, d.hidden_dims,
                                       cfg.numerics)
    return {
        "initializer": RandomInit(s.num_slots, s.dim),
        "encoder": encoder,
        "processor": LatentProcessor(corrector, predictor, cfg.corrector.iters_first),
        "decoder": decoder,
    }


class SlotModel(nn.Module):
    """pixels (or cached backbone features) -> slots, masks, reconstruction. Keys = the export's keys."""

    def __init__(self, cfg: ModelConfig, with_backbone: bool = True):
        super().__init__()
        self.cfg = cfg.validate()
        for name, module in build_modules(cfg, with_backbone).items():
            setattr(self, name, module)
        self.register_buffer("mean", torch.tensor(cfg.input.mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(cfg.input.std).view(1, 3, 1, 1), persistent=False)

    # -- preprocessing -----------------------------------------------------------------------------------------

    def prepare(self, images: torch.Tensor) -> torch.Tensor:
        """images or clips -> normalised float (B, T, 3, H, W) at the configured resolution.

        Accepts (3,H,W), (B,3,H,W) = B single images, (B,T,3,H,W) = clips; channels-last (..., H, W, 3) too.
        uint8 is scaled by 1/255, float is taken as [0, 1] RGB. Other sizes go through `fit` (the same rule as
        `spotlight encode`)."""
        x = images
        if x.dim() < 3 or x.dim() > 5:
            raise ValueError(f"images must have 3 to 5 dims (…, 3, H, W), got shape {tuple(x.shape)}")
        if x.shape[-3] != 3 and x.shape[-1] == 3:
            x = x.movedim(-1, -3)
        if x.shape[-3] != 3:
            raise ValueError(f"images must have 3 RGB channels, got shape {tuple(images.shape)}")
        while x.dim() < 5:
            x = x.unsqueeze(1) if x.dim() == 4 else x.unsqueeze(0)
        x = x.to(self.mean.device)
        x = x.float() / 255.0 if x.dtype == torch.uint8 else x.float()
        b, t = x.shape[:2]
        x = x.flatten(0, 1)
        h, w = self.cfg.input.resolution
        x = fit(x, h, w)
        x = (x - self.mean) / self.std
        return x.view(b, t, 3, h, w)

    # -- forward -----------------------------------------------------------------------------------------------

    def forward(self, pixels: torch.Tensor, num_slots: Optional[int] = None, noise=None, generator=None) -> dict:
        """pixels: normalised (B, T, 3, H, W) (see `prepare`). Returns a dict of every intermediate."""
        backbone = self.encoder.backbone
        if backbone is None:
            raise ExportError("this model has no backbone weights; call forward_features with cached features")
        b, t = pixels.shape[:2]
        out = backbone.model(pixels.flatten(0, 1))
        feats = out.features.unflatten(0, (b, t))
        return self.forward_features(feats, num_slots, noise, generator, keys=out.keys.unflatten(0, (b, t)))

    def forward_features(self, features: torch.Tensor, num_slots: Optional[int] = None, noise=None,
                         generator=None, keys: Optional[torch.Tensor] = None) -> dict:
        """features: backbone block-12 patch tokens (B, T, P, D) -> dict with
        init_slots (B, K, Ds), slots (B, T, K, Ds), corrector_masks (B, T, K, P), and when a decoder exists
        reconstruction (B, T, P, out) and decoder_masks (B, T, K, P)."""
        b, t = features.shape[:2]
        init = self.initializer(b, num_slots, noise=noise, generator=generator)
        projected = self.encoder.output_transform(features)
        slots, sa_masks = self.processor(init, projected)
        result = {"features": features, "keys": keys, "init_slots": init, "slots": slots, "corrector_masks": sa_masks}
        if self.decoder is not None:
            recon, dec_masks = self.decoder(slots.flatten(0, 1))
            result["reconstruction"] = recon.unflatten(0, (b, t))
            result["decoder_masks"] = dec_masks.unflatten(0, (b, t))
        return result

    def losses(self, out: dict, feature_weight: float = 1.0, similarity_weight: float = 0.0,
               temperature: float = 0.15, threshold: float = 0.0) -> dict:
        """Training losses from a forward dict. Decoder channels: [:feature_channels] reconstruct the backbone
        features (MSE), the next P channels are temporal-similarity logits (cross-entropy vs block-12 keys)."""
        d = self.cfg.decoder
        if d is None or "reconstruction" not in out:
            raise ValueError("losses need a decoder output")
        y, terms, total = out["reconstruction"], {}, 0.0
        if d.feature_channels and feature_weight:
            terms["feature_mse"] = feature_mse(y[..., : d.feature_channels], out["features"])
            total = total + feature_weight * terms["feature_mse"]
        if d.similarity_channels and similarity_weight:
            if out["keys"] is None or y.shape[1] < 2:
                raise ValueError("the similarity loss needs block-12 keys and clips of at least 2 frames")
            logits = y[..., d.feature_channels : d.feature_channels + self.cfg.n_patches]
            terms["similarity"] = temporal_similarity_loss(logits, out["keys"], temperature, threshold)
            total = total + similarity_weight * terms["similarity"]
        terms["total"] = total
        return terms

    @torch.no_grad()
    def encode(self, images: torch.Tensor, num_slots: Optional[int] = None, seed: int = 0,
               noise: Optional[torch.Tensor] = None) -> Encoded:
        """images or clips -> Encoded(slots (B, T, K, Ds), masks (B, T, K, h, w)).

        num_slots: K (default: the trained K). The initial slots are drawn with torch.Generator().manual_seed(seed)
        on CPU as randn(B, K, Ds), unless `noise` (B, K, Ds) is given."""
        pixels = self.prepare(images)
        gen = torch.Generator().manual_seed(seed)
        out = self.forward(pixels, num_slots, noise=noise, generator=gen)
        masks = out.get("decoder_masks", out["corrector_masks"])
        gh, gw = self.cfg.grid
        return Encoded(out["slots"], masks.unflatten(-1, (gh, gw)))
