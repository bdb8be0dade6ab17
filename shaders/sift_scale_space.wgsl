// SIFT's Gaussian scale space (src/features/gpu.rs builds the passes):
// the base image (optionally upsampled 2x), separable Gaussian blurs with
// OpenCV's border (BORDER_REFLECT_101), the difference of Gaussians written
// by the column pass, and the stride-2 subsample that starts each octave.
// The same recipe as OpenCV's `buildGaussianPyramid` / `buildDoGPyramid`
// and kornia-imgproc's CPU SIFT, so that the extrema are theirs: each layer
// is the previous one blurred by the incremental sigma, the taps come from
// the host (`getGaussianKernel`'s values), rows first, then columns.
//
// Invocations over x along a row, rows (or blocks of rows) over y.
// IMAGE_WORKGROUP and BLUR_BLOCK are prepended by the host.

struct Plane {
    width: u32,
    height: u32,
    // Blur: taps in the `taps` array start here, and the half width.
    taps_first: u32,
    radius: u32,
    // Column pass: 1 writes `dog = blurred - previous` as well.
    with_dog: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<storage, read> src: array<f32>;
@group(0) @binding(1) var<storage, read_write> dst: array<f32>;
@group(0) @binding(2) var<uniform> plane: Plane;
@group(0) @binding(3) var<storage, read> taps: array<f32>;
// Column pass only: the layer below (the DoG's subtrahend) and the DoG.
@group(0) @binding(4) var<storage, read> previous: array<f32>;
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
    let r = i32(plane.radius);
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
    for (var k = 0; k <= 2 * r; k++) {
        // Now the window is x[s + k .. s + k + 15]: output j gets tap k of x[s + k + j].
        wa = vec4<f32>(wa.yzw, wb.x);
        wb = vec4<f32>(wb.yzw, wc.x);
        wc = vec4<f32>(wc.yzw, wd.x);
        wd = vec4<f32>(wd.yzw, sample(base, stride, n, s + k + 15, inside));
        let t = taps[plane.taps_first + u32(k)];
        oa += t * wa;
        ob += t * wb;
        oc += t * wc;
        od += t * wd;
    }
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
        dst[i] = v;
        if (plane.with_dog == 1u) {
            dog[i] = v - previous[i];
        }
    }
}

// The next octave's base: every second pixel of the layer whose blur is
// twice the base's (OpenCV: a nearest-neighbour resize to half size, which
// for halving is exactly the even pixels). `plane` is the destination.
@compute @workgroup_size(IMAGE_WORKGROUP, 1, 1)
fn halve(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= plane.width || y >= plane.height) {
        return;
    }
    // The source is at least 2 * width wide; its row length is passed in
    // `taps_first` (the halving pass has no taps).
    dst[y * plane.width + x] = src[(2u * y) * plane.taps_first + 2u * x];
}

// Bilinear 2x upsampling (OpenCV's INTER_LINEAR resize: the source
// coordinate of output d is d / 2 - 0.25, clamped at the borders), for
// images whose short side is under FeatureOptions::upsample_below.
// `plane` is the destination; the source is half its size.
fn upsample_tap(d: u32, n: u32) -> vec2<f32> {
    // (first source index, weight of the next one)
    let odd = d & 1u;
    var s = i32(d >> 1u) - i32(odd ^ 1u);
    var f = select(0.75, 0.25, odd == 1u);
    if (s < 0) {
        f = 0.0;
        s = 0;
    }
    if (s >= i32(n) - 1) {
        f = 0.0;
        s = i32(n) - 1;
    }
    return vec2<f32>(f32(s), f);
}

@compute @workgroup_size(IMAGE_WORKGROUP, 1, 1)
fn upsample(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= plane.width || y >= plane.height) {
        return;
    }
    let sw = plane.width / 2u;
    let sh = plane.height / 2u;
    let tx = upsample_tap(x, sw);
    let ty = upsample_tap(y, sh);
    let sx = u32(tx.x);
    let sy = u32(ty.x);
    let sx1 = min(sx + 1u, sw - 1u);
    let sy1 = min(sy + 1u, sh - 1u);
    let r0 = src[sy * sw + sx] * (1.0 - tx.y) + src[sy * sw + sx1] * tx.y;
    let r1 = src[sy1 * sw + sx] * (1.0 - tx.y) + src[sy1 * sw + sx1] * tx.y;
    dst[y * plane.width + x] = r0 * (1.0 - ty.y) + r1 * ty.y;
}
