"""A tiny shard root laid out as docs/shards.md says (standard columns + PNG image columns, full
manifest, so `shards::reader` / `shards::manifest` accept it), for the feature-cache round-trip test: two shards, episodes of uneven length, PNG frames
of two cameras (also written as frames/<camera>/<episode>_<frame>.png). Usage: ref_backbone_shards.py OUT_DIR"""

import hashlib
import io
import json
import os
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

STATE_DIM = 2


def frame(rng, h, w):
    small = rng.random((h // 8, w // 8, 3))
    img = Image.fromarray((small * 255).astype(np.uint8)).resize((w, h), Image.BILINEAR)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def write(out):
    rng = np.random.default_rng(0)
    cameras = ["image_0", "wrist"]
    shards, first = [], 0
    for i, episode_frames in enumerate([[5, 3, 4], [2, 6]]):
        rows = {"dataset": [], "episode_index": [], "frame_index": [], "timestamp": [], "task": [], "action": [],
                "observation.state": [], **{f"observation.images.{c}": [] for c in cameras}}
        for k, n in enumerate(episode_frames):
            for f in range(n):
                rows["dataset"].append("toy")
                rows["episode_index"].append(first + k)
                rows["frame_index"].append(f)
                rows["timestamp"].append(float(f))
                rows["task"].append("stack the blocks")
                rows["action"].append([0.0] * 7)
                rows["observation.state"].append([0.0] * STATE_DIM)
                for c, (h, w) in zip(cameras, [(64, 80), (48, 48)]):
                    png = frame(rng, h, w)
                    rows[f"observation.images.{c}"].append(png)
                    # The same bytes as files, so the test can run the backbone on them directly.
                    os.makedirs(os.path.join(out, "frames", c), exist_ok=True)
                    with open(os.path.join(out, "frames", c, f"{first + k}_{f}.png"), "wb") as fh:
                        fh.write(png)
        schema = pa.schema([("dataset", pa.string()), ("episode_index", pa.int64()), ("frame_index", pa.int64()),
                            ("timestamp", pa.float32()), ("task", pa.string()), ("action", pa.list_(pa.float32(), 7)),
                            ("observation.state", pa.list_(pa.float32(), STATE_DIM))]
                           + [(f"observation.images.{c}", pa.large_binary()) for c in cameras])
        rel = f"toy/train/toy-train-{i:05d}-of-00002.parquet"
        os.makedirs(os.path.join(out, "toy/train"), exist_ok=True)
        # Small row groups so the reader crosses batch boundaries inside episodes.
        pq.write_table(pa.table(rows, schema=schema), os.path.join(out, rel), row_group_size=4)
        data = open(os.path.join(out, rel), "rb").read()
        shards.append(dict(path=rel, split="train", source_file="", episodes=len(episode_frames),
                           frames=sum(episode_frames), bytes=len(data), sha256=hashlib.sha256(data).hexdigest(),
                           first_episode_index=first, episode_frames=episode_frames))
        first += len(episode_frames)
    totals = dict(episodes=sum(s["episodes"] for s in shards), frames=sum(s["frames"] for s in shards),
                  bytes=sum(s["bytes"] for s in shards))
    toy = dict(adapter="images", fps=1.0, cameras=cameras, masks=[], state_dim=STATE_DIM, weight=1.0, **totals,
               source=dict(url="", name="toy", version="1.0.0"), shards=shards)
    manifest = dict(format="spotlight-shards", format_version=1, created_by="ref_backbone_shards.py", **totals,
                    datasets=dict(toy=toy))
    with open(os.path.join(out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)


if __name__ == "__main__":
    write(sys.argv[1])
