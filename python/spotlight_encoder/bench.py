"""PyTorch-eager reference for `spotlight bench encode`: the same export, the same (B, T) clips, the same
thread count. Prints one JSON line. Usage: python -m spotlight_encoder.bench EXPORT --batch B --frames T ..."""

import argparse
import json
import time

import torch

from .export import load


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("export")
    p.add_argument("--batch", type=int, default=2)
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--iters", type=int, default=3)
    p.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0 = torch default)")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    model = load(args.export)
    h, w = model.cfg.input.resolution
    clips = torch.rand(args.batch, args.frames, 3, h, w, generator=torch.Generator().manual_seed(0))
    model.encode(clips)  # warm-up
    t0 = time.perf_counter()
    for _ in range(args.iters):
        model.encode(clips)
    dt = (time.perf_counter() - t0) / args.iters
    print(json.dumps({"frames_per_s": args.batch * args.frames / dt, "seconds_per_call": dt,
                      "threads": torch.get_num_threads()}))


if __name__ == "__main__":
    main()
