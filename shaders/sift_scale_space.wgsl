// SIFT's scale space beside the blurs (src/features/gpu.rs builds the
// passes; the separable Gaussian blurs and the difference of Gaussians
// are sift_blur.wgsl): the base image (optionally upsampled 2x) and the
// stride-2 subsample that starts each octave, as OpenCV's
// `buildGaussianPyramid` makes them.
//
// Invocations over x along a row, rows over y. sift_types.wgsl (`Plane`)
// and IMAGE_WORKGROUP are prepended by the host.

@group(0) @binding(0) var<storage, read> src: array<f32>;
@group(0) @binding(1) var<storage, read_write> dst: array<f32>;
@group(0) @binding(2) var<uniform> plane: Plane;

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
    // The source is at least 2 * width wide.
    dst[y * plane.width + x] = src[(2u * y) * plane.source_width + 2u * x];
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
