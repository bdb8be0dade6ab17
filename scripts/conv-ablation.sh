#!/usr/bin/env bash
# Where the subgroup convolution's time goes (docs/performance.md,
# "ablations"): builds pairloc with temporary edits of
# shaders/conv_subgroup.wgsl that drop one cost each (their outputs are
# wrong: timing only), times three layers with criterion and whole forwards
# with `pairloc bench`, alternating the variants, then ONNX Runtime when
# weights-tools' virtual environment is there. The shader is restored on
# exit, however the script ends.
#
#   scripts/conv-ablation.sh [ROUNDS]     (default 2 rounds of forwards)
set -euo pipefail
cd "$(dirname "$0")/.."
rounds="${1:-2}"
shader=shaders/conv_subgroup.wgsl
out=target/ablation
mkdir -p "$out"
cp "$shader" "$out/shipped.wgsl"
trap 'cp "$out/shipped.wgsl" "$shader"; touch "$shader"' EXIT
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

# Each variant: the shipped source with some of these replacements.
edit() {
    python3 - "$out/shipped.wgsl" "$shader" "$@" <<'EOF'
import sys
src, dst, *cuts = sys.argv[1:]
s = open(src).read()
def sub(old, new):
    global s
    assert old in s, f"ablation: {old!r} is not in the shader any more"
    s = s.replace(old, new)
for cut in cuts:
    if cut == "inputs":
        # Arithmetic on values the loop has anyway; input[0] keeps the binding.
        sub("let x{r} = load_input(t{r}, in_off + c);",
            "let x{r} = vec4<f32>(f32(c + lane + {r}u)) + bitcast<vec4<f32>>(vec4<u32>(t{r}.base)) + input[0];")
    elif cut == "weights":
        sub("let w0 = w(k, co_read);", "let w0 = vec4<f32>(f32(k + co_read));")
        for i in (1, 2, 3):
            sub(f"let w{i} = w(k + {i}u, co_read);", f"let w{i} = vec4<f32>(f32(k + {i}u + co_read));")
        sub("let out_off = group * p.group_output_stride;",
            "let out_off = group * p.group_output_stride;\n    acc0 += w(0u, 0u);")
    elif cut == "arithmetic":
        sub("acc{i} = mac(acc{i}, subgroupBroadcast(x{i/SUBGROUP_WIDTH}, {i%SUBGROUP_WIDTH}u), w0, w1, w2, w3);",
            "acc{i} = acc{i} + x{i/SUBGROUP_WIDTH} + w{i%4};")
    elif cut == "stores":
        sub("    //#unroll i SUBGROUP_PIXELS\n    store_at(out_off, m0 + {i}u, co4, acc{i});\n    //#end",
            "    var total = vec4<f32>(0.0);\n    //#unroll i SUBGROUP_PIXELS\n    total += acc{i};\n    //#end\n    store_at(out_off, m0, co4, total);")
    elif cut == "k-loop":
        sub("for (var c = 0u; c < p.in_c4; c++) {", "for (var c = 0u; c < p.in_c4 / 100000u; c++) {")
    else:
        sys.exit(f"ablation: unknown cut {cut}")
open(dst, "w").write(s)
EOF
}

variants=(shipped no-inputs no-weights no-loads skeleton empty-k)
cuts() {
    case "$1" in
        shipped) ;;
        no-inputs) echo inputs ;;
        no-weights) echo weights ;;
        no-loads) echo inputs weights ;;
        skeleton) echo inputs weights arithmetic stores ;;
        empty-k) echo k-loop ;;
    esac
}
layers='conv .*(layer1 3x3|layer2.0|layer3 3x3 256)'
for v in "${variants[@]}"; do
    # shellcheck disable=SC2046
    edit $(cuts "$v")
    cargo build -q --release --bin pairloc
    mkdir -p "$out/$v"
    cp "$(bash scripts/target-dir.sh)/release/pairloc" "$out/$v/pairloc"
    echo "== $v: criterion, three layers"
    cargo bench -q --bench kernels -- "$layers" 2>&1 | grep -E "^conv|time:" | grep -v "%\]" || true
done
cp "$out/shipped.wgsl" "$shader"
for round in $(seq "$rounds"); do
    for v in "${variants[@]}"; do
        echo "== round $round, $v: $("$out/$v/pairloc" bench --iters 15 2>&1 | grep 'ms per image')"
    done
done
venv=target/weights-tools-venv
if [ -x "$venv/bin/python" ]; then
    echo "== ONNX Runtime, same run: $("$venv/bin/python" weights-tools/bench_ort.py --threads 2 --iters 20 2>/dev/null | tail -1)"
fi
