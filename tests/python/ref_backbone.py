"""Reference outputs for the Rust DINOv2 backbone (pretrain::backbone), built with random weights.

Two independent references:
  * HF transformers `Dinov2Model` / `Dinov2WithRegistersModel` (hidden_states[-1] = pre-norm,
    last_hidden_state = normed), with HF's own position-embedding interpolation;
  * `official_forward` below, written from the official facebookresearch/dinov2 code
    (model-spec.md §1): plain-math attention, and every interpolation rule of §1.3.
The official module is checked against HF at 518 px (no interpolation) before anything is written,
so a bug in either Python reference cannot silently become the Rust target.

Writes into --out:
  hf/                      save_pretrained (config.json + model.safetensors)
  official.pth             torch.save(state_dict) with the official torch-hub key names
  official.safetensors     the same tensors
  legacy.pth, nested.ckpt  non-zip pickle / Lightning-style nesting (must fail with a conversion hint)
  bf16.safetensors         the official tensors in bf16 (must load into an fp32 model as fp32)
  timm.safetensors         timm names (`_convert_dinov2`: reg_token, CLS pos folded into cls_token)
  videosaur.safetensors    `encoder.module.backbone.model.*` without norm/mask_token, plus a slot-model key
  inputs.safetensors       normalized inputs `x{H}x{W}` [2,3,H,W]
  refs.safetensors         `{H}x{W}.{rule}.{prenorm|normed|cls|keys}`; rule in official|antialias|bicubic|hf
  img0.png, img1.png       random RGB pictures (non-square) and refs `embed.{prenorm,cls}`: short side → 224
                           (bicubic, antialias, clamp), central crop, ImageNet normalization, official rule
  checks.json              the Python-side consistency numbers
"""

import argparse
import json
import math
import os

import torch
import torch.nn.functional as F
from safetensors.torch import save_file

CASES = {
    # ViT-S widths with 2 blocks: fast, but every head/width code path is the real one.
    "small": dict(dim=384, depth=2, heads=6, registers=0, swiglu=False, sizes=[(518, 518), (224, 224), (224, 168)]),
    "small_reg": dict(dim=384, depth=2, heads=6, registers=4, swiglu=False, sizes=[(518, 518), (224, 224), (168, 224)]),
    "swiglu": dict(dim=128, depth=2, heads=2, registers=0, swiglu=True, sizes=[(518, 518), (224, 224)]),
    # Full-size ViT-B/14 (86.6 M parameters).
    "base": dict(dim=768, depth=12, heads=12, registers=0, swiglu=False, sizes=[(224, 224)]),
}
GRID = 37  # native 518 px / 14


def hf_model(case):
    from transformers import Dinov2Config, Dinov2Model, Dinov2WithRegistersConfig, Dinov2WithRegistersModel

    kw = dict(hidden_size=case["dim"], num_hidden_layers=case["depth"], num_attention_heads=case["heads"],
              image_size=518, patch_size=14, layer_norm_eps=1e-6, use_swiglu_ffn=case["swiglu"])
    if case["registers"]:
        model = Dinov2WithRegistersModel(Dinov2WithRegistersConfig(num_register_tokens=case["registers"], **kw))
    else:
        model = Dinov2Model(Dinov2Config(**kw))
    # HF init leaves LayerNorms at (1, 0) and layer scales at 1.0: perturb everything so that a
    # swapped or ignored parameter changes the output.
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("lambda1"):
                p.copy_(0.2 + 0.8 * torch.rand_like(p))
            elif "norm" in name and name.endswith("weight"):
                p.copy_(1.0 + 0.1 * torch.randn_like(p))
            elif name.endswith("bias"):
                p.copy_(0.05 * torch.randn_like(p))
            elif p.dim() >= 2 and "embeddings" not in name:
                p.copy_(torch.randn_like(p) / math.sqrt(p.shape[-1] if p.dim() == 2 else p[0].numel()))
            else:
                p.copy_(0.5 * torch.randn_like(p))
    return model.eval()


