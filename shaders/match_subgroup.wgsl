// Compiled after match.wgsl (its bindings and helpers), only on adapters
// with SUBGROUP_WIDTH-wide subgroups.

// Variant for CPU adapters with 8-wide subgroups (llvmpipe). The tiled
// kernel reads each B word from workgroup memory at a loop-carried index,
// which llvmpipe turns into one scalar load per lane although every lane
// reads the same word: 8 loads per word used. Here a subgroup owns
// LANE_ROWS * SUBGROUP_WIDTH rows of A, LANE_ROWS per lane (row
// lane + r * SUBGROUP_WIDTH), and walks B SUBGROUP_WIDTH rows at a time:
// lane l gathers B row (start + l), a different row per lane so no load is
// wasted, and subgroupBroadcast (a register shuffle) hands each row to
// every lane, where it scores against all of the lane's rows.
//
// In f32, not as packed bytes: llvmpipe has no 4 x 8-bit dot product, so
// dot4U8Packed is four extracts and four 32-bit integer multiplies a word
// for each (A, B) pair, where here a B word is unpacked once a pass, after
// its broadcast, for all of the lane's rows, and each product is one
// fma(). (Mesa 22.3's llvmpipe lowers fma to a multiply and an add,
// NIR's lower_ffma32: the kernel's JIT code holds vmulps and vaddps and
// no vfmadd, so a product costs two vector
// instructions there; on GPUs it is one.) The scores stay exact and equal
// the CPU's bit for bit: the bytes are integers, every product and partial
// sum an integer below 128 * 255^2 < 2^24, which f32 holds exactly
// whatever the order of the additions, fused or not.
//
// A load of a different word per lane costs llvmpipe a scalar loop over
// the lanes, so the more A rows a B row is scored against once gathered,
// the better; the accumulators of PASS_ROWS B rows x LANE_ROWS A rows stay
// in registers, and the block's SUBGROUP_WIDTH B rows take
// SUBGROUP_WIDTH / PASS_ROWS passes, each gathering its words again
// (from texels since: see set_texels, and SubgroupTile in src/matching/mod.rs).
// Measured on llvmpipe (LLVM 15, 256 bits, AVX2; 5 pairs of 1024 x 1024,
// one run, the variants alternating): the packed kernel with 2 rows a
// lane 118 ms; f32 with 2 rows 87 ms, 4 rows 61-68 ms, 8 rows 61-64 ms
// (and a slower shader compile); on the AVX-512 Xeon of 2026-12-21, 3 rows
// of 4 B rows a pass beat 4 of 2, and on 2026-12-22 3 of 8, the block in
// one pass, beat 3 of 4; on the AVX2 EPYC of 2026-12-23 6 of 1 beat 3 of
// 8 (SubgroupTile in src/matching/mod.rs: LANE_ROWS and PASS_ROWS are its
// constants, the host's choice). The
// same scores as the tiled kernel and the CPU, rows offered in increasing
// order (ties to the lower index).
// Rows past B's end are loaded clamped and never offered.

// The sets' descriptors again, as texels of
// four packed words, TEXTURE_ROW_DESCRIPTORS descriptors to a texture row,
// DESCRIPTOR_TEXELS texels each: where B rows are gathered, a different
// row per lane. llvmpipe gathers a storage word lane by lane, a scalar
// load each, and a texel fetch of four words costs about as much (measured
// on the SIFT blurs: docs/performance.md), so a B row takes 8 fetches
// where it took 32 loads. A rows stay in the buffer:
// they are loaded once per task.
@group(0) @binding(12) var set_texels: texture_2d<u32>;

// Four packed descriptor bytes as four exact f32s.
fn bytes_f32(word: u32) -> vec4<f32> {
    return vec4<f32>(unpack4xU8(word));
}

// Word `w` of the descriptor buffer, so.
fn word_f32(w: u32) -> vec4<f32> {
    return bytes_f32(descriptors[w]);
}

// Texel `q` of descriptor `row` of the sets.
fn set_texel(row: u32, q: u32) -> vec4<u32> {
    let at = vec2<u32>((row % TEXTURE_ROW_DESCRIPTORS) * DESCRIPTOR_TEXELS + q, row / TEXTURE_ROW_DESCRIPTORS);
    return textureLoad(set_texels, at, 0);
}

// The largest `v` of the subgroup's lanes, from a broadcast of each (a
// constant lane: an extract on llvmpipe). Slightly faster there than
// subgroupMax: 30 neighbouring pairs of 640x480 renders, fastest of 10,
// 48.6 / 49.0 ms against 49.7 / 50.0 (2026-12-24, the 2-core EPYC).
fn subgroup_max(v: u32) -> u32 {
    var m = v;
    //#unroll l SUBGROUP_WIDTH
    m = max(m, subgroupBroadcast(v, {l}u));
    //#end
    return m;
}

