#!/usr/bin/env bash
# README command 1: the main job end to end on the embedded sample (generated here, deterministic).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
S=target/debug/spotlight
OUT=${OUT:-out/demo}
rm -rf "$OUT"; mkdir -p "$OUT"

echo "== 1. generate RLDS fixtures (TFDS-exact TFRecords with rendered scenes + instance masks)"
for schema in droid bridge fractal; do
  $S fixtures rlds --schema "$schema" --out "$OUT/rlds/$schema" --episodes 8 --seed 7
done
echo "== 2. ingest each into one shard root"
for d in "$OUT"/rlds/*/; do
  $S ingest --source "$d" --out "$OUT/shards"
done
echo "== 3. inspect + verify"
$S shards inspect "$OUT/shards"
$S shards verify "$OUT/shards"
echo "== 4. a look at the clips the trainer will see (PNG strips with masks overlaid)"
$S clips dump --shards "$OUT/shards" --clips 4 --clip-len 6 --masks --out "$OUT/clips"

echo "== 5. train temporal DINOSAUR (configs/pretrain/tiny.toml: a few CPU minutes on the embedded sample)"
$S pretrain --config configs/pretrain/tiny.toml --out "$OUT/run"
echo "== 6. slot metrics on held-out clips (FG-ARI, mBO, video FG-ARI) and mask pictures"
$S eval slots --checkpoint "$OUT/run"
$S viz --checkpoint "$OUT/run" --out "$OUT/viz"

echo "== 7. export the frozen encoder and load it from plain PyTorch"
$S export --checkpoint "$OUT/run" --out "$OUT/export"
python - "$OUT/export" <<'PY'
import sys, torch, spotlight_encoder
enc = spotlight_encoder.load(sys.argv[1])
frames = torch.rand(1, 3, 3, 64, 64)   # (B, T, 3, H, W), resized to the export's resolution
slots, masks = enc.encode(frames)
print(f"PyTorch: slots {tuple(slots.shape)}, masks {tuple(masks.shape)}")
PY

echo
echo "done. Everything is under $OUT:"
echo "  rlds/     generated TFDS datasets      shards/  Parquet shards + manifest.json"
echo "  clips/    loader output strips          run/     checkpoints, metrics.jsonl, TensorBoard events, viz/"
echo "  viz/      slot-mask grid + GIF          export/  encoder.safetensors, config.json, README.md"
