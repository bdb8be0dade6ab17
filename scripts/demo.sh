#!/usr/bin/env bash
# Installs a Vulkan driver if missing, builds pairloc and runs the whole
# system on the synthetic building `pairloc demo` renders (cached after the
# first run): map its training sequences, localize its test sequences, print
# the per-room table beside the retrieval-only baseline, plot the curves;
# then benchmark a forward. WEIGHTS= picks the model (default: the bundled
# one, trained on pairloc synth data; see the README's model card).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/ensure-vulkan.sh
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
cargo build --release --quiet
bin="$(bash scripts/target-dir.sh)/release/pairloc"
$bin info
if [ -n "${WEIGHTS:-}" ]; then
  $bin demo --weights "$WEIGHTS"
else
  $bin demo  # the bundled model, models/pairloc-synth-r18.safetensors
fi
$bin bench --weights "${WEIGHTS:-synthetic:resnet34}" --iters 10
