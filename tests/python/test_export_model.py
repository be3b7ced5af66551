"""Parity of spotlight_encoder.model (the plain-PyTorch reference the Rust port is checked against) with
independent implementations: HF transformers DINOv2, torch.nn transformer layers, and explicit loop formulas
written from model-spec.md. fp32 CPU, random weights; tolerances are stated per test."""

import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from spotlight_encoder import model as M

torch.manual_seed(0)
TOL = 1e-5


def randomize(module: nn.Module, seed: int, scale: float = 0.2) -> nn.Module:
    """Random non-trivial weights everywhere (LayerNorm/LayerScale included, so a wrong mapping shows)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * scale)
    return module


def max_err(a, b):
    return (a - b).abs().max().item()


# --- DINOv2 backbone vs HF transformers ----------------------------------------------------------------------


def official_to_hf(sd: dict, prefix: str = "") -> dict:
    """Official DINOv2 names -> HF Dinov2Model names (spec §1.4 table; qkv rows split into query/key/value)."""
    out = {
        "embeddings.cls_token": sd["cls_token"],
        "embeddings.position_embeddings": sd["pos_embed"],
        "embeddings.patch_embeddings.projection.weight": sd["patch_embed.proj.weight"],
        "embeddings.patch_embeddings.projection.bias": sd["patch_embed.proj.bias"],
    }
    if "register_tokens" in sd:
        out["embeddings.register_tokens"] = sd["register_tokens"]
    n = 1 + max(int(k.split(".")[1]) for k in sd if k.startswith("blocks."))
    for i in range(n):
        b, h = f"blocks.{i}.", f"encoder.layer.{i}."
        d = sd[b + "attn.qkv.weight"].shape[1]
        for j, name in enumerate(("query", "key", "value")):
            out[h + f"attention.attention.{name}.weight"] = sd[b + "attn.qkv.weight"][j * d : (j + 1) * d]
            out[h + f"attention.attention.{name}.bias"] = sd[b + "attn.qkv.bias"][j * d : (j + 1) * d]
        pairs = {"norm1": "norm1", "norm2": "norm2", "attn.proj": "attention.output.dense", "mlp.fc1": "mlp.fc1",
                 "mlp.fc2": "mlp.fc2"}
        for o, hf in pairs.items():
            for w in ("weight", "bias"):
                out[h + f"{hf}.{w}"] = sd[b + f"{o}.{w}"]
        out[h + "layer_scale1.lambda1"] = sd[b + "ls1.gamma"]
        out[h + "layer_scale2.lambda1"] = sd[b + "ls2.gamma"]
    return out


def hf_pair(registers: int, interpolation: str):
    from transformers import Dinov2Config, Dinov2Model, Dinov2WithRegistersConfig, Dinov2WithRegistersModel

    kw = dict(hidden_size=64, num_hidden_layers=3, num_attention_heads=4, intermediate_size=256, image_size=56,
              patch_size=14, layer_norm_eps=1e-6, layerscale_value=1.0)
    ours = randomize(M.Dinov2(embed_dim=64, depth=3, num_heads=4, patch_size=14, pos_grid=4,
                              num_register_tokens=registers, interpolation=interpolation, final_norm=True), 1)
    if registers:
        hf = Dinov2WithRegistersModel(Dinov2WithRegistersConfig(num_register_tokens=registers, **kw))
    else:
        hf = Dinov2Model(Dinov2Config(**kw))
    sd = official_to_hf(ours.state_dict())
    sd["layernorm.weight"], sd["layernorm.bias"] = ours.norm.weight, ours.norm.bias
    missing, unexpected = hf.load_state_dict(sd, strict=False)
    assert unexpected == [] and missing == ["embeddings.mask_token"]
    return ours.eval(), hf.eval()


def test_dinov2_matches_hf_at_native_grid():
    """At the stored grid nobody interpolates: block-N output (HF hidden_states[N]) and final norm equal ours."""
    ours, hf = hf_pair(registers=0, interpolation="official")
    x = torch.randn(2, 3, 56, 56)
    keys = {}
    hook = hf.encoder.layer[-1].attention.attention.key.register_forward_hook(lambda m, i, o: keys.update(k=o))
    with torch.no_grad():
        out = ours(x)
        ref = hf(pixel_values=x, output_hidden_states=True)
    hook.remove()
    assert max_err(out.features, ref.hidden_states[3][:, 1:]) < 2e-6
    assert max_err(out.cls, ref.hidden_states[3][:, 0]) < 2e-6
    assert max_err(out.normed, ref.last_hidden_state[:, 1:]) < 2e-6
    assert max_err(out.keys, keys["k"][:, 1:]) < 2e-6


def test_dinov2_registers_antialias_matches_hf_with_registers_off_grid():
    """HF Dinov2WithRegisters resamples with size= + antialias (spec §1.3), i.e. our "antialias" rule; 70x42 px
    (5x3 patches from a 4x4 table) exercises non-square interpolation and the register token order."""
    ours, hf = hf_pair(registers=4, interpolation="antialias")
    x = torch.randn(2, 3, 70, 42)
    with torch.no_grad():
        out = ours(x)
        ref = hf(pixel_values=x, output_hidden_states=True)
    assert out.features.shape == (2, 15, 64)
    assert max_err(out.features, ref.hidden_states[3][:, 5:]) < 2e-6
    assert max_err(out.normed, ref.last_hidden_state[:, 5:]) < 2e-6


def test_offset_interpolation_is_the_scaled_bicubic_kernel():
    """Official non-register rule = aten::upsample_bicubic2d with explicit scales (n+0.1)/M (spec §1.3 VERIFIED);
    it is NOT the same as size= (the test data shows a clear difference)."""
    pos = torch.randn(1, 37 * 37, 8)
    grid = pos.reshape(1, 37, 37, 8).permute(0, 3, 1, 2)
    ours = M.interpolate_pos_embed(pos, 16, 20, "official")
    ref = torch._C._nn.upsample_bicubic2d(grid, [16, 20], False, (16 + 0.1) / 37, (20 + 0.1) / 37)
    assert max_err(ours, ref.permute(0, 2, 3, 1).reshape(1, 320, 8)) < 1e-6
    sized = F.interpolate(grid, size=(16, 20), mode="bicubic").permute(0, 2, 3, 1).reshape(1, 320, 8)
    assert max_err(ours, sized) > 1e-2
    assert torch.equal(M.interpolate_pos_embed(pos, 37, 37, "antialias"), pos)


def test_bicubic_rule_matches_hf_dinov2_off_grid():
    """HF transformers 4.57 `Dinov2Model` resamples with size= and no antialias: our "bicubic" rule."""
    ours, hf = hf_pair(registers=0, interpolation="bicubic")
    x = torch.randn(1, 3, 42, 70)
    with torch.no_grad():
        out = ours(x)
        ref = hf(pixel_values=x, output_hidden_states=True)
    assert max_err(out.features, ref.hidden_states[3][:, 1:]) < 2e-6


# --- transformer pieces vs torch.nn ---------------------------------------------------------------------------


def torch_layer_from(block: M.TransformerBlock, dim: int, heads: int) -> nn.TransformerEncoderLayer:
    layer = nn.TransformerEncoderLayer(dim, heads, dim_feedforward=block.linear1.out_features, dropout=0.0,
                                       activation="relu", batch_first=True, norm_first=True, layer_norm_eps=1e-5)
    sd = {"self_attn.in_proj_weight": block.self_attn.qkv.weight, "self_attn.in_proj_bias": block.self_attn.qkv.bias,
          "self_attn.out_proj.weight": block.self_attn.out_proj.weight,
          "self_attn.out_proj.bias": block.self_attn.out_proj.bias}
    for name in ("linear1", "linear2", "norm1", "norm2"):
        for w in ("weight", "bias"):
            sd[f"{name}.{w}"] = getattr(block, name).state_dict()[w]
    layer.load_state_dict(sd)
    return layer.eval()


def test_transformer_block_standard_equals_torch_encoder_layer():
    block = randomize(M.TransformerBlock(64, 4, 256, M.OCL), 2)
    x = torch.randn(3, 7, 64)
    with torch.no_grad():
        assert max_err(block(x), torch_layer_from(block, 64, 4)(x)) < TOL


def test_videosaur_attention_multiplies_logits_by_sqrt_head_dim():
    """Spec §0 item 5: videosaur's logits are q k^T * sqrt(hd); equal to SDPA with scale = sqrt(hd)."""
    attn = randomize(M.Attention(64, 4, M.VIDEOSAUR), 3)
    x, mem = torch.randn(2, 7, 64), torch.randn(2, 5, 64)
    w, b = attn.qkv.weight, attn.qkv.bias

    def heads(t):
        return t.unflatten(-1, (4, 16)).transpose(1, 2)

    with torch.no_grad():
        for memory, src in ((None, x), (mem, mem)):
            q, k, v = heads(F.linear(x, w[:64], b[:64])), heads(F.linear(src, w[64:128], b[64:128])), \
                heads(F.linear(src, w[128:], b[128:]))
            ref = F.scaled_dot_product_attention(q, k, v, scale=math.sqrt(16)).transpose(1, 2).flatten(2)
            assert max_err(attn(x, memory), attn.out_proj(ref)) < TOL
        std = M.Attention(64, 4, M.OCL)
        std.load_state_dict(attn.state_dict())
        mha = nn.MultiheadAttention(64, 4, batch_first=True)
        mha.load_state_dict({"in_proj_weight": w, "in_proj_bias": b, "out_proj.weight": attn.out_proj.weight,
                             "out_proj.bias": attn.out_proj.bias})
        assert max_err(std(x, mem), mha(x, mem, mem, need_weights=False)[0]) < TOL
        assert max_err(std(x, mem), attn(x, mem)) > 1e-2  # the quirk matters


