// Pooling over NHWC activations (channels padded to vec4s, see conv.wgsl).

struct Params {
    batch: u32,
    in_h: u32,
    in_w: u32,
    c4: u32,
    out_h: u32,
    out_w: u32,
    kernel: u32,
    stride: u32,
    pad: u32,
    _unused0: u32,
    _unused1: u32,
    _unused2: u32,
}

@group(0) @binding(0) var<storage, read> input: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> output: array<vec4<f32>>;
@group(0) @binding(2) var<uniform> p: Params;

// Max pool, kernel x kernel, with stride and padding; padded taps are skipped
// (PyTorch pads with -inf). One invocation per output pixel and vec4 of
// channels; pixels over y and z (65535 workgroups per dimension). LANES
// (vec4s of channels) and ROWS (pixels) per workgroup come from gpu/mod.rs.
@compute @workgroup_size(LANES, ROWS, 1)
fn max_pool(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let c = gid.x;
    let m = gid.z * nwg.y * ROWS + gid.y;
    if (c >= p.c4 || m >= p.batch * p.out_h * p.out_w) {
        return;
    }
    let ow = m % p.out_w;
    let oh = (m / p.out_w) % p.out_h;
    let n = m / (p.out_w * p.out_h);
    var best = vec4<f32>(-0x1.fffffep+127f); // the lowest f32 (hex: exact, as browsers require)
    for (var kh = 0u; kh < p.kernel; kh++) {
        let ih = i32(oh * p.stride + kh) - i32(p.pad);
        if (ih < 0 || ih >= i32(p.in_h)) {
            continue;
        }
        for (var kw = 0u; kw < p.kernel; kw++) {
            let iw = i32(ow * p.stride + kw) - i32(p.pad);
            if (iw < 0 || iw >= i32(p.in_w)) {
                continue;
            }
            best = max(best, input[((n * p.in_h + u32(ih)) * p.in_w + u32(iw)) * p.c4 + c]);
        }
    }
    output[m * p.c4 + c] = best;
}

// Global average pool: output [batch][c4]. One invocation per image and vec4
// of channels.
@compute @workgroup_size(LANES, 1, 1)
fn global_avg_pool(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = gid.x;
    let n = gid.y;
    if (c >= p.c4 || n >= p.batch) {
        return;
    }
    let count = p.in_h * p.in_w;
    var sum = vec4<f32>(0.0);
    for (var i = 0u; i < count; i++) {
        sum += input[(n * count + i) * p.c4 + c];
    }
    output[n * p.c4 + c] = sum / f32(count);
}
