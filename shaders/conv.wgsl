// Convolution as an implicit GEMM over NHWC activations, with the folded
// BatchNorm bias, an optional residual add and an optional ReLU fused into
// the store.
//
// Layouts (every channel count is padded to a multiple of 4 with zeros, so
// one vec4 holds 4 channels and the padding stays zero through the network):
//   input    [batch][in_h][in_w][in_c4]          vec4 over channels
//   weights  [kernel_h][kernel_w][in_c4*4][out_c4] vec4 over output channels
//   bias     [out_c4]
//   residual [batch][out_h][out_w][out_c4]  (read only when FLAG_RESIDUAL)
//   output   [batch][out_h][out_w][out_c4]
// A GEMM row m is one output pixel (n, oh, ow) flattened; a GEMM column is an
// output channel; K runs over (kh, kw, input channel).

struct Params {
    batch: u32,
    in_h: u32,
    in_w: u32,
    in_c4: u32,
    out_h: u32,
    out_w: u32,
    out_c4: u32,
    kernel_h: u32,
    kernel_w: u32,
    stride: u32,
    pad: u32,
    flags: u32,
    // Grouped GEMMs (the 16 of a Winograd convolution; subgroup kernel only):
    // group g reads input at g * group_input_stride, weight rows from
    // g * kernel_h * kernel_w * in_c4 * 4, writes at g * group_output_stride.
    groups: u32,
    blocks_per_group: u32,
    group_input_stride: u32,
    group_output_stride: u32,
}


@group(0) @binding(0) var<storage, read> input: array<vec4<f32>>;
@group(0) @binding(1) var weight_tex: texture_2d<f32>;

// Weight row k (a K index), vec4 column co4. Texel fetches gather without
// branches on llvmpipe, where storage loads at a non-constant index loop over lanes.
fn w(k: u32, co4: u32) -> vec4<f32> {
    return textureLoad(weight_tex, vec2<u32>(co4, k), 0);
}
@group(0) @binding(2) var<storage, read> bias: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> residual: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> output: array<vec4<f32>>;
@group(0) @binding(5) var<uniform> p: Params;

// The input position an output pixel's kernel window starts at (top-left
// tap, may lie in the padding), computed once per pixel.
struct Origin {
    n: u32,
    ih: i32,
    iw: i32,
}

fn origin(m: u32) -> Origin {
    let ow = m % p.out_w;
    let rest = m / p.out_w;
    let oh = rest % p.out_h;
    let n = rest / p.out_h;
    return Origin(n, i32(oh * p.stride) - i32(p.pad), i32(ow * p.stride) - i32(p.pad));
}

// Where a pixel reads its input for tap (kh, kw): the vec4 index of channel
// 0, and whether the tap falls inside the image (else it reads zero padding).
struct Tap {
    base: u32,
    inside: bool,
}

fn tap(o: Origin, kh: u32, kw: u32) -> Tap {
    let ih = o.ih + i32(kh);
    let iw = o.iw + i32(kw);
    let inside = ih >= 0 && iw >= 0 && ih < i32(p.in_h) && iw < i32(p.in_w) && o.n < p.batch;
    let base = select(0u, ((o.n * p.in_h + u32(ih)) * p.in_w + u32(iw)) * p.in_c4, inside);
    return Tap(base, inside);
}

fn load_input(t: Tap, c: u32) -> vec4<f32> {
    return select(vec4<f32>(0.0), input[t.base + c], t.inside);
}

// out += x[0] * w0 + x[1] * w1 + x[2] * w2 + x[3] * w3: four input channels
// times four weight rows of four output channels each.
fn mac(acc: vec4<f32>, x: vec4<f32>, w0: vec4<f32>, w1: vec4<f32>, w2: vec4<f32>, w3: vec4<f32>) -> vec4<f32> {
    return acc + x.x * w0 + x.y * w1 + x.z * w2 + x.w * w3;
}

fn store(m: u32, co4: u32, acc: vec4<f32>) {
    store_at(0u, m, co4, acc);
}

fn store_at(offset: u32, m: u32, co4: u32, acc: vec4<f32>) {
    let npix = p.batch * p.out_h * p.out_w;
    if (m >= npix || co4 >= p.out_c4) {
        return;
    }
    let index = offset + m * p.out_c4 + co4;
    var v = acc + bias[co4];
    if ((p.flags & FLAG_RESIDUAL) != 0u) {
        v = v + residual[index];
    }
    if ((p.flags & FLAG_RELU) != 0u) {
        v = max(v, vec4<f32>(0.0));
    }
    output[index] = v;
}

// Pixel blocks are spread over y and z because one grid dimension holds at
// most 65535 workgroups.
fn block_index(wg: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wg.z * nwg.y + wg.y;
}

