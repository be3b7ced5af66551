"""Cross-checks of the Rust TFRecord framing and tf.train.Example code against independent Python
implementations: the `tfrecord` package's protobuf messages (Google protobuf) and `crc32c`.

1. Python reads the fixture files Rust wrote: both masked CRCs verify, every Example parses, and the
   values match the Parquet shards Rust ingested from them.
2. Rust reads files Python wrote: the same episodes re-serialized by Python's protobuf + TFRecordWriter
   ingest to identical Parquet rows.
"""

import json
import shutil
import struct
import subprocess
from pathlib import Path

import crc32c
import numpy as np
import pyarrow.parquet as pq
import pytest
from tfrecord import example_pb2
from tfrecord.writer import TFRecordWriter

ROOT = Path(__file__).resolve().parents[2]
BIN = ROOT / "target" / "debug" / "spotlight"


def masked_crc(data: bytes) -> int:
    crc = crc32c.crc32c(data)
    return ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF


def read_records(path: Path):
    """Independent framing reader that verifies both masked CRCs."""
    data = path.read_bytes()
    pos, out = 0, []
    while pos < len(data):
        (length,) = struct.unpack_from("<Q", data, pos)
        (len_crc,) = struct.unpack_from("<I", data, pos + 8)
        assert len_crc == masked_crc(data[pos : pos + 8]), f"length CRC at {pos}"
        payload = data[pos + 12 : pos + 12 + length]
        (data_crc,) = struct.unpack_from("<I", data, pos + 12 + length)
        assert data_crc == masked_crc(payload), f"data CRC at {pos}"
        out.append(bytes(payload))
        pos += 12 + length + 4
    assert pos == len(data)
    return out


def values(feature):
    kind = feature.WhichOneof("kind")
    return list(getattr(feature, kind).value) if kind else []


def run(*args):
    return subprocess.run([str(BIN), *map(str, args)], check=True, capture_output=True, text=True)


@pytest.fixture(scope="module")
def droid(tmp_path_factory):
    if not BIN.exists():
        subprocess.run(["cargo", "build", "--bin", "spotlight"], cwd=ROOT, check=True)
    d = tmp_path_factory.mktemp("droid")
    src, out = d / "src", d / "out"
    run("fixtures", "rlds", "--schema", "droid", "--out", src, "--episodes", "4", "--shards", "2",
        "--steps-min", "3", "--steps-max", "6", "--size", "32x40", "--seed", "5")
    run("ingest", "--source", src, "--out", out)
    return src, out


def shard_rows(out: Path, dataset: str):
    tables = [pq.read_table(p) for p in sorted((out / dataset / "train").glob("*.parquet"))]
    rows = [r for t in tables for r in t.to_pylist()]
    return sorted(rows, key=lambda r: (r["episode_index"], r["frame_index"]))


def test_python_reads_what_rust_wrote(droid):
    src, out = droid
    info = json.loads((src / "dataset_info.json").read_text())
    assert info["name"] == "droid_101" and info["version"] == "1.0.1"
    split = info["splits"][0]
    assert split["shardLengths"] == ["2", "2"]
    files = [f"droid_101-train.tfrecord-{i:05d}-of-00002" for i in range(2)]
    records = [r for f in files for r in read_records(src / f)]
    assert len(records) == 4
    assert int(split["numBytes"]) == sum(len(r) for r in records)
    rows = shard_rows(out, "droid_101")
    by_ep = {}
    for r in rows:
        by_ep.setdefault(r["episode_index"], []).append(r)
    for k, rec in enumerate(records):
        ex = example_pb2.Example.FromString(rec)
        f = ex.features.feature
        t = len(values(f["steps/is_first"]))
        ep = by_ep[k]
        assert len(ep) == t
        cv = np.array(values(f["steps/action_dict/cartesian_velocity"]), np.float32).reshape(t, 6)
        gp = np.array(values(f["steps/action_dict/gripper_position"]), np.float32).reshape(t, 1)
        want_action = np.concatenate([cv, 1 - gp], axis=1)
        np.testing.assert_array_equal(np.array([r["action"] for r in ep], np.float32), want_action)
        cp = np.array(values(f["steps/observation/cartesian_position"]), np.float32).reshape(t, 6)
        g = np.array(values(f["steps/observation/gripper_position"]), np.float32).reshape(t, 1)
        np.testing.assert_array_equal(np.array([r["observation.state"] for r in ep], np.float32), np.concatenate([cp, g], 1))
        for cam in ["exterior_image_1_left", "exterior_image_2_left", "wrist_image_left"]:
            assert [r[f"observation.images.{cam}"] for r in ep] == values(f[f"steps/observation/{cam}"])
            assert [r[f"observation.masks.{cam}"] for r in ep] == values(f[f"steps/observation/{cam}_instance_mask"])
        assert [r["task"].encode() for r in ep] == values(f["steps/language_instruction"])
        jp = np.array(values(f["steps/observation/joint_position"]), np.float32).reshape(t, 7)
        np.testing.assert_array_equal(np.array([r["observation.joint_position"] for r in ep], np.float32), jp)
        assert all(r["episode_metadata.scene_id"] == values(f["episode_metadata/scene_id"])[0] for r in ep)
        assert all(r["episode_metadata.file_path"].encode() == values(f["episode_metadata/file_path"])[0] for r in ep)


def test_rust_reads_what_python_wrote(droid, tmp_path):
    src, out = droid
    py_src = tmp_path / "py_src"
    py_src.mkdir()
    for name in ["dataset_info.json", "features.json"]:
        shutil.copy(src / name, py_src / name)
    for i in range(2):
        name = f"droid_101-train.tfrecord-{i:05d}-of-00002"
        w = TFRecordWriter(str(py_src / name))
        for rec in read_records(src / name):
            f = example_pb2.Example.FromString(rec).features.feature
            datum = {}
            for key in f:  # Python dict order: protobuf map order, unlike Rust's sorted order
                kind = f[key].WhichOneof("kind")
                datum[key] = (values(f[key]), {"bytes_list": "byte", "float_list": "float", "int64_list": "int"}[kind])
            w.write(datum)
        w.close()
    py_out = tmp_path / "py_out"
    run("ingest", "--source", py_src, "--out", py_out)
    assert shard_rows(py_out, "droid_101") == shard_rows(out, "droid_101")
    m = json.loads((py_out / "manifest.json").read_text())
    assert m["datasets"]["droid_101"]["episodes"] == 4
