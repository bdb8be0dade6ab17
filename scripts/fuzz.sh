#!/usr/bin/env bash
# Runs every cargo-fuzz target in fuzz/ for RUNS inputs each (default 20000,
# a short run; the note's long run used 1000000). Builds with the stable
# toolchain (RUSTC_BOOTSTRAP lets cargo-fuzz pass its flags), unoptimised
# with debug assertions and overflow checks (quick to build; an overflow is
# a finding), and without a sanitizer: the targets look for panics, hangs
# and unbounded allocation in safe Rust, which needs no AddressSanitizer.
#   scripts/fuzz.sh [RUNS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked --quiet
runs="${1:-20000}"
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    mapfile -t targets < <(RUSTC_BOOTSTRAP=1 cargo fuzz list)
fi
export RUSTC_BOOTSTRAP=1
cargo fuzz build --dev -s none
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t"
    # -rss_limit_mb and -malloc_limit_mb: a reader that allocates by a
    # length field it did not check fails here.
    log="artifacts/$t.log"
    mkdir -p artifacts
    if ! cargo fuzz run --dev -s none "$t" "corpus/$t" -- -runs="$runs" -max_len=4096 -timeout=10 \
        -rss_limit_mb=2048 -malloc_limit_mb=1024 -print_final_stats=1 >"$log" 2>&1; then
        tail -40 "$log" >&2
        echo "fuzz target $t failed (log: fuzz/$log)" >&2
        exit 1
    fi
    grep -E "^stat::(number_of_executed_units|peak_rss_mb)" "$log" | tr '\n' ' '
    echo "fuzz target $t: $runs inputs, no failure"
done