// acc + dot(a, b), as four multiply-adds (exact here: see above).
fn fma4(a: vec4<f32>, b: vec4<f32>, acc: f32) -> f32 {
    return fma(a.w, b.w, fma(a.z, b.z, fma(a.y, b.y, fma(a.x, b.x, acc))));
}

@compute @workgroup_size(SUBGROUP_WIDTH)
fn nearest_two_subgroup(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let task_id = task_index(wg, groups);
    if (task_id >= params.tasks) {
        return; // whole workgroups past the last task
    }
    let task = tasks[task_id];
    // The lane's A rows, unpacked once, as named values (llvmpipe turns
    // an indexed array into per-lane memory gathers).
    //#unroll r LANE_ROWS
    let row{r} = a_row(task, lane + {r}u * SUBGROUP_WIDTH) * D4;
    //#unroll j D4
    let a{r}_{j/4}_{j%4} = word_f32(row{r} + {j}u); // word j%4 of texel j/4
    //#end
    // The running two best of each row, as plain variables: llvmpipe
    // keeps a struct passed through a function in memory (measured 2x
    // slower). Scores as i32 so that -1 marks "none yet" below any real score.
    var best{r} = -1;
    var second{r} = -1;
    var index{r} = NO_INDEX;
    // The row's part of its reverse keys (match.wgsl). A lane's rows past
    // the task's end are its last row again (a_row clamps), with the same
    // score and a smaller tag: they never win a key.
    let tag{r} = REVERSE_ROW_MASK - (lane + {r}u * SUBGROUP_WIDTH);
    //#end
    for (var start = 0u; start < task.b_rows; start += SUBGROUP_WIDTH) {
        let own = task.b_first + min(start + lane, task.b_rows - 1u);
        let rows = min(SUBGROUP_WIDTH, task.b_rows - start);
        // The reverse key of B row (start + lane): the best of the task's
        // A rows for it, formed in the pass that scores it.
        var reverse_key = 0u;
        //#unroll h PASSES
        {
            //#unroll k PASS_ROWS
            //#unroll r LANE_ROWS
            var s{k}_{r} = 0.0;
            //#end
            //#end
            //#unroll q DESCRIPTOR_TEXELS
            {
                let texel = set_texel(own, {q}u);
                //#unroll w 4
                {
                    // The packed word is broadcast, then unpacked: one
                    // shuffle where a vec4<f32> took four (llvmpipe's code
                    // for a constant lane: 1-2 instructions a component).
                    //#unroll k PASS_ROWS
                    let x{k} = bytes_f32(subgroupBroadcast(texel[{w}], {h}u * PASS_ROWS + {k}u));
                    //#unroll r LANE_ROWS
                    s{k}_{r} = fma4(a{r}_{q}_{w}, x{k}, s{k}_{r});
                    //#end
                    //#end
                }
                //#end
            }
            //#end
            //#unroll k PASS_ROWS
            //#unroll r LANE_ROWS
            {
                let column = {h}u * PASS_ROWS + {k}u;
                let s = i32(s{k}_{r});
                if (column < rows && s > best{r}) {
                    second{r} = best{r};
                    best{r} = s;
                    index{r} = start + column;
                } else if (column < rows && s > second{r}) {
                    second{r} = s;
                }
            }
            //#end
            //#end
            // The mutual check's direction back in the same pass: the
            // subgroup's best row for each B row scored, one reduction a
            // B row (a register shuffle each, where the tiled kernel
            // goes through workgroup memory).
            //#unroll k PASS_ROWS
            {
                var top = 0u;
                //#unroll r LANE_ROWS
                top = max(top, (u32(s{k}_{r}) << REVERSE_ROW_BITS) | tag{r});
                //#end
                top = subgroup_max(top);
                reverse_key = select(reverse_key, top, lane == {h}u * PASS_ROWS + {k}u);
            }
            //#end
        }
        //#end
        if (params.mutual == MUTUAL_BY_KEYS && start + lane < task.b_rows) {
            reverse_keys[task.key_first + start + lane] = reverse_key;
        }
    }
    //#unroll r LANE_ROWS
    if (lane + {r}u * SUBGROUP_WIDTH < task.a_rows) {
        nearest[task.out_first + lane + {r}u * SUBGROUP_WIDTH] = Nearest(index{r}, f32(best{r}), f32(second{r}), 0u);
    }
    //#end
}
