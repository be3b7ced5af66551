"""The shards open unchanged in pyarrow, polars, DuckDB and Hugging Face `datasets` (docs/shards.md).

Shards are produced the way users produce them: `spotlight fixtures rlds` → `spotlight ingest`.
"""

import io
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
BIN = ROOT / "target" / "debug" / "spotlight"
SIZE = (40, 32)  # fixture frames are H×W = 32×40 → PIL size (W, H)


def spotlight(*args):
    return subprocess.run([str(BIN), *map(str, args)], check=True, capture_output=True, text=True)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    if not BIN.exists():
        subprocess.run(["cargo", "build", "--bin", "spotlight"], cwd=ROOT, check=True)
    tmp = tmp_path_factory.mktemp("shards")
    src, out = tmp / "src", tmp / "root"
    spotlight("fixtures", "rlds", "--schema", "bridge", "--out", src, "--episodes", "5", "--shards", "2",
              "--steps-min", "3", "--steps-max", "7", "--size", "32x40", "--seed", "3")
    spotlight("ingest", "--source", src, "--out", out)
    return out


@pytest.fixture(scope="module")
def manifest(root):
    return json.loads((root / "manifest.json").read_text())


def shard_paths(root, manifest):
    return [root / s["path"] for d in manifest["datasets"].values() for s in d["shards"]]


def test_pyarrow_schema_metadata_and_values(root, manifest):
    import pyarrow as pa
    import pyarrow.parquet as pq

    ds = manifest["datasets"]["bridge_dataset"]
    total = 0
    for path, entry in zip(shard_paths(root, manifest), ds["shards"]):
        t = pq.read_table(path)
        s = t.schema
        assert s.field("dataset").type == pa.string()
        assert s.field("episode_index").type == pa.int64()
        assert s.field("timestamp").type == pa.float32()
        assert s.field("action").type == pa.list_(pa.field("item", pa.float32(), nullable=False), 7)
        assert s.field("observation.state").type.list_size == 7
        for cam in ds["cameras"]:
            assert s.field(f"observation.images.{cam}").type == pa.large_binary()
        f = s.field("episode_metadata.file_path")
        assert f.metadata[b"spotlight.source_key"] == b"episode_metadata/file_path"
        assert f.metadata[b"spotlight.scope"] == b"episode"
        meta = s.metadata
        assert meta[b"spotlight.format"] == b"spotlight-shards"
        assert meta[b"spotlight.format_version"] == b"1"
        assert meta[b"spotlight.dataset"] == b"bridge_dataset"
        assert float(meta[b"spotlight.fps"]) == 5.0
        assert json.loads(meta[b"spotlight.cameras"]) == ds["cameras"]
        assert json.loads(meta[b"spotlight.source"])["version"] == "1.0.0"

        # Rows: sorted by episode then frame, counts as in the manifest, timestamp = frame / fps.
        ep = t.column("episode_index").to_numpy()
        fr = t.column("frame_index").to_numpy()
        assert len(t) == entry["frames"]
        runs = [int((ep == e).sum()) for e in sorted(set(ep.tolist()))]
        assert runs == entry["episode_frames"]
        assert np.all(np.diff(ep) >= 0)
        starts = np.r_[0, np.cumsum(runs)[:-1]]
        for st, n in zip(starts, runs):
            assert fr[st:st + n].tolist() == list(range(n))
        np.testing.assert_allclose(t.column("timestamp").to_numpy(), fr / 5.0, rtol=0, atol=1e-6)
        actions = np.stack(t.column("action").to_numpy(zero_copy_only=False))
        assert actions.shape == (len(t), 7) and actions.dtype == np.float32
        # Episode-level features repeat on every row of the episode.
        for st, n in zip(starts, runs):
            assert len(set(t.column("episode_metadata.file_path").to_pylist()[st:st + n])) == 1
        # Row groups hold whole episodes (these shards are far below 64 MiB: one row group).
        assert pq.ParquetFile(path).metadata.num_row_groups == 1
        total += len(t)
    assert total == manifest["frames"]


def test_frames_are_jpegs_of_the_right_size(root, manifest):
    import pyarrow.parquet as pq
    from PIL import Image

    path = shard_paths(root, manifest)[0]
    t = pq.read_table(path, columns=["observation.images.image_0", "observation.masks.image_0"])
    frame = t.column(0)[0].as_py()
    assert frame[:3] == b"\xff\xd8\xff"
    assert Image.open(io.BytesIO(frame)).size == SIZE
    m = Image.open(io.BytesIO(t.column(1)[0].as_py()))
    assert (m.mode, m.size) == ("L", SIZE)
    col = pq.ParquetFile(path).metadata.row_group(0).column(7)
    assert col.path_in_schema == "observation.images.image_0"
    assert col.compression == "UNCOMPRESSED" and not col.is_stats_set


def test_polars_reads_the_same_rows(root, manifest):
    import polars as pl
    import pyarrow.parquet as pq

    paths = shard_paths(root, manifest)
    df = pl.concat([pl.read_parquet(p) for p in paths])
    assert df.height == manifest["frames"]
    assert df["episode_index"].n_unique() == manifest["episodes"]
    assert df.schema["observation.images.image_0"] == pl.Binary
    assert df.schema["action"] == pl.Array(pl.Float32, 7)
    first = pq.read_table(paths[0], columns=["observation.images.image_1"]).column(0)[2].as_py()
    assert df["observation.images.image_1"][2] == first


def test_duckdb_queries_the_shards(root, manifest):
    import duckdb

    glob = str(root / "*" / "*" / "*.parquet")
    con = duckdb.connect()
    rows, episodes, tasks = con.execute(
        f"SELECT count(*), count(DISTINCT episode_index), count(DISTINCT task) FROM read_parquet('{glob}')"
    ).fetchall()[0]
    assert (rows, episodes) == (manifest["frames"], manifest["episodes"])
    assert tasks >= 1
    per_ep = con.execute(
        f"SELECT episode_index, count(*) FROM read_parquet('{glob}') GROUP BY 1 ORDER BY 1"
    ).fetchall()
    want = [n for d in manifest["datasets"].values() for s in d["shards"] for n in s["episode_frames"]]
    assert [n for _, n in per_ep] == want
    ((size,),) = con.execute(
        f'SELECT octet_length("observation.images.image_0") FROM read_parquet(\'{glob}\') LIMIT 1'
    ).fetchall()
    assert size > 100


def test_hf_datasets_loads_images_as_image_features(root, manifest):
    import datasets
    import pyarrow.parquet as pq

    paths = [str(p) for p in shard_paths(root, manifest)]
    # The features travel in the file metadata (`huggingface` key); `datasets` applies them when given them.
    # (It will not pick them up on its own: its auto-detection wants Image columns stored as
    # struct<bytes, path>, while the shard contract stores frames as plain LargeBinary.)
    hf = json.loads(pq.read_schema(paths[0]).metadata[b"huggingface"])
    features = datasets.Features.from_dict(hf["info"]["features"])
    assert isinstance(features["observation.images.image_0"], datasets.Image)
    ds = datasets.load_dataset("parquet", data_files=paths, features=features, split="train")
    assert len(ds) == manifest["frames"]
    row = ds[0]
    assert row["observation.images.image_0"].size == SIZE
    assert row["observation.masks.image_0"].mode == "L"
    assert len(row["action"]) == 7
    assert row["dataset"] == "bridge_dataset"