// ---------------------------------------------------------------------------
// Variant for CPU adapters (llvmpipe): a workgroup owns 4 output pixels, so
// every input read is the same for all its lanes (one scalar load and a
// broadcast); each lane owns 4 output channels, so the per-lane weight reads
// are reused 4 times from registers. UNIFORM_LANES and UNIFORM_PIXELS come
// from gpu/conv.rs.
@compute @workgroup_size(UNIFORM_LANES, 1, 1)
fn conv_uniform_input(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let co4 = wg.x * UNIFORM_LANES + lid.x;
    let co_read = min(co4, p.out_c4 - 1u);
    let m0 = block_index(wg, nwg) * UNIFORM_PIXELS;
    //#unroll i UNIFORM_PIXELS
    var acc{i} = vec4<f32>(0.0);
    let o{i} = origin(m0 + {i}u);
    //#end
    for (var kh = 0u; kh < p.kernel_h; kh++) {
        for (var kw = 0u; kw < p.kernel_w; kw++) {
            //#unroll i UNIFORM_PIXELS
            let t{i} = tap(o{i}, kh, kw);
            //#end
            var k = (kh * p.kernel_w + kw) * p.in_c4 * 4u;
            for (var c = 0u; c < p.in_c4; c++) {
                let w0 = w(k, co_read);
                let w1 = w(k + 1u, co_read);
                let w2 = w(k + 2u, co_read);
                let w3 = w(k + 3u, co_read);
                k += 4u;
                //#unroll i UNIFORM_PIXELS
                acc{i} = mac(acc{i}, load_input(t{i}, c), w0, w1, w2, w3);
                //#end
            }
        }
    }
    //#unroll i UNIFORM_PIXELS
    store(m0 + {i}u, co4, acc{i});
    //#end
}

// ---------------------------------------------------------------------------
// Variant for GPUs: a 16x16 workgroup computes a 64-pixel x 64-channel tile.
// Each step stages 16 K values of the tile's pixels (A) and weights (B) in
// workgroup memory; each invocation then accumulates 4 pixels x 4 channels.
// TILE_PIXELS, TILE_CO4 and TILE_KV (the K step in vec4s of input
// channels) come from gpu/conv.rs, which checks that one vec4 per
// invocation stages each tile.
var<workgroup> tile_a: array<array<vec4<f32>, TILE_KV>, TILE_PIXELS>;  // [pixel][k vec4]
var<workgroup> tile_b: array<array<vec4<f32>, TILE_CO4>, TILE_KV * 4u>; // [k scalar][co4]

@compute @workgroup_size(TILE_CO4, TILE_PIXELS / 4u, 1)
fn conv_tiled(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let local = lid.y * TILE_CO4 + lid.x;
    let co4_first = wg.x * TILE_CO4;
    let m_first = block_index(wg, nwg) * TILE_PIXELS;
    let taps = p.kernel_h * p.kernel_w;
    let k_vec4s = taps * p.in_c4;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    for (var kv0 = 0u; kv0 < k_vec4s; kv0 += TILE_KV) {
        // Stage A: TILE_PIXELS pixels x TILE_KV vec4s, one vec4 per invocation.
        {
            let pixel = local / TILE_KV;
            let kv = kv0 + local % TILE_KV;
            var value = vec4<f32>(0.0);
            if (kv < k_vec4s) {
                let t = kv / p.in_c4;
                let c = kv % p.in_c4;
                value = load_input(tap(origin(m_first + pixel), t / p.kernel_w, t % p.kernel_w), c);
            }
            tile_a[pixel][local % TILE_KV] = value;
        }
        // Stage B: TILE_KV * 4 scalar K rows x TILE_CO4 vec4s of output channels.
        {
            let k_row = local / TILE_CO4;
            let co4 = co4_first + local % TILE_CO4;
            let k = kv0 * 4u + k_row;
            var value = vec4<f32>(0.0);
            if (k < k_vec4s * 4u && co4 < p.out_c4) {
                value = w(k, co4);
            }
            tile_b[k_row][local % TILE_CO4] = value;
        }
        workgroupBarrier();
        for (var j = 0u; j < TILE_KV; j++) {
            let w0 = tile_b[j * 4u][lid.x];
            let w1 = tile_b[j * 4u + 1u][lid.x];
            let w2 = tile_b[j * 4u + 2u][lid.x];
            let w3 = tile_b[j * 4u + 3u][lid.x];
            acc0 = mac(acc0, tile_a[lid.y * 4u][j], w0, w1, w2, w3);
            acc1 = mac(acc1, tile_a[lid.y * 4u + 1u][j], w0, w1, w2, w3);
            acc2 = mac(acc2, tile_a[lid.y * 4u + 2u][j], w0, w1, w2, w3);
            acc3 = mac(acc3, tile_a[lid.y * 4u + 3u][j], w0, w1, w2, w3);
        }
        workgroupBarrier();
    }
    let co4 = co4_first + lid.x;
    let m = m_first + lid.y * 4u;
    store(m, co4, acc0);
    store(m + 1u, co4, acc1);
    store(m + 2u, co4, acc2);
    store(m + 3u, co4, acc3);
}
