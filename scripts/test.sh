#!/usr/bin/env bash
# Installs what the tests need (a Vulkan driver; the pinned Python packages
# of weights-tools) and runs every test: the Rust suite, then the trainer's
# pytest suite (which runs the release binary the first step built).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/ensure-vulkan.sh
# Mesa's WSI complains on stderr without it; compute needs no display.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
# lavapipe runs every conv variant: a variant that cannot open is a failure
# here, not a skip (tests/kernels.rs).
export PAIRLOC_REQUIRE_ALL_VARIANTS=1
cargo test --release "$@"
python3 -m pip install -q --disable-pip-version-check -r weights-tools/requirements.txt
python3 -m pytest -q weights-tools/tests
