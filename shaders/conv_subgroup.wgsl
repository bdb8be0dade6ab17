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
// per ResNet34 forward; compile time grows with each step).
const SUBGROUP_WIDTH: u32 = 8u;
const SUBGROUP_PIXELS: u32 = 24u;

@compute @workgroup_size(8, 1, 1)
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
    let o0 = origin(m0 + 0u + lane);
    let o1 = origin(m0 + 8u + lane);
    let o2 = origin(m0 + 16u + lane);
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    var acc4 = vec4<f32>(0.0);
    var acc5 = vec4<f32>(0.0);
    var acc6 = vec4<f32>(0.0);
    var acc7 = vec4<f32>(0.0);
    var acc8 = vec4<f32>(0.0);
    var acc9 = vec4<f32>(0.0);
    var acc10 = vec4<f32>(0.0);
    var acc11 = vec4<f32>(0.0);
    var acc12 = vec4<f32>(0.0);
    var acc13 = vec4<f32>(0.0);
    var acc14 = vec4<f32>(0.0);
    var acc15 = vec4<f32>(0.0);
    var acc16 = vec4<f32>(0.0);
    var acc17 = vec4<f32>(0.0);
    var acc18 = vec4<f32>(0.0);
    var acc19 = vec4<f32>(0.0);
    var acc20 = vec4<f32>(0.0);
    var acc21 = vec4<f32>(0.0);
    var acc22 = vec4<f32>(0.0);
    var acc23 = vec4<f32>(0.0);
    for (var kh = 0u; kh < p.kernel_h; kh++) {
        for (var kw = 0u; kw < p.kernel_w; kw++) {
            let t0 = tap(o0, kh, kw);
            let t1 = tap(o1, kh, kw);
            let t2 = tap(o2, kh, kw);
            var k = k_group + (kh * p.kernel_w + kw) * p.in_c4 * 4u;
            for (var c = 0u; c < p.in_c4; c++) {
                let x0 = load_input(t0, in_off + c);
                let x1 = load_input(t1, in_off + c);
                let x2 = load_input(t2, in_off + c);
                let w0 = w(k, co_read);
                let w1 = w(k + 1u, co_read);
                let w2 = w(k + 2u, co_read);
                let w3 = w(k + 3u, co_read);
                k += 4u;
                acc0 = mac(acc0, subgroupBroadcast(x0, 0u), w0, w1, w2, w3);
                acc1 = mac(acc1, subgroupBroadcast(x0, 1u), w0, w1, w2, w3);
                acc2 = mac(acc2, subgroupBroadcast(x0, 2u), w0, w1, w2, w3);
                acc3 = mac(acc3, subgroupBroadcast(x0, 3u), w0, w1, w2, w3);
                acc4 = mac(acc4, subgroupBroadcast(x0, 4u), w0, w1, w2, w3);
                acc5 = mac(acc5, subgroupBroadcast(x0, 5u), w0, w1, w2, w3);
                acc6 = mac(acc6, subgroupBroadcast(x0, 6u), w0, w1, w2, w3);
                acc7 = mac(acc7, subgroupBroadcast(x0, 7u), w0, w1, w2, w3);
                acc8 = mac(acc8, subgroupBroadcast(x1, 0u), w0, w1, w2, w3);
                acc9 = mac(acc9, subgroupBroadcast(x1, 1u), w0, w1, w2, w3);
                acc10 = mac(acc10, subgroupBroadcast(x1, 2u), w0, w1, w2, w3);
                acc11 = mac(acc11, subgroupBroadcast(x1, 3u), w0, w1, w2, w3);
                acc12 = mac(acc12, subgroupBroadcast(x1, 4u), w0, w1, w2, w3);
                acc13 = mac(acc13, subgroupBroadcast(x1, 5u), w0, w1, w2, w3);
                acc14 = mac(acc14, subgroupBroadcast(x1, 6u), w0, w1, w2, w3);
                acc15 = mac(acc15, subgroupBroadcast(x1, 7u), w0, w1, w2, w3);
                acc16 = mac(acc16, subgroupBroadcast(x2, 0u), w0, w1, w2, w3);
                acc17 = mac(acc17, subgroupBroadcast(x2, 1u), w0, w1, w2, w3);
                acc18 = mac(acc18, subgroupBroadcast(x2, 2u), w0, w1, w2, w3);
                acc19 = mac(acc19, subgroupBroadcast(x2, 3u), w0, w1, w2, w3);
                acc20 = mac(acc20, subgroupBroadcast(x2, 4u), w0, w1, w2, w3);
                acc21 = mac(acc21, subgroupBroadcast(x2, 5u), w0, w1, w2, w3);
                acc22 = mac(acc22, subgroupBroadcast(x2, 6u), w0, w1, w2, w3);
                acc23 = mac(acc23, subgroupBroadcast(x2, 7u), w0, w1, w2, w3);
            }
        }
    }
    let out_off = group * p.group_output_stride;
    store_at(out_off, m0 + 0u, co4, acc0);
    store_at(out_off, m0 + 1u, co4, acc1);
    store_at(out_off, m0 + 2u, co4, acc2);
    store_at(out_off, m0 + 3u, co4, acc3);
    store_at(out_off, m0 + 4u, co4, acc4);
    store_at(out_off, m0 + 5u, co4, acc5);
    store_at(out_off, m0 + 6u, co4, acc6);
    store_at(out_off, m0 + 7u, co4, acc7);
    store_at(out_off, m0 + 8u, co4, acc8);
    store_at(out_off, m0 + 9u, co4, acc9);
    store_at(out_off, m0 + 10u, co4, acc10);
    store_at(out_off, m0 + 11u, co4, acc11);
    store_at(out_off, m0 + 12u, co4, acc12);
    store_at(out_off, m0 + 13u, co4, acc13);
    store_at(out_off, m0 + 14u, co4, acc14);
    store_at(out_off, m0 + 15u, co4, acc15);
    store_at(out_off, m0 + 16u, co4, acc16);
    store_at(out_off, m0 + 17u, co4, acc17);
    store_at(out_off, m0 + 18u, co4, acc18);
    store_at(out_off, m0 + 19u, co4, acc19);
    store_at(out_off, m0 + 20u, co4, acc20);
    store_at(out_off, m0 + 21u, co4, acc21);
    store_at(out_off, m0 + 22u, co4, acc22);
    store_at(out_off, m0 + 23u, co4, acc23);
}
