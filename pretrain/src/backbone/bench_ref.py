# PyTorch-eager reference for `spotlight bench backbone`: the same DINOv2 ops (conv patch embed,
# LayerNorm, fused qkv Linear, SDPA, exact GELU MLP, layer scale), same shapes, same thread count.
# argv: dim depth heads resolution batch iters threads device bf16(0|1). Prints images/s.
import sys, time, torch, torch.nn as nn, torch.nn.functional as F

dim, depth, heads, res, batch, iters, threads = map(int, sys.argv[1:8])
device, bf16 = sys.argv[8], sys.argv[9] == "1"
torch.set_num_threads(threads)

class Block(nn.Module):
    def __init__(s):
        super().__init__()
        s.norm1, s.norm2 = nn.LayerNorm(dim, eps=1e-6), nn.LayerNorm(dim, eps=1e-6)
        s.qkv, s.proj = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim)
        s.fc1, s.fc2 = nn.Linear(dim, 4 * dim), nn.Linear(4 * dim, dim)
        s.ls1, s.ls2 = nn.Parameter(torch.ones(dim)), nn.Parameter(torch.ones(dim))
    def forward(s, x):
        b, n, d = x.shape
        q, k, v = s.qkv(s.norm1(x)).reshape(b, n, 3, heads, d // heads).permute(2, 0, 3, 1, 4)
        a = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, n, d)
        x = x + s.ls1 * s.proj(a)
        return x + s.ls2 * s.fc2(F.gelu(s.fc1(s.norm2(x))))

class ViT(nn.Module):
    def __init__(s):
        super().__init__()
        s.proj = nn.Conv2d(3, dim, 14, 14)
        s.cls = nn.Parameter(torch.zeros(1, 1, dim))
        s.pos = nn.Parameter(torch.zeros(1, 1 + (res // 14) ** 2, dim))
        s.blocks = nn.ModuleList(Block() for _ in range(depth))
        s.norm = nn.LayerNorm(dim, eps=1e-6)
    def forward(s, x):
        t = s.proj(x).flatten(2).transpose(1, 2)
        t = torch.cat([s.cls.expand(t.shape[0], -1, -1), t], 1) + s.pos
        for blk in s.blocks:
            t = blk(t)
        return s.norm(t)

dtype = torch.bfloat16 if bf16 else torch.float32
m = ViT().to(device=device, dtype=dtype).eval()
x = torch.randn(batch, 3, res, res, device=device, dtype=dtype)
sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
with torch.inference_mode():
    m(x); sync()
    t0 = time.perf_counter()
    for _ in range(iters):
        m(x)
    sync()
    dt = time.perf_counter() - t0
print(f"{batch * iters / dt:.6f}")
