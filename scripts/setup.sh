#!/usr/bin/env bash
# One-shot, idempotent set-up on a fresh machine: project venv with pinned Python packages, then the build.
# Used by both README commands (make demo, make test) and by .ci/run.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v cargo >/dev/null; then
  echo "setup: cargo not found; install Rust 1.95 (rustup) first" >&2; exit 1
fi
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($PY --version)"
  "$PY" -m venv .venv
fi
# Reinstall only when requirements.txt changed (a stamp holds its hash).
want="$(sha256sum requirements.txt | cut -d' ' -f1)"
if [ "$(cat .venv/.requirements.sha256 2>/dev/null)" != "$want" ]; then
  echo "setup: installing Python packages (torch==2.11.0 is ~4.6 GB with its CUDA libraries)"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -r requirements.txt
  .venv/bin/python -m pip install -q --no-deps -e python/
  echo "$want" > .venv/.requirements.sha256
fi
source scripts/env.sh
echo "setup: building (cargo build --workspace --all-targets)"
cargo build --workspace --all-targets ${CARGO_PROFILE_FLAG:-}
