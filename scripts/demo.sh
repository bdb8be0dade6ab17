#!/usr/bin/env bash
# Installs a Vulkan driver if missing, builds pairloc and runs the whole
# system on the synthetic building `pairloc demo` renders (cached after the
# first run): map its training sequences, localize its test sequences, print
# the per-room table beside the retrieval-only baseline, plot the curves;
# then benchmark a forward. WEIGHTS= picks the model (default: the bundled
# one once it ships; until then deterministic synthetic weights, whose poses
# are meaningless -- the run shows the pipeline, not accuracy).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/ensure-vulkan.sh
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
cargo build --release --quiet
bin=target/release/pairloc
$bin info
if [ -n "${WEIGHTS:-}" ]; then
  $bin demo --weights "$WEIGHTS"
elif [ -f models/pairloc-synth-r18.safetensors ]; then
  $bin demo
else
  $bin demo --weights synthetic:resnet18 --resize 128 --crop 112
fi
$bin bench --weights "${WEIGHTS:-synthetic:resnet34}" --iters 10
