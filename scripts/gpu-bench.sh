#!/usr/bin/env bash
# Every benchmark of pairloc on this machine's adapter, beside its peers,
# into one results file: for a machine with an NVIDIA GPU and its Vulkan
# driver (it runs anywhere Vulkan does; on lavapipe it is the CPU figure).
#
#   bash scripts/gpu-bench.sh [--prebuilt DIR] [--sections LIST] [--quick] [RESULTS]
#
# RESULTS defaults to gpu-bench-results.txt. --prebuilt DIR takes the
# binaries scripts/gpu-bundle.sh packed into DIR instead of building (for
# a machine with no Rust or crate registry), and the Vulkan loader packed
# with them where the machine has none. --sections picks some of the
# sections below, comma-separated (default: all), so that a machine lent
# for a few minutes a call can run them over two calls. --quick runs
# criterion in its quick mode (each benchmark until its estimate settles,
# not for its set measurement time: 81 s for its 57 benchmarks on
# llvmpipe, 2 cores, against a quarter of an hour; criterion's full mode
# is what the figures elsewhere in docs/ come from).
#
# Sections, in order (each headed in RESULTS):
#   adapter    `pairloc info`, nvidia-smi where present;
#   backbone   ResNet34 224x224, batch 1 and 8 (`pairloc bench`);
#   frames     the real-time learned frame on a 10 000-image map (`pairloc bench --localize`),
#              and the hybrid frame on a rendered room (`--relpose hybrid --sift gpu`);
#   map        `map build` of 200 rendered 640x480 images, with and without features;
#   criterion  benches/pipeline.rs: retrieval up to 1M f16 rows, the head,
#              GPU matching, SIFT (GPU and kornia-imgproc), RANSAC, fusion,
#              the learned frame, map building and the hybrid frame at
#              5/10/30 candidates;
#   peers      PyTorch's ResNet34 (CUDA where torch sees a GPU, else the
#              CPU) batch 1 and 8, and OpenCV's SIFT at 640x480 (weights-tools/).
# A peer whose Python package is missing is said so in RESULTS, not
# skipped silently. PYTHON picks the interpreter (default python3).
set -euo pipefail
cd "$(dirname "$0")/.."
all_sections=adapter,backbone,frames,map,criterion,peers
prebuilt="" sections=$all_sections results="" quick=""
# The value of option $1, or an error naming it.
value_of() {
    if [ $# -lt 2 ] || [ -z "$2" ]; then
        echo "gpu-bench.sh: $1 needs a value" >&2
        exit 2
    fi
    printf '%s' "$2"
}
while [ $# -gt 0 ]; do
    case "$1" in
        --prebuilt) prebuilt="$(value_of "$@")"; shift 2 ;;
        --sections) sections="$(value_of "$@")"; shift 2 ;;
        --quick) quick=--quick; shift ;;
        -*) echo "gpu-bench.sh: unknown option $1" >&2; exit 2 ;;
        *) results="$1"; shift ;;
    esac
done
for name in ${sections//,/ }; do
    case ",$all_sections," in
        *",$name,"*) ;;
        *) echo "gpu-bench.sh: no section '$name' (sections: $all_sections)" >&2; exit 2 ;;
    esac
done
wanted() { case ",$sections," in *",$1,"*) return 0 ;; *) return 1 ;; esac; }
if [ -n "$prebuilt" ]; then
    for binary in pairloc pipeline-bench; do
        if [ ! -f "$prebuilt/$binary.gz" ]; then
            echo "gpu-bench.sh: no $binary.gz in $prebuilt: pack it with 'bash scripts/gpu-bundle.sh $prebuilt' on a machine with Rust" >&2
            exit 2
        fi
    done
    prebuilt="$(realpath "$prebuilt")"