# --- slot attention vs an explicit loop -----------------------------------------------------------------------


def reference_slot_attention(sa: M.SlotAttention, slots, feats, iters, numerics):
    """Per-slot loops and the GRU written out gate by gate (r, z, n; PyTorch layout), from spec §2.1."""
    ln = lambda t, m: F.layer_norm(t, t.shape[-1:], m.weight, m.bias, 1e-5)  # noqa: E731
    f = ln(feats, sa.norm_features)
    k, v = f @ sa.to_k.weight.T, f @ sa.to_v.weight.T
    d, eps = slots.shape[-1], numerics.eps
    W_ih, W_hh, b_ih, b_hh = sa.gru.weight_ih, sa.gru.weight_hh, sa.gru.bias_ih, sa.gru.bias_hh
    masks = None
    for _ in range(iters):
        s_n = ln(slots, sa.norm_slots)
        logits = torch.stack([(s_n[:, i] @ sa.to_q.weight.T).unsqueeze(1) @ k.transpose(1, 2)
                              for i in range(slots.shape[1])], dim=1).squeeze(2) / math.sqrt(d)
        masks = torch.exp(logits - logits.max(dim=1, keepdim=True).values)
        masks = masks / masks.sum(dim=1, keepdim=True)
        if numerics.attn_renorm == "add_eps":
            a = (masks + eps) / (masks + eps).sum(-1, keepdim=True)
        else:
            a = masks / (masks.sum(-1, keepdim=True) + eps)
        u = a @ v
        h = s_n if numerics.gru_hidden == "normed" else slots
        gi, gh = u @ W_ih.T + b_ih, h @ W_hh.T + b_hh
        r = torch.sigmoid(gi[..., :d] + gh[..., :d])
        z = torch.sigmoid(gi[..., d : 2 * d] + gh[..., d : 2 * d])
        n = torch.tanh(gi[..., 2 * d :] + r * gh[..., 2 * d :])
        slots = (1 - z) * n + z * h
        if sa.mlp is not None:
            L = sa.mlp.layers
            slots = slots + L[3](F.relu(L[1](ln(slots, L[0]))))
    return slots, masks


