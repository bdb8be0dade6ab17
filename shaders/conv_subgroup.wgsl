// Compiled after conv.wgsl (its bindings and helpers), only on adapters
// with subgroup operations.

// ---------------------------------------------------------------------------
// Variant for CPU adapters with 8-wide subgroups (llvmpipe): a subgroup owns 8
// output pixels and 8 x 4 output channels. On llvmpipe every storage or
// texture read at a non-constant index is a per-lane gather, so each lane
// reads a different pixel's 4 input channels (one gather, nothing wasted) and
// hands them to the others with subgroupBroadcast (a register shuffle), and
// reads its own 4 output channels' weights.
const SUBGROUP_WIDTH: u32 = 8u;

@compute @workgroup_size(8, 1, 1)
fn conv_subgroup(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let co4 = wg.x * SUBGROUP_WIDTH + lane;
    let co_read = min(co4, p.out_c4 - 1u);
    let m0 = block_index(wg, nwg) * SUBGROUP_WIDTH;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    var acc4 = vec4<f32>(0.0);
    var acc5 = vec4<f32>(0.0);
    var acc6 = vec4<f32>(0.0);
    var acc7 = vec4<f32>(0.0);
    for (var kh = 0u; kh < p.kernel_h; kh++) {
        for (var kw = 0u; kw < p.kernel_w; kw++) {
            let t = tap(m0 + lane, kh, kw);
            var k = (kh * p.kernel_w + kw) * p.in_c4 * 4u;
            for (var c = 0u; c < p.in_c4; c++) {
                let mine = load_input(t, c);
                let w0 = w(k, co_read);
                let w1 = w(k + 1u, co_read);
                let w2 = w(k + 2u, co_read);
                let w3 = w(k + 3u, co_read);
                k += 4u;
                acc0 = mac(acc0, subgroupBroadcast(mine, 0u), w0, w1, w2, w3);
                acc1 = mac(acc1, subgroupBroadcast(mine, 1u), w0, w1, w2, w3);
                acc2 = mac(acc2, subgroupBroadcast(mine, 2u), w0, w1, w2, w3);
                acc3 = mac(acc3, subgroupBroadcast(mine, 3u), w0, w1, w2, w3);
                acc4 = mac(acc4, subgroupBroadcast(mine, 4u), w0, w1, w2, w3);
                acc5 = mac(acc5, subgroupBroadcast(mine, 5u), w0, w1, w2, w3);
                acc6 = mac(acc6, subgroupBroadcast(mine, 6u), w0, w1, w2, w3);
                acc7 = mac(acc7, subgroupBroadcast(mine, 7u), w0, w1, w2, w3);
            }
        }
    }
    store(m0, co4, acc0);
    store(m0 + 1u, co4, acc1);
    store(m0 + 2u, co4, acc2);
    store(m0 + 3u, co4, acc3);
    store(m0 + 4u, co4, acc4);
    store(m0 + 5u, co4, acc5);
    store(m0 + 6u, co4, acc6);
    store(m0 + 7u, co4, acc7);
}
