"""The trainer's hand-written TensorBoard event files load in TensorBoard's own reader with the values that
metrics.jsonl has for the same steps."""

import json
import os
import subprocess

import pytest
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
BIN = os.path.join(ROOT, "target", "debug", "spotlight")

CONFIG = """
[data.synthetic]
resolution = 32
batch_size = 2
clip_len = 2
[backbone]
dim = 16
[model]
slot_dim = 16
feature_mlp_hidden = 16
slot_mlp_hidden = 0
decoder_hidden = [16]
[loss]
similarity_weight = 0.1
[train]
steps = 4
log_every = 2
checkpoint_every = 4
"""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("tb")
    cfg = d / "c.toml"
    cfg.write_text(CONFIG)
    subprocess.run([BIN, "pretrain", "--config", str(cfg), "--out", str(d / "run")], check=True, capture_output=True)
    return d / "run"


def test_event_file_matches_metrics(run_dir):
    files = [f for f in os.listdir(run_dir) if f.startswith("events.out.tfevents.")]
    assert len(files) == 1
    events = list(EventFileLoader(str(run_dir / files[0])).Load())
    assert events[0].file_version == "brain.Event:2"
    scalars = {}
    for e in events[1:]:
        for v in e.summary.value:
            # TensorBoard's loader migrates simple_value into a tensor; accept either form.
            val = v.simple_value if v.HasField("simple_value") else v.tensor.float_val[0]
            scalars[(e.step, v.tag)] = val
    lines = [json.loads(l) for l in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [l["step"] for l in lines] == [2, 4]
    for l in lines:
        for tag, key in [("loss/total", "loss"), ("loss/feature", "loss_feature"), ("loss/similarity", "loss_similarity"),
                         ("lr", "lr"), ("grad_norm", "grad_norm")]:
            assert scalars[(l["step"], tag)] == pytest.approx(l[key], rel=1e-6, abs=1e-12)
