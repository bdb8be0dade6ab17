// SIFT's separable Gaussian blurs (src/features/gpu.rs builds the passes):
// a row pass, then a column pass that writes the difference of Gaussians
// as well, with OpenCV's border (BORDER_REFLECT_101). The same recipe as
// OpenCV's `buildGaussianPyramid` / `buildDoGPyramid` and kornia-imgproc's
// CPU SIFT, so that the extrema are theirs: each layer is the previous one
// blurred by the incremental sigma, rows first, then columns, with
// `getGaussianKernel`'s taps.
//
// One module per blur: the host prepends its taps (`TAPS`, TAP_COUNT of
// them, as f32 literals) and the tap loop is unrolled over them. Loaded
// from a buffer in a loop, every tap was a per-lane load on llvmpipe and
// the window's shifts real moves; literal, the shifts are register
// renames and the taps immediates: both passes about a quarter faster
// (device times on llvmpipe, 640x480; docs/performance.md), the planes
// bit for bit the same.
//
// Invocations over x along a row, rows (or blocks of rows) over y.
// sift_types.wgsl (`Plane`), IMAGE_WORKGROUP, BLUR_BLOCK, TAP_COUNT and
// TAPS are prepended by the host.

@group(0) @binding(0) var<storage, read> src: array<f32>;
@group(0) @binding(1) var<storage, read_write> dst: array<f32>;
@group(0) @binding(2) var<uniform> plane: Plane;
// Column pass only: the layer below (the DoG's subtrahend) and the DoG.
// `previous` is only read, but declared read_write: layers 1..=3 share one
// buffer (for sift_orientation.wgsl), so it and `dst` may be ranges of the
// same buffer, and WebGPU lets a buffer be bound twice in a dispatch only
// when neither binding is read-only beside a writable one.
@group(0) @binding(4) var<storage, read_write> previous: array<f32>;
@group(0) @binding(5) var<storage, read_write> dog: array<f32>;

// OpenCV's BORDER_REFLECT_101 (gfedcb|abcdefgh|gfedcba), for offsets of
// less than one image size less a pixel, which the blurs' radii (at most
// 13, on planes of at least 16 pixels) keep to for every sample an output
// reads; samples beyond that (for a block's outputs past the end, which
// are not written) are clamped. A 1-pixel side reflects to 0.
fn reflect101(i: i32, n: i32) -> u32 {
    if (n == 1) {
        return 0u;
    }
    var j = i;
    if (j < 0) {
        j = -j;
    }
    if (j >= n) {
        j = 2 * n - j - 2;
    }
    return u32(clamp(j, 0, n - 1));
}

// BLUR_BLOCK (16, prepended by the host) outputs per invocation along the
// blur's direction, from a sliding window held in four vec4s: each sample
// is loaded once per block instead of once per tap and output, and the
// border reflection is only paid by blocks that reach a border. llvmpipe
// turns every load into one per lane, so a block of 16 (2r + 16 loads for
// 16 outputs) against 8 (2r + 8 for 8) takes about a tenth off the whole
// SIFT (measured on llvmpipe at 640x480; the same planes bit for bit).
struct Block {
    a: vec4<f32>,
    b: vec4<f32>,
    c: vec4<f32>,
    d: vec4<f32>,
}

// Outputs p0..p0+15 of the line of n samples at base + i * stride.
fn blur_block(base: u32, stride: u32, n: i32, p0: i32) -> Block {
    let r = i32(TAP_COUNT / 2u);
    let s = p0 - r;
    let inside = s >= 0 && p0 + i32(BLUR_BLOCK) - 1 + r < n;
    // The window before the first shift: (unused, x[s], ..., x[s + 14]).
    var wa = vec4<f32>(0.0, sample(base, stride, n, s, inside), sample(base, stride, n, s + 1, inside), sample(base, stride, n, s + 2, inside));
    var wb = vec4<f32>(sample(base, stride, n, s + 3, inside), sample(base, stride, n, s + 4, inside), sample(base, stride, n, s + 5, inside), sample(base, stride, n, s + 6, inside));
    var wc = vec4<f32>(sample(base, stride, n, s + 7, inside), sample(base, stride, n, s + 8, inside), sample(base, stride, n, s + 9, inside), sample(base, stride, n, s + 10, inside));
    var wd = vec4<f32>(sample(base, stride, n, s + 11, inside), sample(base, stride, n, s + 12, inside), sample(base, stride, n, s + 13, inside), sample(base, stride, n, s + 14, inside));
    var oa = vec4<f32>(0.0);
    var ob = vec4<f32>(0.0);
    var oc = vec4<f32>(0.0);
    var od = vec4<f32>(0.0);
    // Tap k: the window is now x[s + k .. s + k + 15], and output j gets
    // tap k of x[s + k + j]. Unrolled with literal taps, the window's
    // shifts are register renames.
    //#unroll k TAP_COUNT
    wa = vec4<f32>(wa.yzw, wb.x);
    wb = vec4<f32>(wb.yzw, wc.x);
    wc = vec4<f32>(wc.yzw, wd.x);
    wd = vec4<f32>(wd.yzw, sample(base, stride, n, s + {k} + 15, inside));
    oa += TAPS[{k}] * wa;
    ob += TAPS[{k}] * wb;
    oc += TAPS[{k}] * wc;
    od += TAPS[{k}] * wd;
    //#end
    return Block(oa, ob, oc, od);
}

fn sample(base: u32, stride: u32, n: i32, i: i32, inside: bool) -> f32 {
    let at = select(reflect101(i, n), u32(i), inside);
    return src[base + at * stride];
}

fn block_value(o: Block, j: u32) -> f32 {
    let q = j / 4u;
    let v = select(select(o.c, o.d, q == 3u), select(o.a, o.b, q == 1u), q < 2u);
    return v[j % 4u];
}

// One invocation per BLUR_BLOCK pixels of a row.
@compute @workgroup_size(IMAGE_WORKGROUP, 1, 1)
fn blur_rows(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x0 = gid.x * BLUR_BLOCK;
    let y = gid.y;
    if (x0 >= plane.width || y >= plane.height) {
        return;
    }
    let row = y * plane.width;
    let o = blur_block(row, 1u, i32(plane.width), i32(x0));
    for (var j = 0u; j < BLUR_BLOCK && x0 + j < plane.width; j++) {
        dst[row + x0 + j] = block_value(o, j);
    }
}

// One invocation per BLUR_BLOCK pixels of a column (neighbouring
// invocations read neighbouring pixels of a row).
@compute @workgroup_size(IMAGE_WORKGROUP, 1, 1)
fn blur_columns(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y0 = gid.y * BLUR_BLOCK;
    if (x >= plane.width || y0 >= plane.height) {
        return;
    }
    let o = blur_block(x, plane.width, i32(plane.height), i32(y0));
    for (var j = 0u; j < BLUR_BLOCK && y0 + j < plane.height; j++) {
        let i = (y0 + j) * plane.width + x;
        let v = block_value(o, j);
        if (plane.column_writes != COLUMN_DOG) {
            dst[i] = v;
        }
        if (plane.column_writes != COLUMN_GAUSSIAN) {
            dog[i] = v - previous[i];
        }
    }
}
