#!/usr/bin/env bash
# Installs a Vulkan driver if missing, builds pairloc, shows the adapter,
# embeds the bundled photos and benchmarks a forward.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/ensure-vulkan.sh
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
cargo build --release --quiet
bin=target/release/pairloc
WEIGHTS="${WEIGHTS:-synthetic:resnet34}"
$bin info
$bin embed --weights "$WEIGHTS" --out target/descriptors.npy tests/fixtures/images/*
python3 - <<'PY' 2>/dev/null || true
import numpy as np
d = np.load("target/descriptors.npy"); n = d / np.linalg.norm(d, axis=1, keepdims=True)
print("descriptors", d.shape, "- cosine similarity between the photos:"); print(np.round(n @ n.T, 4))
PY
$bin bench --weights "$WEIGHTS" --iters 10
