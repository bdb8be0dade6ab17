#!/usr/bin/env bash
# Installs what the tests need (a Vulkan driver; the pinned Python packages
# of weights-tools) and runs every test: the Rust suite, then the trainer's
# pytest suite (which runs the release binary the first step built), then
# the Python package's (built from the checkout with pip).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/ensure-vulkan.sh
# Mesa's WSI complains on stderr without it; compute needs no display.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
# lavapipe runs every conv variant: a variant that cannot open is a failure
# here, not a skip (tests/kernels.rs).
export PAIRLOC_REQUIRE_ALL_VARIANTS=1
cargo test --release "$@"
# The kernel tests once more with naga's shader bounds checks on (release
# builds leave them out; see Gpu::shader): an index that the kernels' own
# guards miss then reads zero and fails a reference comparison.
PAIRLOC_SHADER_BOUNDS_CHECKS=1 cargo test --release --test kernels --test parity_torchvision --test head \
    --test retrieval --test matching --test gpu_sift "$@"
# And the GPU-resident query path's kernels (normalisation, the head's gather).
PAIRLOC_SHADER_BOUNDS_CHECKS=1 cargo test --release --test localize "$@" -- gpu_resident
# The Python tests run the release binary the Rust step built, wherever
# cargo put it.
export PAIRLOC_BIN="${PAIRLOC_BIN:-$(bash scripts/target-dir.sh)/release/pairloc}"
# The trainer's tests run in a virtual environment (stock Debian 12 and
# Ubuntu 24.04 refuse pip installs into the system Python, PEP 668); it sees
# the system's packages, so a torch already installed is not fetched again.
make_venv() {
    if ! python3 -m venv "$@" 2>/dev/null; then
        # Debian's python3 ships venv separately.
        apt-get install -y -q python3-venv >/dev/null
        python3 -m venv "$@"
    fi
}
venv=target/weights-tools-venv
if [ ! -x "$venv/bin/python" ]; then
    make_venv --system-site-packages "$venv"
fi
"$venv/bin/python" -m pip install -q --disable-pip-version-check -r weights-tools/requirements.txt
"$venv/bin/python" -m pytest -q weights-tools/tests
# The Python package as a user installs it (`pip install ./python`, into a
# fresh virtual environment, with pytest and Ray), then its tests against
# the CLI, on a two-node Ray cluster among them. The shared target folder
# lets maturin's cargo reuse what the steps above compiled.
echo "building the Python package (pip install ./python)..."
pyvenv=target/python-venv
make_venv --clear "$pyvenv"
CARGO_TARGET_DIR="$(bash scripts/target-dir.sh)" "$pyvenv/bin/python" -m pip install -q --disable-pip-version-check "./python[test]"
"$pyvenv/bin/python" -m pytest -q python/tests
