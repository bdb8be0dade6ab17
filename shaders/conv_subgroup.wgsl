// Compiled after conv.wgsl (its bindings and helpers), only on adapters
// with subgroup operations.

// Variant for CPU adapters with 8-wide subgroups (llvmpipe). On llvmpipe
// every storage or texture read at a non-constant index is a per-lane gather
// (8 scalar loads per component), far dearer than arithmetic. So a subgroup
// owns SUBGROUP_PIXELS output pixels and 8 x 4 output channels: each lane
// gathers one vec4 (4 input channels) of each of SUBGROUP_PIXELS / 8 pixels,
// nothing wasted, and hands them to the others with subgroupBroadcast (a
// register shuffle); it gathers its own 4 output channels' weights, which
// then serve all the pixels. Pixel blocks run along x so that consecutive
// workgroups share one weight slice in cache. 24 pixels measured best for
// speed against compile time (16: 252 ms, 24: 228 ms, 32: 221 ms, 40: 218 ms
// per ResNet34 forward; compile time grows with each step). SUBGROUP_WIDTH
// and SUBGROUP_PIXELS (a multiple of it) come from gpu/conv.rs, and the
// unroll blocks give each pixel its own accumulator register.
@compute @workgroup_size(SUBGROUP_WIDTH, 1, 1)
fn conv_subgroup(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let co4 = wg.y * SUBGROUP_WIDTH + lane;
    let co_read = min(co4, p.out_c4 - 1u);
    let flat = wg.z * nwg.x + wg.x;
    let group = flat / p.blocks_per_group;
    if (group >= p.groups) {
        return; // the overhang of the x/z split, whole workgroups
    }
    let m0 = (flat % p.blocks_per_group) * SUBGROUP_PIXELS;
    let in_off = group * p.group_input_stride;
    let k_group = group * p.kernel_h * p.kernel_w * p.in_c4 * 4u;
    // Lane `lane` gathers pixel r * SUBGROUP_WIDTH + lane of the block.
    //#unroll r SUBGROUP_ROWS
    let o{r} = origin(m0 + {r}u * SUBGROUP_WIDTH + lane);
    //#end
    //#unroll i SUBGROUP_PIXELS
    var acc{i} = vec4<f32>(0.0);
    //#end
    for (var kh = 0u; kh < p.kernel_h; kh++) {
        for (var kw = 0u; kw < p.kernel_w; kw++) {
            //#unroll r SUBGROUP_ROWS
            let t{r} = tap(o{r}, kh, kw);
            //#end
            var k = k_group + (kh * p.kernel_w + kw) * p.in_c4 * 4u;
            for (var c = 0u; c < p.in_c4; c++) {
                //#unroll r SUBGROUP_ROWS
                let x{r} = load_input(t{r}, in_off + c);
                //#end
                let w0 = w(k, co_read);
                let w1 = w(k + 1u, co_read);
                let w2 = w(k + 2u, co_read);
                let w3 = w(k + 3u, co_read);
                k += 4u;
                //#unroll i SUBGROUP_PIXELS
                acc{i} = mac(acc{i}, subgroupBroadcast(x{i/SUBGROUP_WIDTH}, {i%SUBGROUP_WIDTH}u), w0, w1, w2, w3);
                //#end
            }
        }
    }
    let out_off = group * p.group_output_stride;
    //#unroll i SUBGROUP_PIXELS
    store_at(out_off, m0 + {i}u, co4, acc{i});
    //#end
}
