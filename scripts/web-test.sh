#!/usr/bin/env bash
# End-to-end test of the browser page (web/e2e/test.mjs): builds the page
# and its bundle (scripts/web.sh), localizes committed photos with the
# native CLI, then drives the page in headless Chromium and checks its
# descriptors and poses against the native ones. Installs Chromium (apt)
# and playwright-core (npm, the locked version) when missing. Leaves the
# screenshot, both results and the benchmarks in target/web-e2e.
# CHROMIUM=/path/to/chromium picks another browser binary than Debian's.
set -euo pipefail
cd "$(dirname "$0")/.."
out=target/web-e2e
mkdir -p "$out"

if [ -z "${CHROMIUM:-}" ] && ! command -v chromium >/dev/null; then
    apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium >/dev/null
fi
if [ ! -d web/e2e/node_modules/playwright-core ]; then
    npm ci --prefix web/e2e --no-audit --no-fund --silent
fi
bash scripts/web.sh
pairloc="$(bash scripts/target-dir.sh)/release/pairloc"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

# Committed photos: the fixture dataset's frames (map images among them)
# and three unrelated pictures (a JPEG among them).
mapfile -t queries < <(find tests/fixtures/datasets/seven_scenes -name '*.color.png' | sort; ls tests/fixtures/images/*.png tests/fixtures/images/*.jpg)
rm -f "$out/native.jsonl" "$out/native-hybrid.jsonl"
"$pairloc" localize --map target/web/fixture.map --weights target/web/model.safetensors --relpose learned \
    --out "$out/native.jsonl" "${queries[@]}" 2>/dev/null
# Hybrid: the bundled room's test walk (seq-09, every 10th frame), with
# the SIFT and the two-view solver the browser runs (WGSL, pure Rust).
mapfile -t walk < <(ls target/web/room/room0/seq-09/*.color.png | awk 'NR % 10 == 1')
"$pairloc" localize --map target/web/room.map --weights target/web/model.safetensors --relpose hybrid --sift gpu --two-view rust \
    --format jsonl --out "$out/native-hybrid.jsonl" "${walk[@]}" 2>/dev/null
node web/e2e/test.mjs "$out/native.jsonl" "$out/native-hybrid.jsonl" "$out" "${queries[@]}"
# The native engine's speed at the same size, in the same run.
"$pairloc" bench --weights target/web/model.safetensors --size "$(node -p "JSON.parse(require('fs').readFileSync('$out/browser-bench.json')).size")" --iters 20 | tee "$out/native-bench.txt"
