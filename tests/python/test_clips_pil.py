"""The clip loader's pixels against an independent pipeline: PIL (libjpeg-turbo decode, BICUBIC resize, crop)
on the source JPEGs read with pyarrow from the same shards. `spotlight clips dump` writes the u8 frames the
trainer gets, one PNG strip per clip."""

import io
import os
import subprocess

import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BIN = os.path.join(ROOT, "target", "debug", "spotlight")
OCTO = os.path.join(ROOT, "..", "shared", "fixtures", "octo_bridge_debug", "bridge_dataset", "1.0.0")


def run(*args):
    res = subprocess.run([BIN, *map(str, args)], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    return res.stdout


@pytest.fixture(scope="module")
def octo_root(tmp_path_factory):
    assert os.path.exists(BIN), f"{BIN} is missing: run scripts/setup.sh (cargo build --workspace --all-targets)"
    root = tmp_path_factory.mktemp("octo")
    run("ingest", "--source", OCTO, "--out", root)
    return root


def source_frames(root):
    """(episode_index, frame_index) → JPEG bytes of image_0, read with pyarrow."""
    frames = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            if f.endswith(".parquet"):
                t = pq.read_table(os.path.join(dirpath, f), columns=["episode_index", "frame_index", "observation.images.image_0"])
                for e, i, b in zip(*(t.column(c).to_pylist() for c in t.column_names)):
                    frames[(e, i)] = b
    return frames


@pytest.mark.parametrize("filt,pil_filter", [("bicubic", Image.BICUBIC), ("bilinear", Image.BILINEAR)])
def test_dumped_frames_match_pil_resize_and_center_crop(octo_root, tmp_path, filt, pil_filter):
    cfg = tmp_path / "loader.toml"
    cfg.write_text(f'clip_len = 4\nresolution = 64\nresize_short_side = 80\ncrop = "center"\nfilter = "{filt}"\nseed = 2\n')
    out = tmp_path / "dump"
    lines = run("clips", "dump", "--shards", octo_root, "--config", cfg, "--clips", "4", "--out", out).splitlines()
    assert len(lines) == 4
    frames = source_frames(octo_root)
    diffs = []
    for line in lines:
        path, desc = line.split("\t")
        words = desc.split()
        episode, indices = int(words[2]), [int(x) for x in words[-1].split(",")]
        assert indices == list(range(indices[0], indices[0] + 4))
        strip = np.asarray(Image.open(path).convert("RGB"), dtype=np.int16)
        assert strip.shape == (64, 4 * 64, 3)
        for t, f in enumerate(indices):
            ref = Image.open(io.BytesIO(frames[(episode, f)])).convert("RGB").resize((80, 80), pil_filter).crop((8, 8, 72, 72))
            diffs.append(np.abs(strip[:, t * 64:(t + 1) * 64] - np.asarray(ref, dtype=np.int16)))
    d = np.stack(diffs)
    # Two JPEG decoders (zune-jpeg vs libjpeg-turbo: IDCT and chroma upsampling differ by a few levels on these
    # 64×64 frames) and two fixed-point resizers. Measured: mean 0.52 / 0.47 levels, 99th percentile 2 (bicubic /
    # bilinear). Stated tolerance: mean ≤ 1.0, 99th percentile ≤ 3. A wrong crop offset, a half-pixel shift or a
    # swapped channel gives means of 10+.
    print(f"{filt}: mean {d.mean():.3f}, p99 {np.percentile(d, 99)}, max {d.max()}")
    assert d.mean() <= 1.0 and np.percentile(d, 99) <= 3, (d.mean(), np.percentile(d, 99), d.max())
