#!/usr/bin/env bash
# Installs what the tests need (a Vulkan driver) and runs every test.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/ensure-vulkan.sh
# Mesa's WSI complains on stderr without it; compute needs no display.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
cargo test --release "$@"
