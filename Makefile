# The two README commands. Both do all set-up first (scripts/setup.sh is idempotent).
SHELL := /bin/bash
.PHONY: setup demo test

setup:
	scripts/setup.sh

# The main job end to end on the embedded sample the project generates itself.
demo: setup
	scripts/demo.sh

# The whole test suite: Rust unit + integration tests, then the Python parity/interop tests.
test: setup
	scripts/test.sh
