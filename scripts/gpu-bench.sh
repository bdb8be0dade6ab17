#!/usr/bin/env bash
# Every benchmark of pairloc on this machine's adapter, beside its peers,
# into one results file: for a machine with an NVIDIA GPU and its Vulkan
# driver (it runs anywhere Vulkan does; on lavapipe it is the CPU figure).
#
#   bash scripts/gpu-bench.sh [RESULTS]      (default: gpu-bench-results.txt)
#
# Runs, in order (each section headed in RESULTS):
#   1. the adapter (`pairloc info`, nvidia-smi where present);
#   2. the backbone, ResNet34 224x224, batch 1 and 8 (`pairloc bench`);
#   3. the real-time learned frame on a 10 000-image map (`pairloc bench --localize`),
#      and the hybrid frame on a rendered room (`--relpose hybrid --sift gpu`);
#   4. `map build` of 200 rendered 640x480 images, with and without features;
#   5. criterion (benches/pipeline.rs): retrieval up to 1M f16 rows, the
#      head, GPU matching, SIFT (GPU and kornia-imgproc), RANSAC, fusion,
#      the learned frame, map building and the hybrid frame at 5/10/30
#      candidates;
#   6. the peers: PyTorch's ResNet34 (CUDA where torch sees a GPU, else the
#      CPU) batch 1 and 8, and OpenCV's SIFT at 640x480 (weights-tools/).
# A peer whose Python package is missing is said so in RESULTS, not
# skipped silently. PYTHON picks the interpreter (default python3).
set -euo pipefail
cd "$(dirname "$0")/.."
results="$(realpath -m "${1:-gpu-bench-results.txt}")"
python="${PYTHON:-python3}"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
bash scripts/ensure-vulkan.sh

section() {
    printf '\n## %s\n' "$1" | tee -a "$results"
}
# Runs a command, its output to the terminal and RESULTS.
record() {
    echo "\$ $*" >>"$results"
    "$@" 2>&1 | tee -a "$results"
}

: >"$results"
echo "# pairloc benchmarks, $(date -u +%Y-%m-%dT%H:%MZ), commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown), $(nproc) CPU cores" | tee -a "$results"

echo "building (release)..."
cargo build --release --bin pairloc --benches
pairloc="$(bash scripts/target-dir.sh)/release/pairloc"

section "adapter"
record "$pairloc" info
if command -v nvidia-smi >/dev/null; then
    record nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv
fi

section "backbone (pairloc bench, synthetic ResNet34, 224x224)"
record "$pairloc" bench --batch 1 --iters 50
record "$pairloc" bench --batch 8 --iters 20

section "learned frame (pairloc bench --localize, 10 000-image map)"
record "$pairloc" bench --localize --iters 50

section "hybrid frame (pairloc bench --localize --relpose hybrid, rendered 640x480 room, 30 candidates)"
record "$pairloc" bench --localize --relpose hybrid --sift gpu --iters 40

section "map build (pairloc map build, 200 rendered 640x480 images, SIFT on the adapter, the bundled model)"
room="$(mktemp -d)"
"$pairloc" synth --out "$room" --rooms 1 --frames 300 --size 640x480 --train-sequences 2 --seed 11 >/dev/null
for features in "" --no-features; do
    start=$(date +%s.%N)
    record "$pairloc" map build --weights models/pairloc-synth-r18.safetensors --dataset "$room" --out "$room/m.map" $features
    awk -v s="$start" -v e="$(date +%s.%N)" -v f="${features:-with features}" 'BEGIN { printf "map build (%s): %.1f s, %.1f images/s\n", f, e - s, 200 / (e - s) }' | tee -a "$results"
done
rm -rf "$room"

section "criterion (cargo bench --bench pipeline)"
# Criterion's report lines: each benchmark's name and its time (or throughput).
cargo bench --bench pipeline 2>&1 | tee /dev/stderr | grep -vE '^Benchmarking' | grep -E '^[A-Za-z].*(\[|/)|time:|thrpt:|map build|skipping' >>"$results"

section "peers"
if "$python" -c 'import torch, torchvision' 2>/dev/null; then
    device=$("$python" -c 'import torch; print("cuda" if torch.cuda.is_available() else "cpu")')
    for batch in 1 8; do
        record "$python" weights-tools/bench_torch.py --device "$device" --batch "$batch" --threads "$(nproc)"
    done
else
    echo "PyTorch peer not run: $python cannot import torch and torchvision (pip install -r weights-tools/requirements.txt)" | tee -a "$results"
fi
if "$python" -c 'import cv2' 2>/dev/null; then
    record "$python" weights-tools/bench_opencv_sift.py --threads "$(nproc)"
else
    echo "OpenCV SIFT peer not run: $python cannot import cv2 (pip install opencv-python-headless)" | tee -a "$results"
fi
echo
echo "results: $results"
