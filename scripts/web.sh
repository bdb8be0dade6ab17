#!/usr/bin/env bash
# Builds the browser page into target/web: the library for wasm32 through
# wasm-bindgen, beside web/index.html and web/app.js.
#
#   scripts/web.sh            build, and bundle a small map and the bundled model
#   scripts/web.sh --serve    the same, then serve it on http://localhost:8000
#                             (PORT=... to change; open it in a WebGPU browser)
#
# The bundle: models/pairloc-synth-r18.safetensors, a rendered room mapped
# with its local features (`pairloc synth`, 200 map images of 320x240 and a
# test walk; the page's default, in hybrid mode) and a map of the test
# fixtures' 7-Scenes layout (six 80x60 images, no features), each built
# here by the native `pairloc map build`; bundle.json names what the page
# loads at start, and any other model, map and features can be chosen in
# the page.
set -euo pipefail
cd "$(dirname "$0")/.."
# wasm-bindgen's CLI must match the crate web/Cargo.toml pins.
WASM_BINDGEN_VERSION=0.2.130
MODEL=models/pairloc-synth-r18.safetensors
DATASET=tests/fixtures/datasets/seven_scenes
out=target/web

if ! rustup target list --installed | grep -qx wasm32-unknown-unknown; then
    rustup target add wasm32-unknown-unknown
fi
if ! wasm-bindgen --version 2>/dev/null | grep -qx "wasm-bindgen $WASM_BINDGEN_VERSION"; then
    # A debug build: a third of the release build's time, and it
    # processes pairloc's module in seconds either way.
    cargo install -q --debug wasm-bindgen-cli --version "$WASM_BINDGEN_VERSION"
fi
cargo build -q --manifest-path web/Cargo.toml --lib --release --target wasm32-unknown-unknown --target-dir target
rm -rf "$out"
mkdir -p "$out"
wasm-bindgen --target web --out-dir "$out/pkg" target/wasm32-unknown-unknown/release/pairloc_web.wasm
cp web/index.html web/app.js "$out/"

# The bundle, made by the native build of the same sources.
cargo build -q --release --bin pairloc
pairloc="$(bash scripts/target-dir.sh)/release/pairloc"
bash scripts/ensure-vulkan.sh
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
cp "$MODEL" "$out/model.safetensors"
"$pairloc" map build --weights "$MODEL" --dataset "$DATASET" --no-features --out "$out/fixture.map" >/dev/null
mkdir -p "$out/map-images"
cp -r "$DATASET"/. "$out/map-images/"
# The room, mapped as a place is: eight walks of 100 frames around it
# (every 4th frame kept, as `pairloc demo` keeps), so that SIFT matches
# verify from most places; a ninth walk (seq-09) is the test one.
"$pairloc" synth --out "$out/room" --rooms 1 --frames 900 --train-sequences 8 --size 320x240 --seed 3 --train-stride 4 >/dev/null
"$pairloc" map build --weights "$MODEL" --dataset "$out/room" --out "$out/room.map" >/dev/null
printf '{"model": "model.safetensors", "map": "room.map", "features": "room.features", "images": "room/"}\n' > "$out/bundle.json"
echo "built $out (page, wasm $(du -h "$out/pkg/pairloc_web_bg.wasm" | cut -f1), bundled model and map)"

if [ "${1:-}" = "--serve" ]; then
    port="${PORT:-8000}"
    echo "serving http://localhost:$port (Ctrl-C to stop)"
    exec python3 -m http.server "$port" --bind 127.0.0.1 --directory "$out"
fi