fi
results="$(realpath -m "${results:-gpu-bench-results.txt}")"
python="${PYTHON:-python3}"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
# An NVIDIA driver mounted with its Vulkan ICD where the loader does not
# look (this workplace's GPU machines): named to the loader.
nvidia_icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [ -z "${VK_DRIVER_FILES:-}${VK_ICD_FILENAMES:-}" ] && [ -e "$nvidia_icd" ] \
    && ! ls /usr/share/vulkan/icd.d/nvidia*.json /etc/vulkan/icd.d/nvidia*.json >/dev/null 2>&1; then
    export VK_DRIVER_FILES="$nvidia_icd"
fi
bash scripts/ensure-vulkan.sh ${prebuilt:+"$prebuilt"}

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

if [ -n "$prebuilt" ]; then
    unpacked="$(mktemp -d)"
    trap 'rm -rf "$unpacked"' EXIT
    for binary in pairloc pipeline-bench; do
        gzip -dc "$prebuilt/$binary.gz" >"$unpacked/$binary"
        chmod +x "$unpacked/$binary"
    done
    pairloc="$unpacked/pairloc"
    bench="$unpacked/pipeline-bench"
    built="prebuilt in $prebuilt, commit $(cat "$prebuilt/commit" 2>/dev/null || echo unknown)"
    # Binaries of another commit than the tree's scripts and fixtures: said
    # in the results, where a reader of the figures sees it.
    tree=$(git rev-parse --short HEAD 2>/dev/null || true)
    packed=$(cut -d' ' -f1 "$prebuilt/commit" 2>/dev/null || true)
    if [ -n "$tree" ] && [ -n "$packed" ] && [ "$tree" != "$packed" ]; then
        echo "# warning: the binaries are of commit $packed, this tree is at $tree: run scripts/gpu-bundle.sh again for this tree's" | tee -a "$results"
    fi
else
    echo "building (release)..."
    cargo build --release --bin pairloc --benches
    pairloc="$(bash scripts/target-dir.sh)/release/pairloc"
    bench=""
    built="built here"
fi
echo "# sections: $sections; binaries $built${quick:+; criterion --quick}" | tee -a "$results"

if wanted adapter; then
    section "adapter"
    record "$pairloc" info
    if command -v nvidia-smi >/dev/null; then
        record nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv
    fi
fi

if wanted backbone; then
    section "backbone (pairloc bench, synthetic ResNet34, 224x224)"
    record "$pairloc" bench --batch 1 --iters 50
    record "$pairloc" bench --batch 8 --iters 20
fi

if wanted frames; then
    section "learned frame (pairloc bench --localize, 10 000-image map)"
    record "$pairloc" bench --localize --iters 50
    section "hybrid frame (pairloc bench --localize --relpose hybrid, rendered 640x480 room, 30 candidates)"
    record "$pairloc" bench --localize --relpose hybrid --sift gpu --iters 40
fi

if wanted map; then
    section "map build (pairloc map build, 200 rendered 640x480 images, SIFT on the adapter, the bundled model)"
    room="$(mktemp -d)"
    "$pairloc" synth --out "$room" --rooms 1 --frames 300 --size 640x480 --train-sequences 2 --seed 11 >/dev/null
    for features in "" --no-features; do
        start=$(date +%s.%N)
        record "$pairloc" map build --weights models/pairloc-synth-r18.safetensors --dataset "$room" --out "$room/m.map" $features
        awk -v s="$start" -v e="$(date +%s.%N)" -v f="${features:-with features}" 'BEGIN { printf "map build (%s): %.1f s, %.1f images/s\n", f, e - s, 200 / (e - s) }' | tee -a "$results"
    done
    rm -rf "$room"
fi

if wanted criterion; then
    section "criterion (benches/pipeline.rs)"
    # Criterion's report lines: each benchmark's name and its time (or throughput).
    if [ -n "$bench" ]; then
        "$bench" --bench $quick 2>&1
    else
        cargo bench --bench pipeline -- $quick 2>&1
    fi | tee /dev/stderr | grep -vE '^Benchmarking' | grep -E '^[A-Za-z].*(\[|/)|time:|thrpt:|map build|skipping' >>"$results"
fi

if wanted peers; then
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
fi
echo
echo "results: $results"
