#!/usr/bin/env bash
# Prints cargo's target folder for this checkout, as cargo resolves it
# ($CARGO_TARGET_DIR, a .cargo/config's build.target-dir, else ./target),
# so that the scripts find the binaries cargo built wherever they went.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo metadata --format-version 1 --no-deps | grep -o '"target_directory":"[^"]*"' | cut -d'"' -f4