@pytest.mark.parametrize("numerics", [M.VIDEOSAUR, M.OCL, M.Numerics("raw", "div_eps", "standard")])
@pytest.mark.parametrize("mlp_hidden", [None, 128])
def test_slot_attention_matches_explicit_formula(numerics, mlp_hidden):
    sa = randomize(M.SlotAttention(48, 32, n_iters=3, mlp_hidden=mlp_hidden, numerics=numerics), 4, 0.3)
    slots, feats = torch.randn(2, 5, 32), torch.randn(2, 20, 48)
    with torch.no_grad():
        s, m = sa(slots, feats)
        rs, rm = reference_slot_attention(sa, slots, feats, 3, numerics)
    assert max_err(s, rs) < TOL and max_err(m, rm) < TOL
    assert torch.allclose(m.sum(dim=1), torch.ones(2, 20))


def test_gru_hidden_choice_changes_the_result():
    a = randomize(M.SlotAttention(16, 16, numerics=M.VIDEOSAUR), 5, 0.3)
    b = M.SlotAttention(16, 16, numerics=M.OCL)
    b.load_state_dict(a.state_dict())
    slots, feats = torch.randn(1, 3, 16), torch.randn(1, 9, 16)
    with torch.no_grad():
        assert max_err(a(slots, feats)[0], b(slots, feats)[0]) > 1e-3