def hf_to_official(sd, depth):
    """The HF → official key map of model-spec.md §1.4 (convert_dinov2_to_hf.py in reverse)."""
    out = {
        "cls_token": sd["embeddings.cls_token"],
        "mask_token": sd["embeddings.mask_token"],
        "pos_embed": sd["embeddings.position_embeddings"],
        "patch_embed.proj.weight": sd["embeddings.patch_embeddings.projection.weight"],
        "patch_embed.proj.bias": sd["embeddings.patch_embeddings.projection.bias"],
        "norm.weight": sd["layernorm.weight"],
        "norm.bias": sd["layernorm.bias"],
    }
    if "embeddings.register_tokens" in sd:
        out["register_tokens"] = sd["embeddings.register_tokens"]
    for i in range(depth):
        h, o = f"encoder.layer.{i}.", f"blocks.{i}."
        a = h + "attention.attention."
        for t in ("weight", "bias"):
            out[o + f"attn.qkv.{t}"] = torch.cat([sd[a + f"query.{t}"], sd[a + f"key.{t}"], sd[a + f"value.{t}"]])
            out[o + f"attn.proj.{t}"] = sd[h + f"attention.output.dense.{t}"]
            for n in ("norm1", "norm2"):
                out[o + f"{n}.{t}"] = sd[h + f"{n}.{t}"]
            if h + "mlp.fc1.weight" in sd:
                out[o + f"mlp.fc1.{t}"] = sd[h + f"mlp.fc1.{t}"]
                out[o + f"mlp.fc2.{t}"] = sd[h + f"mlp.fc2.{t}"]
            else:
                out[o + f"mlp.w12.{t}"] = sd[h + f"mlp.weights_in.{t}"]
                out[o + f"mlp.w3.{t}"] = sd[h + f"mlp.weights_out.{t}"]
        out[o + "ls1.gamma"] = sd[h + "layer_scale1.lambda1"]
        out[o + "ls2.gamma"] = sd[h + "layer_scale2.lambda1"]
    return {k: v.contiguous() for k, v in out.items()}


def interpolate_pos(pos_embed, gh, gw, rule):
    """official DINOv2 `interpolate_pos_encoding` (dims named consistently: dim 2 = rows)."""
    n = pos_embed.shape[1] - 1
    if gh * gw == n and gh == gw:
        return pos_embed
    m = int(math.sqrt(n))
    cls, patch = pos_embed[:, :1], pos_embed[:, 1:]
    patch = patch.reshape(1, m, m, -1).permute(0, 3, 1, 2).float()
    if rule == "official":  # non-register hub models: interpolate_offset=0.1, antialias=False
        patch = F.interpolate(patch, scale_factor=((gh + 0.1) / m, (gw + 0.1) / m), mode="bicubic", antialias=False)
    elif rule == "antialias":  # _reg hub models, timm, videosaur
        patch = F.interpolate(patch, size=(gh, gw), mode="bicubic", antialias=True)
    elif rule == "bicubic":  # HF Dinov2Model in transformers 4.57
        patch = F.interpolate(patch, size=(gh, gw), mode="bicubic", align_corners=False)
    else:
        raise ValueError(rule)
    assert patch.shape[-2:] == (gh, gw)
    return torch.cat([cls, patch.permute(0, 2, 3, 1).reshape(1, gh * gw, -1)], dim=1)


def layer_norm(x, sd, name):
    return F.layer_norm(x, x.shape[-1:], sd[name + ".weight"], sd[name + ".bias"], eps=1e-6)


