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
echo "done: shards in $OUT/shards"