# --- decoders, initializer, processor ---------------------------------------------------------------------------


def test_mlp_decoder_matches_per_slot_loop():
    dec = randomize(M.MLPDecoder(16, 10, n_patches=12, hidden_dims=(32, 32)), 6, 0.3)
    slots = torch.randn(2, 4, 16)
    with torch.no_grad():
        recon, masks = dec(slots)
        outs = [dec.mlp.layers(slots[:, k : k + 1, None] + dec.pos_emb)[:, 0] for k in range(4)]  # (B, N, 11)
        alpha = torch.stack([o[..., -1] for o in outs], dim=1).softmax(dim=1)
        ref = sum(alpha[:, k, :, None] * outs[k][..., :10] for k in range(4))
    assert max_err(masks, alpha) < TOL and max_err(recon, ref) < TOL


def test_slot_mixer_decoder_matches_explicit_steps():
    """Spec §3.3 steps 1-6 written with torch.nn.MultiheadAttention-free formulas (videosaur scale quirk)."""
    dec = randomize(M.SlotMixerDecoder(32, 20, n_patches=9, n_blocks=2, n_heads=4, renderer_dims=(40, 40)), 7, 0.2)
    slots = torch.randn(2, 5, 32)
    with torch.no_grad():
        y, masks = dec(slots)
        mem = dec.norm_memory(slots)
        x = dec.pos_emb.expand(2, -1, -1)
        for blk in dec.allocator.blocks:
            w, b = blk.self_attn.qkv.weight, blk.self_attn.qkv.bias
            qn = blk.norm1(x)
            q = F.linear(qn, w[:32], b[:32]).unflatten(-1, (4, 8)).transpose(1, 2)
            k = F.linear(mem, w[32:64], b[32:64]).unflatten(-1, (4, 8)).transpose(1, 2)
            v = F.linear(mem, w[64:], b[64:]).unflatten(-1, (4, 8)).transpose(1, 2)
            a = F.scaled_dot_product_attention(q, k, v, scale=math.sqrt(8)).transpose(1, 2).flatten(2)
            x = x + blk.self_attn.out_proj(a)
            x = x + blk.linear2(F.relu(blk.linear1(blk.norm2(x))))
        att = torch.einsum("bpd,bkd->bpk", dec.to_q(dec.norm_q(x)), dec.to_k(dec.norm_k(slots))) / math.sqrt(32)
        att = att.softmax(-1)
        ref = dec.output_transform(dec.renderer.layers(att @ slots + dec.pos_emb))
    assert max_err(y, ref) < TOL and max_err(masks, att.transpose(1, 2)) < TOL