def official_forward(sd, heads, x, rule):
    """dinov2/models/vision_transformer.py forward_features + the last block's keys."""
    b = x.shape[0]
    t = F.conv2d(x, sd["patch_embed.proj.weight"], sd["patch_embed.proj.bias"], stride=14)
    gh, gw = t.shape[-2:]
    t = t.flatten(2).transpose(1, 2)
    t = torch.cat([sd["cls_token"].expand(b, -1, -1), t], dim=1)
    t = t + interpolate_pos(sd["pos_embed"], gh, gw, rule)
    r = 0
    if "register_tokens" in sd:
        r = sd["register_tokens"].shape[1]
        t = torch.cat([t[:, :1], sd["register_tokens"].expand(b, -1, -1), t[:, 1:]], dim=1)
    depth = 1 + max(int(k.split(".")[1]) for k in sd if k.startswith("blocks."))
    d = t.shape[-1]
    keys = None
    for i in range(depth):
        p = f"blocks.{i}."
        y = layer_norm(t, sd, p + "norm1")
        qkv = F.linear(y, sd[p + "attn.qkv.weight"], sd[p + "attn.qkv.bias"])
        keys = qkv[..., d:2 * d]
        q, k, v = qkv.reshape(b, -1, 3, heads, d // heads).permute(2, 0, 3, 1, 4)
        attn = ((q * (d // heads) ** -0.5) @ k.transpose(-2, -1)).softmax(dim=-1)
        y = (attn @ v).transpose(1, 2).reshape(b, -1, d)
        t = t + sd[p + "ls1.gamma"] * F.linear(y, sd[p + "attn.proj.weight"], sd[p + "attn.proj.bias"])
        y = layer_norm(t, sd, p + "norm2")
        if p + "mlp.fc1.weight" in sd:
            y = F.linear(F.gelu(F.linear(y, sd[p + "mlp.fc1.weight"], sd[p + "mlp.fc1.bias"])),
                         sd[p + "mlp.fc2.weight"], sd[p + "mlp.fc2.bias"])
        else:
            x1, x2 = F.linear(y, sd[p + "mlp.w12.weight"], sd[p + "mlp.w12.bias"]).chunk(2, dim=-1)
            y = F.linear(F.silu(x1) * x2, sd[p + "mlp.w3.weight"], sd[p + "mlp.w3.bias"])
        t = t + sd[p + "ls2.gamma"] * y
    normed = layer_norm(t, sd, "norm")
    return dict(prenorm=t[:, 1 + r:], normed=normed[:, 1 + r:], cls=normed[:, 0], keys=keys[:, 1 + r:])


def timm_names(sd):
    """timm `_convert_dinov2`: no mask_token; register models fold the CLS pos row into cls_token."""
    out = {k: v for k, v in sd.items() if k != "mask_token"}
    if "register_tokens" in out:
        out["reg_token"] = out.pop("register_tokens")
        out["cls_token"] = (out["cls_token"] + out["pos_embed"][:, :1]).contiguous()
        out["pos_embed"] = out["pos_embed"][:, 1:].contiguous()
    return out


MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)


def center_crop_input(rgb, size):
    """videosaur-style eval preprocessing (model-spec.md §1.5) on an HxWx3 uint8 tensor."""
    x = rgb.permute(2, 0, 1).unsqueeze(0).float() / 255.0
    h, w = x.shape[-2:]
    th, tw = (size, int(size * w / h)) if h <= w else (int(size * h / w), size)
    x = F.interpolate(x, size=(th, tw), mode="bicubic", align_corners=False, antialias=True)
    top, left = (th - size) // 2, (tw - size) // 2
    x = x[..., top:top + size, left:left + size].clamp(0, 1)
    return (x - MEAN) / STD


def write_images(out, sd, heads, refs):
    from PIL import Image

    xs = []
    for i, (h, w) in enumerate([(150, 200), (240, 160)]):
        # Smooth pictures (upsampled noise) so resizing matters but is not dominated by aliasing.
        small = torch.rand(3, h // 10, w // 10)
        rgb = (F.interpolate(small[None], size=(h, w), mode="bilinear")[0].permute(1, 2, 0) * 255).round().to(torch.uint8)
        Image.fromarray(rgb.numpy()).save(os.path.join(out, f"img{i}.png"))
        xs.append(center_crop_input(rgb, 224))
    o = official_forward(sd, heads, torch.cat(xs), "official")
    refs["embed.prenorm"], refs["embed.cls"] = o["prenorm"], o["cls"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--case", required=True, choices=sorted(CASES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=2)
    args = ap.parse_args()
    case = CASES[args.case]
    torch.manual_seed(args.seed)
    torch.set_num_threads(max(1, os.cpu_count() or 1))
    os.makedirs(args.out, exist_ok=True)

    model = hf_model(case)
    model.save_pretrained(os.path.join(args.out, "hf"))
    sd = hf_to_official({k: v.detach() for k, v in model.state_dict().items()}, case["depth"])
    full = args.case != "base"  # the full-size case only needs the HF files
    if full:
        torch.save(sd, os.path.join(args.out, "official.pth"))
        # Formats that need a one-time conversion (the loader's error says how) and a bf16 file.
        torch.save(sd, os.path.join(args.out, "legacy.pth"), _use_new_zipfile_serialization=False)
        torch.save({"state_dict": sd, "epoch": 1}, os.path.join(args.out, "nested.ckpt"))
        save_file({k: v.to(torch.bfloat16) for k, v in sd.items()}, os.path.join(args.out, "bf16.safetensors"))
        save_file(sd, os.path.join(args.out, "official.safetensors"))
        save_file(timm_names(sd), os.path.join(args.out, "timm.safetensors"))
        vs = {"encoder.module.backbone.model." + k: v for k, v in sd.items() if not k.startswith(("norm.", "mask_token"))}
        vs["decoder.module.pos_emb"] = torch.zeros(1, 4, 8)
        save_file(vs, os.path.join(args.out, "videosaur.safetensors"))

    hf_rule = "antialias" if case["registers"] else "bicubic"
    r = case["registers"]
    inputs, refs, checks = {}, {}, {}
    with torch.no_grad():
        for h, w in case["sizes"]:
            x = torch.randn(args.batch, 3, h, w)
            tag = f"{h}x{w}"
            inputs["x" + tag] = x
            out = model(pixel_values=x, output_hidden_states=True)
            hf = dict(prenorm=out.hidden_states[-1][:, 1 + r:], normed=out.last_hidden_state[:, 1 + r:],
                      cls=out.last_hidden_state[:, 0])
            for k, v in hf.items():
                refs[f"{tag}.hf.{k}"] = v
            rules = ["official", "antialias", "bicubic"] if full else [hf_rule]
            for rule in rules:
                for k, v in official_forward(sd, case["heads"], x, rule).items():
                    refs[f"{tag}.{rule}.{k}"] = v
            # The official module with HF's rule must reproduce HF (at 518 every rule is the identity).
            err = max((refs[f"{tag}.{hf_rule}.{k}"] - hf[k]).abs().max().item() for k in hf)
            checks[f"{tag}.official_vs_hf"] = err
            assert err < 1e-4, f"Python official module disagrees with HF at {tag}: {err}"
        if full:
            write_images(args.out, sd, case["heads"], refs)
            # bf16.safetensors loaded into fp32 = the fp32 model with bf16-rounded weights.
            rounded = {k: v.to(torch.bfloat16).float() for k, v in sd.items()}
            refs["bf16w.prenorm"] = official_forward(rounded, case["heads"], inputs["x224x224"], "official")["prenorm"]
    save_file({k: v.contiguous() for k, v in inputs.items()}, os.path.join(args.out, "inputs.safetensors"))
    save_file({k: v.contiguous() for k, v in refs.items()}, os.path.join(args.out, "refs.safetensors"))
    with open(os.path.join(args.out, "checks.json"), "w") as f:
        json.dump(dict(case=args.case, hf_rule=hf_rule, registers=r, **checks), f, indent=1)


if __name__ == "__main__":
    main()
