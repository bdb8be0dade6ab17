#!/usr/bin/env bash
# Packs what scripts/gpu-bench.sh needs on a GPU machine that has no Rust,
# no crate or package registry and maybe no Vulkan loader (this
# workplace's lent NVIDIA machines: nothing outside them can be reached),
# so that the benchmarks run there from binaries built here:
#
#   bash scripts/gpu-bundle.sh [DIR]          (default: .gpu-bundle, git-ignored)
#
# DIR then holds, about 11 MB (what travels to such a machine is limited):
#   pairloc.gz         the release CLI, stripped
#   pipeline-bench.gz  the criterion benches (benches/pipeline.rs), stripped
#   commit             the commit they were built from
#   libvulkan1_*.deb the Vulkan loader, where apt-get can fetch it here
#                    (gpu-bench.sh unpacks it there when the machine has none)
# and the command that runs the benchmarks from it:
#   bash scripts/gpu-bench.sh --prebuilt DIR [--sections LIST] RESULTS
# The binaries are x86-64 Linux (glibc) ones, as built on this machine.
set -euo pipefail
cd "$(dirname "$0")/.."
dir="${1:-.gpu-bundle}"
mkdir -p "$dir"

echo "building (release)..."
cargo build --release --bin pairloc
# The bench binary's path, as cargo reports it (its name carries a hash).
bench=$(cargo bench --bench pipeline --no-run --message-format=json 2>/dev/null \
    | grep '"name":"pipeline"' | grep -o '"executable":"[^"]*"' | tail -1 | cut -d'"' -f4)
if [ -z "$bench" ] || [ ! -x "$bench" ]; then
    echo "cargo bench --no-run named no pipeline bench binary" >&2
    exit 1
fi
pack() {
    strip -o "$dir/$2" "$1"
    gzip -9 -f "$dir/$2"
}
pack "$(bash scripts/target-dir.sh)/release/pairloc" pairloc
pack "$bench" pipeline-bench
# The commit the binaries are of, for the results' header.
{ git rev-parse --short HEAD 2>/dev/null || echo unknown; } | tr -d '\n' >"$dir/commit"
git diff --quiet HEAD 2>/dev/null || echo " with uncommitted changes" >>"$dir/commit"

rm -f "$dir"/libvulkan1_*.deb
if command -v apt-get >/dev/null && (cd "$dir" && apt-get download -qq libvulkan1 2>/dev/null); then
    echo "with the Vulkan loader: $(ls "$dir"/libvulkan1_*.deb)"
else
    echo "no Vulkan loader packed (apt-get download libvulkan1 failed): the GPU machine must have its own" >&2
fi
du -sh "$dir"
echo "on the GPU machine, from the repository's root: bash scripts/gpu-bench.sh --prebuilt $dir RESULTS"