def test_random_init_any_k_and_injected_noise():
    init = randomize(M.RandomInit(7, 8), 8)
    noise = torch.randn(2, 11, 8)
    with torch.no_grad():
        assert max_err(init(2, 11, noise=noise), init.mean + init.log_std.exp() * noise) == 0.0
        s1 = init(3, 4, generator=torch.Generator().manual_seed(5))
        s2 = init(3, 4, generator=torch.Generator().manual_seed(5))
    assert s1.shape == (3, 4, 8) and torch.equal(s1, s2)


def test_processor_first_frame_iterations_and_predictor_chain():
    sa = randomize(M.SlotAttention(16, 16, n_iters=2), 9, 0.3)
    pred = randomize(M.TransformerEncoder(16, 1, 4), 10, 0.2)
    proc = M.LatentProcessor(sa, pred, first_step_iters=3)
    init, feats = torch.randn(2, 3, 16), torch.randn(2, 3, 10, 16)
    with torch.no_grad():
        slots, masks = proc(init, feats)
        s0, _ = sa(init, feats[:, 0], 3)
        s1, _ = sa(pred(s0), feats[:, 1], 2)
        s2, m2 = sa(pred(s1), feats[:, 2], 2)
    assert max_err(slots[:, 0], s0) == 0 and max_err(slots[:, 1], s1) < TOL and max_err(slots[:, 2], s2) < TOL
    assert max_err(masks[:, 2], m2) < TOL


# --- losses ---------------------------------------------------------------------------------------------------


def test_temporal_similarity_loss_matches_explicit_cross_entropy():
    """Spec §3.4: cosine sims of block-12 keys t -> t+1, < 0 -> -inf, / tau, softmax = target; CE with the
    decoder's logits of frames 0..T-2 (torch CrossEntropyLoss with probability targets)."""
    b, t, p, d, tau = 2, 3, 6, 5, 0.15
    keys, logits = torch.randn(b, t, p, d), torch.randn(b, t, p, p)
    # patch 2 of frame 1 points away from every patch of frame 2: all similarities < 0 -> uniform target
    keys[0, 2] = torch.randn(p, d) * 0.1
    keys[0, 2, :, 0] = 1.0
    keys[0, 1, 2] = torch.tensor([-1.0, 0, 0, 0, 0])
    total, count = 0.0, 0
    for bi in range(b):
        for ti in range(t - 1):
            k0, k1 = F.normalize(keys[bi, ti], dim=-1), F.normalize(keys[bi, ti + 1], dim=-1)
            s = k0 @ k1.T
            target = torch.empty(p, p)
            for i in range(p):
                row = s[i]
                if (row < 0).all():
                    target[i] = 1.0 / p
                else:
                    e = torch.where(row < 0, torch.zeros(()), torch.exp(row / tau))
                    target[i] = e / e.sum()
            total += F.cross_entropy(logits[bi, ti], target, reduction="sum")
            count += p
    assert (M.temporal_similarity_target(keys, tau)[0, 1, 2] - 1.0 / p).abs().max() < 1e-7
    assert abs(M.temporal_similarity_loss(logits, keys, tau).item() - total.item() / count) < TOL


def test_feature_mse_is_elementwise_mean():
    a, b = torch.randn(2, 3, 4, 5), torch.randn(2, 3, 4, 5)
    assert abs(M.feature_mse(a, b).item() - ((a - b) ** 2).sum().item() / a.numel()) < 1e-6
