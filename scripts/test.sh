#!/usr/bin/env bash
# The whole test suite (README command 2, .ci/run). Assumes scripts/setup.sh ran.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo test --workspace --no-fail-fast
python -m pytest -q tests/python
