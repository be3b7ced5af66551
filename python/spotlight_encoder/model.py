"""The Spotlight slot model in plain PyTorch, written from `shared/reference/model-spec.md`.

Module tree = checkpoint key tree = videosaur's key tree without the `.module.` wrappers:

    initializer.{mean, log_std}                         RandomInit
    encoder.backbone.model.*                            DINOv2 (official key names)
    encoder.output_transform.layers.{0,1,3}             feature MLP (LN -> Linear -> ReLU -> Linear)
    processor.corrector.*                               SlotAttention (to_q/k/v, gru, norms, optional mlp)
    processor.predictor.blocks.N.*                      TransformerEncoder (videosaur only)
    decoder.*                                           MLPDecoder (DINOSAUR) or SlotMixerDecoder (VideoSAUR)

Every module is constructible on its own with a few integers, so the Rust port can be checked module by module.
Where the ocl/DINOSAUR and videosaur code bases compute differently, `Numerics` selects the behaviour
(spec §0 items 5-7); `VIDEOSAUR` and `OCL` are the two presets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import torch
import torch.nn.functional as F
from torch import nn

# LayerNorm eps: DINOv2 uses 1e-6 everywhere (spec §1.1); the slot model uses PyTorch's default 1e-5 (spec §3.3).
BACKBONE_LN_EPS = 1e-6
LN_EPS = 1e-5


def _check_choice(name: str, value: str, choices: Sequence[str]) -> None:
    if value not in choices:
        raise ValueError(f"numerics.{name} = {value!r}; expected one of {list(choices)}")


@dataclass(frozen=True)
class Numerics:
    """The places where ocl/DINOSAUR and videosaur numerics differ.

    gru_hidden: "normed"   GRU hidden state = LayerNorm-ed slots (videosaur, groupers.py `step`), or
                "raw"      the un-normalised previous slots (ocl/DINOSAUR, SAVi).
    attn_renorm: "add_eps" slot-attention weights renormalised over inputs as (A + eps) / sum(A + eps)
                           (ocl and videosaur), or
                 "div_eps" A / (sum(A) + eps) (SAVi).
    transformer_scale: "videosaur"  predictor / SlotMixer-allocator attention logits MULTIPLIED by sqrt(head_dim)
                                    (videosaur networks.py `q / self.scale`, a quirk released weights depend on), or
                       "standard"   divided by sqrt(head_dim).
    eps: the renormalisation epsilon (1e-8 in all code bases).
    """

    gru_hidden: str = "normed"
    attn_renorm: str = "add_eps"
    transformer_scale: str = "videosaur"
    eps: float = 1e-8

    def __post_init__(self):
        _check_choice("gru_hidden", self.gru_hidden, ("normed", "raw"))
        _check_choice("attn_renorm", self.attn_renorm, ("add_eps", "div_eps"))
        _check_choice("transformer_scale", self.transformer_scale, ("videosaur", "standard"))


VIDEOSAUR = Numerics(gru_hidden="normed", attn_renorm="add_eps", transformer_scale="videosaur")
OCL = Numerics(gru_hidden="raw", attn_renorm="add_eps", transformer_scale="standard")


# ---------------------------------------------------------------------------------------------------------------
# DINOv2 backbone (spec §1). Key names = official torch-hub checkpoint; no `norm`/`mask_token` unless asked for,
# because videosaur checkpoints carry neither (the feature is the block-12 output BEFORE the final norm).


class LayerScale(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(dim))

    def forward(self, x):
        return x * self.gamma


class DinoAttention(nn.Module):
    """timm/DINOv2 attention: qkv rows [0:D]=Q, [D:2D]=K, [2D:3D]=V, head h at rows h*hd:(h+1)*hd of each."""

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x):
        return self.attend(self.qkv(x))

    def attend(self, qkv):
        b, n, three_d = qkv.shape
        d = three_d // 3
        q, k, v = qkv.reshape(b, n, 3, self.num_heads, d // self.num_heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class DinoMlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))  # exact erf GELU


class DinoBlock(nn.Module):
    def __init__(self, dim: int, num_heads: int, mlp_ratio: float = 4.0, layerscale: bool = True):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=BACKBONE_LN_EPS)
        self.attn = DinoAttention(dim, num_heads)
        self.ls1 = LayerScale(dim) if layerscale else nn.Identity()
        self.norm2 = nn.LayerNorm(dim, eps=BACKBONE_LN_EPS)
        self.mlp = DinoMlp(dim, int(dim * mlp_ratio))
        self.ls2 = LayerScale(dim) if layerscale else nn.Identity()

    def forward(self, x, return_keys: bool = False):
        qkv = self.attn.qkv(self.norm1(x))
        x = x + self.ls1(self.attn.attend(qkv))
        x = x + self.ls2(self.mlp(self.norm2(x)))
        if return_keys:
            d = x.shape[-1]
            return x, qkv[..., d : 2 * d]  # keys of all heads, head-major, bias included (spec §0 item 3)
        return x


INTERPOLATIONS = ("official", "antialias", "bicubic")


def interpolate_pos_embed(patch_pos: torch.Tensor, n_h: int, n_w: int, rule: str) -> torch.Tensor:
    """Resample a square (1, M*M, D) patch position table to (1, n_h*n_w, D) (spec §1.3).

    rule "official":  official DINOv2 without registers: bicubic, scale_factor=((n+0.1)/M), no antialias.
    rule "antialias": timm / videosaur / official `_reg`: bicubic, size=(n_h, n_w), antialias on.
    rule "bicubic":   HF transformers 4.57 `Dinov2Model`: bicubic, size=(n_h, n_w), no antialias, no offset.
    Equal grids are returned unchanged under every rule (the resampling is the identity there).
    """
    if rule not in INTERPOLATIONS:
        raise ValueError(f"interpolation = {rule!r}; expected one of {list(INTERPOLATIONS)}")
    n, d = patch_pos.shape[1], patch_pos.shape[2]
    m = math.isqrt(n)
    if m * m != n:
        raise ValueError(f"pos_embed has {n} patch rows, not a square grid")
    if (n_h, n_w) == (m, m):
        return patch_pos
    grid = patch_pos.float().reshape(1, m, m, d).permute(0, 3, 1, 2)
    if rule == "official":
        out = F.interpolate(grid, scale_factor=((n_h + 0.1) / m, (n_w + 0.1) / m), mode="bicubic", antialias=False)
    else:
        out = F.interpolate(grid, size=(n_h, n_w), mode="bicubic", antialias=rule == "antialias")
    if out.shape[-2:] != (n_h, n_w):
        raise ValueError(f"pos_embed interpolation gave grid {tuple(out.shape[-2:])}, wanted {(n_h, n_w)}")
    return out.permute(0, 2, 3, 1).reshape(1, n_h * n_w, d).to(patch_pos.dtype)


@dataclass
class BackboneOutput:
    """features: block-`depth` output before the final norm, patch tokens only (B, P, D) - the DINOSAUR feature.
    keys: keys of the last block (B, P, D), the temporal-similarity target.
    cls: CLS token of the same (pre-norm) output (B, D). normed: final-norm patch tokens when the module has `norm`."""

    features: torch.Tensor
    keys: torch.Tensor
    cls: torch.Tensor
    normed: Optional[torch.Tensor] = None


class Dinov2(nn.Module):
    """DINOv2 ViT (official module tree). ViT-B/14: Dinov2(); ViT-S/14: Dinov2(embed_dim=384, num_heads=6).

    pos_grid: side M of the stored position table (37 for the released 518-px weights).
    interpolation: "official" | "antialias" | "bicubic", see `interpolate_pos_embed`.
    final_norm / mask_token: include those parameters (official hub files have them, videosaur ones do not).
    layerscale: False for DINO v1 ViTs, which have no ls1/ls2.
    """

    def __init__(
        self,
        embed_dim: int = 768,
        depth: int = 12,
        num_heads: int = 12,
        patch_size: int = 14,
        pos_grid: int = 37,
        num_register_tokens: int = 0,
        interpolation: str = "official",
        mlp_ratio: float = 4.0,
        layerscale: bool = True,
        final_norm: bool = False,
        mask_token: bool = False,
    ):
        super().__init__()
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation = {interpolation!r}; expected one of {list(INTERPOLATIONS)}")
        self.patch_size = patch_size
        self.interpolation = interpolation
        self.num_register_tokens = num_register_tokens
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + pos_grid * pos_grid, embed_dim))
        if mask_token:
            self.mask_token = nn.Parameter(torch.zeros(1, embed_dim))
        if num_register_tokens:
            self.register_tokens = nn.Parameter(torch.zeros(1, num_register_tokens, embed_dim))
        self.patch_embed = nn.Module()
        self.patch_embed.proj = nn.Conv2d(3, embed_dim, kernel_size=patch_size, stride=patch_size)
        self.blocks = nn.ModuleList(
            DinoBlock(embed_dim, num_heads, mlp_ratio, layerscale) for _ in range(depth)
        )
        self.norm = nn.LayerNorm(embed_dim, eps=BACKBONE_LN_EPS) if final_norm else None

    def pos_embed_for(self, n_h: int, n_w: int) -> torch.Tensor:
        """(1, 1 + n_h*n_w, D): CLS row unchanged, patch rows resampled with this model's rule."""
        cls_pos, patch_pos = self.pos_embed[:, :1], self.pos_embed[:, 1:]
        return torch.cat([cls_pos, interpolate_pos_embed(patch_pos, n_h, n_w, self.interpolation)], dim=1)

    def forward(self, pixels: torch.Tensor) -> BackboneOutput:
        """pixels: normalised images (B, 3, H, W), H and W multiples of the patch size."""
        b, _, h, w = pixels.shape
        p = self.patch_size
        if h % p or w % p:
            raise ValueError(f"image size {h}x{w} is not a multiple of the patch size {p}")
        x = self.patch_embed.proj(pixels).flatten(2).transpose(1, 2)  # token = row * W + col
        x = torch.cat([self.cls_token.expand(b, -1, -1), x], dim=1) + self.pos_embed_for(h // p, w // p)
        if self.num_register_tokens:  # registers go after CLS, without position embedding (spec §1.2)
            x = torch.cat([x[:, :1], self.register_tokens.expand(b, -1, -1), x[:, 1:]], dim=1)
        for block in self.blocks[:-1]:
            x = block(x)
        x, keys = self.blocks[-1](x, return_keys=True)
        first = 1 + self.num_register_tokens
        normed = self.norm(x)[:, first:] if self.norm is not None else None
        return BackboneOutput(features=x[:, first:], keys=keys[:, first:], cls=x[:, 0], normed=normed)


class ColorPatches(nn.Module):
    """The trainer's CPU-cheap stand-in backbone (pretrain/src/model/color_patches.rs): mean colour of each
    patch through a fixed random Fourier map, sqrt(2/dim) * cos(rgb @ proj + phase); with chroma, of
    rgb - mean(rgb) (hue/saturation only). Its tokens are also its "keys". proj (3, dim) and phase (dim) are
    stored in the export (the Rust side draws them from a PCG stream)."""

    def __init__(self, patch_size: int, dim: int, chroma: bool = False):
        super().__init__()
        self.patch_size = patch_size
        self.chroma = chroma
        self.proj = nn.Parameter(torch.zeros(3, dim))
        self.phase = nn.Parameter(torch.zeros(dim))

    def forward(self, pixels: torch.Tensor) -> BackboneOutput:
        p = self.patch_size
        tokens = F.avg_pool2d(pixels, p, p).flatten(2).transpose(1, 2)  # (N, h*w, 3), row-major
        if self.chroma:
            tokens = tokens - tokens.mean(dim=-1, keepdim=True)
        feats = torch.cos(tokens @ self.proj + self.phase) * math.sqrt(2.0 / self.phase.shape[0])
        return BackboneOutput(features=feats, keys=feats, cls=feats.mean(dim=1))


# ---------------------------------------------------------------------------------------------------------------
# Slot model parts (spec §2, §3).


class TwoLayerMLP(nn.Module):
    """`layers.0` LayerNorm(inp) -> `layers.1` Linear(inp, hidden) -> ReLU -> `layers.3` Linear(hidden, out).

    Used as the feature MLP (`encoder.output_transform`) and, with residual=True (out = x + mlp(x)), as the
    slot-attention MLP (`processor.corrector.mlp`). The indices follow nn.Sequential, so the keys match."""

    def __init__(self, inp_dim: int, hidden_dim: int, out_dim: int, residual: bool = False):
        super().__init__()
        self.residual = residual
        self.layers = nn.Sequential(
            nn.LayerNorm(inp_dim, eps=LN_EPS), nn.Linear(inp_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, out_dim)
        )

    def forward(self, x):
        y = self.layers(x)
        return x + y if self.residual else y


class RandomInit(nn.Module):
    """Slots drawn from one learned Gaussian: s = mean + exp(log_std) * noise, noise ~ N(0, I) (B, K, dim).

    K is a call-time argument (all slots share the distribution, so any K works). Pass `noise` to inject the
    exact draw (parity tests), or a `generator` for a seeded draw."""

    def __init__(self, n_slots: int, dim: int):
        super().__init__()
        self.n_slots = n_slots
        self.dim = dim
        self.mean = nn.Parameter(torch.zeros(1, 1, dim))
        self.log_std = nn.Parameter(torch.full((1, 1, dim), math.log(dim**-0.5)))

    def sample_noise(self, batch_size: int, n_slots: Optional[int] = None, generator=None) -> torch.Tensor:
        k = n_slots or self.n_slots
        return torch.randn(batch_size, k, self.dim, generator=generator, dtype=self.mean.dtype).to(self.mean.device)

    def forward(self, batch_size: int, n_slots: Optional[int] = None, noise=None, generator=None):
        if noise is None:
            noise = self.sample_noise(batch_size, n_slots, generator)
        return self.mean + self.log_std.exp() * noise


class SlotAttention(nn.Module):
    """Single-head slot attention (Locatello et al.) as in ocl and videosaur (spec §2.1 "Slot-attention step").

    inp_dim: feature dim after the feature MLP; dim: slot dim; n_iters: default iterations;
    mlp_hidden: hidden size of the residual MLP (`mlp.*`, DINOSAUR) or None (no MLP, videosaur video models).
    forward returns (slots, masks) with masks = slot-softmaxed attention (B, K, N) of the last iteration,
    before the renormalisation over inputs."""

    def __init__(self, inp_dim: int, dim: int, n_iters: int = 3, mlp_hidden: Optional[int] = None,
                 numerics: Numerics = VIDEOSAUR):
        super().__init__()
        self.dim = dim
        self.n_iters = n_iters
        self.numerics = numerics
        self.scale = dim**-0.5
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_k = nn.Linear(inp_dim, dim, bias=False)
        self.to_v = nn.Linear(inp_dim, dim, bias=False)
        self.gru = nn.GRUCell(dim, dim)
        self.mlp = TwoLayerMLP(dim, mlp_hidden, dim, residual=True) if mlp_hidden else None
        self.norm_features = nn.LayerNorm(inp_dim, eps=LN_EPS)
        self.norm_slots = nn.LayerNorm(dim, eps=LN_EPS)

    def step(self, slots, keys, values):
        normed = self.norm_slots(slots)
        logits = torch.einsum("bsd,bfd->bsf", self.to_q(normed), keys) * self.scale
        masks = logits.softmax(dim=1)  # competition over slots
        eps = self.numerics.eps
        if self.numerics.attn_renorm == "add_eps":
            attn = (masks + eps) / (masks + eps).sum(dim=-1, keepdim=True)
        else:
            attn = masks / (masks.sum(dim=-1, keepdim=True) + eps)
        updates = torch.einsum("bsf,bfd->bsd", attn, values)
        hidden = normed if self.numerics.gru_hidden == "normed" else slots
        b, k, d = slots.shape
        slots = self.gru(updates.reshape(b * k, d), hidden.reshape(b * k, d)).reshape(b, k, d)
        if self.mlp is not None:
            slots = self.mlp(slots)
        return slots, masks

    def forward(self, slots, features, n_iters: Optional[int] = None):
        features = self.norm_features(features)
        keys, values = self.to_k(features), self.to_v(features)
        masks = None
        for _ in range(self.n_iters if n_iters is None else n_iters):
            slots, masks = self.step(slots, keys, values)
        return slots, masks


class Attention(nn.Module):
    """videosaur `networks.Attention`: qkv Linear(dim, 3*dim, bias) in timm row layout, out_proj Linear(dim, dim).

    With `memory` it is cross-attention: q from rows [0:dim] applied to x, k and v from rows [dim:3*dim] applied to
    memory (SlotMixer allocator). `numerics.transformer_scale` selects the logit scaling (see Numerics)."""

    def __init__(self, dim: int, n_heads: int, numerics: Numerics = VIDEOSAUR):
        super().__init__()
        if dim % n_heads:
            raise ValueError(f"dim {dim} is not divisible by n_heads {n_heads}")
        self.n_heads = n_heads
        self.numerics = numerics
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out_proj = nn.Linear(dim, dim)

    def forward(self, x, memory=None):
        b, n, d = x.shape
        hd = d // self.n_heads
        if memory is None:
            q, k, v = self.qkv(x).reshape(b, n, 3, self.n_heads, hd).permute(2, 0, 3, 1, 4)
        else:
            m = memory.shape[1]
            q = F.linear(x, self.qkv.weight[:d], self.qkv.bias[:d]).reshape(b, n, self.n_heads, hd).transpose(1, 2)
            kv = F.linear(memory, self.qkv.weight[d:], self.qkv.bias[d:])
            k, v = kv.reshape(b, m, 2, self.n_heads, hd).permute(2, 0, 3, 1, 4)
        scale = math.sqrt(hd) if self.numerics.transformer_scale == "videosaur" else hd**-0.5
        attn = (q @ k.transpose(-2, -1) * scale).softmax(dim=-1)
        return self.out_proj((attn @ v).transpose(1, 2).reshape(b, n, d))


class TransformerBlock(nn.Module):
    """Pre-norm block: x += out_proj(MHA(norm1(x) [, memory])); x += linear2(ReLU(linear1(norm2(x))))."""

    def __init__(self, dim: int, n_heads: int, hidden_dim: int, numerics: Numerics = VIDEOSAUR):
        super().__init__()
        self.self_attn = Attention(dim, n_heads, numerics)
        self.linear1 = nn.Linear(dim, hidden_dim)
        self.linear2 = nn.Linear(hidden_dim, dim)
        self.norm1 = nn.LayerNorm(dim, eps=LN_EPS)
        self.norm2 = nn.LayerNorm(dim, eps=LN_EPS)

    def forward(self, x, memory=None):
        x = x + self.self_attn(self.norm1(x), memory)
        return x + self.linear2(F.relu(self.linear1(self.norm2(x))))


class TransformerEncoder(nn.Module):
    """`blocks.N` TransformerBlocks, no final norm. Predictor: TransformerEncoder(64, 1, 4); allocator: (64, 3, 4).
    hidden_dim defaults to 4*dim."""

    def __init__(self, dim: int, n_blocks: int, n_heads: int, hidden_dim: Optional[int] = None,
                 numerics: Numerics = VIDEOSAUR):
        super().__init__()
        self.blocks = nn.ModuleList(
            TransformerBlock(dim, n_heads, hidden_dim or 4 * dim, numerics) for _ in range(n_blocks)
        )

    def forward(self, x, memory=None):
        for block in self.blocks:
            x = block(x, memory)
        return x


class MLPDecoder(nn.Module):
    """DINOSAUR MLP decoder: each slot broadcast to N patches + `pos_emb` (1, 1, N, D) -> MLP
    (`mlp.layers.{0,2,..}`, ReLU between) -> per slot (N, out_dim) + one alpha logit; alphas softmaxed over slots
    give the masks (B, K, N); reconstruction = sum_k masks * y_k (B, N, out_dim)."""

    def __init__(self, inp_dim: int, out_dim: int, n_patches: int, hidden_dims: Sequence[int] = (2048, 2048, 2048)):
        super().__init__()
        self.out_dim = out_dim
        self.pos_emb = nn.Parameter(torch.randn(1, 1, n_patches, inp_dim) * inp_dim**-0.5)
        layers, prev = [], inp_dim
        for h in hidden_dims:
            layers += [nn.Linear(prev, h), nn.ReLU()]
            prev = h
        layers.append(nn.Linear(prev, out_dim + 1))
        self.mlp = nn.Module()
        self.mlp.layers = nn.Sequential(*layers)

    def forward(self, slots):
        x = slots.unsqueeze(2) + self.pos_emb  # (B, K, N, D)
        y, alpha = self.mlp.layers(x).split([self.out_dim, 1], dim=-1)
        masks = alpha.squeeze(-1).softmax(dim=1)
        return (masks.unsqueeze(-1) * y).sum(dim=1), masks


class SlotMixerDecoder(nn.Module):
    """VideoSAUR SlotMixer decoder (spec §3.3): learned per-patch queries attend to the slots through the allocator
    (cross-attention transformer), a slot-softmax over q k^T picks mixing weights, the mixed RAW slots + pos_emb go
    through the renderer MLP (ReLU after every layer) and `output_transform`. Returns (y (B, N, out), masks (B, K, N))."""

    def __init__(self, dim: int, out_dim: int, n_patches: int, n_blocks: int = 3, n_heads: int = 4,
                 renderer_dims: Sequence[int] = (1024, 1024, 1024), numerics: Numerics = VIDEOSAUR):
        super().__init__()
        self.scale = dim**-0.5
        self.pos_emb = nn.Parameter(torch.randn(1, n_patches, dim) * dim**-0.5)
        self.allocator = TransformerEncoder(dim, n_blocks, n_heads, numerics=numerics)
        layers, prev = [], dim
        for h in renderer_dims:
            layers += [nn.Linear(prev, h), nn.ReLU()]
            prev = h
        self.renderer = nn.Module()
        self.renderer.layers = nn.Sequential(*layers)
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_k = nn.Linear(dim, dim, bias=False)
        self.norm_k = nn.LayerNorm(dim, eps=LN_EPS)
        self.norm_q = nn.LayerNorm(dim, eps=LN_EPS)
        self.norm_memory = nn.LayerNorm(dim, eps=LN_EPS)
        self.output_transform = nn.Linear(prev, out_dim)

    def forward(self, slots):
        b = slots.shape[0]
        queries = self.allocator(self.pos_emb.expand(b, -1, -1), memory=self.norm_memory(slots))
        q = self.to_q(self.norm_q(queries))
        k = self.to_k(self.norm_k(slots))
        weights = (q @ k.transpose(1, 2) * self.scale).softmax(dim=-1)  # (B, N, K), over slots
        mixed = weights @ slots + self.pos_emb
        y = self.output_transform(self.renderer.layers(mixed))
        return y, weights.transpose(1, 2)


# ---------------------------------------------------------------------------------------------------------------
# Losses (spec §3.4).


def feature_mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error over every element (videosaur/ocl use nn.MSELoss, reduction mean)."""
    return F.mse_loss(pred, target)


def temporal_similarity_target(keys: torch.Tensor, temperature: float, threshold: float = 0.0) -> torch.Tensor:
    """keys (B, T, P, Dk) -> soft targets (B, T-1, P, P): softmax over destination patches of the cosine
    similarity between frame t and t+1, entries below `threshold` set to -inf first; all-(-inf) rows -> uniform."""
    k = F.normalize(keys, dim=-1)
    sim = k[:, :-1] @ k[:, 1:].transpose(-2, -1)
    sim = sim.masked_fill(sim < threshold, float("-inf")) / temperature
    empty = torch.isinf(sim).all(dim=-1, keepdim=True)
    sim = sim.masked_fill(empty, 0.0)
    return sim.softmax(dim=-1)


def temporal_similarity_loss(logits: torch.Tensor, keys: torch.Tensor, temperature: float,
                             threshold: float = 0.0) -> torch.Tensor:
    """logits (B, T, P, P): the decoder's similarity channels per frame; the last frame's prediction is dropped.
    Soft-label cross-entropy, mean over (B, T-1, P)."""
    target = temporal_similarity_target(keys, temperature, threshold)
    logp = logits[:, :-1].log_softmax(dim=-1)
    return -(target * logp).sum(dim=-1).mean()


# ---------------------------------------------------------------------------------------------------------------
# Assembly (spec §3.1): pixels -> backbone -> feature MLP -> slot attention over time (+ predictor) -> decoder.


class FeatureEncoder(nn.Module):
    """`encoder.backbone.model` (optional: None when features come from a cache) + `encoder.output_transform`."""

    def __init__(self, output_transform: TwoLayerMLP, backbone: Optional[nn.Module] = None):
        super().__init__()
        self.backbone = None
        if backbone is not None:
            self.backbone = nn.Module()
            self.backbone.model = backbone
        self.output_transform = output_transform


class LatentProcessor(nn.Module):
    """`processor.corrector` (+ `processor.predictor`). Frame 0 runs `first_step_iters` slot-attention iterations,
    later frames `corrector.n_iters`; the corrected slots of frame t go through the predictor to initialise t+1.
    Without a predictor every frame starts from the same initial slots (an image model sees each frame alone)."""

    def __init__(self, corrector: SlotAttention, predictor: Optional[TransformerEncoder] = None,
                 first_step_iters: Optional[int] = None):
        super().__init__()
        self.corrector = corrector
        self.predictor = predictor
        self.first_step_iters = corrector.n_iters if first_step_iters is None else first_step_iters

    def forward(self, init_slots, features):
        """init_slots (B, K, D), features (B, T, N, Din) -> slots (B, T, K, D), masks (B, T, K, N)."""
        state, slots, masks = init_slots, [], []
        for t in range(features.shape[1]):
            iters = self.first_step_iters if t == 0 else self.corrector.n_iters
            s, m = self.corrector(state, features[:, t], iters)
            slots.append(s)
            masks.append(m)
            state = self.predictor(s) if self.predictor is not None else init_slots
        return torch.stack(slots, dim=1), torch.stack(masks, dim=1)
