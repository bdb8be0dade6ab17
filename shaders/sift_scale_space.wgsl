// SIFT's scale space beside the blurs (src/features/gpu.rs builds the
// passes; the separable Gaussian blurs and the difference of Gaussians
// are sift_blur.wgsl): the base image (optionally upsampled 2x) and the
// stride-2 subsample that starts each octave, as OpenCV's
// `buildGaussianPyramid` makes them.
//
// Both write the base as the blurs read it: an rgba32float texture of four
// pixels along a row a texel (sift_blur.wgsl). Invocations over the
// texels along a row, rows over y. sift_types.wgsl (`Plane`) and
// IMAGE_WORKGROUP are prepended by the host.

// Upsampling: the grey image. Halving: the layer it samples.
@group(0) @binding(0) var<storage, read> grey: array<f32>;
@group(0) @binding(3) var layer: texture_2d<f32>;
@group(0) @binding(1) var dst: texture_storage_2d<rgba32float, write>;
@group(0) @binding(2) var<uniform> plane: Plane;

// Whether texel `tx` of a row is in the plane. Its pixels past the row's
// end (the last texel's, when the width is not a multiple of 4) are
// whatever the kernel computes there; nothing reads them.
fn texel_in_plane(tx: u32, y: u32) -> bool {
    return 4u * tx < plane.width && y < plane.height;
}

// The next octave's base: every second pixel of the layer whose blur is
// twice the base's (OpenCV: a nearest-neighbour resize to half size, which
// for halving is exactly the even pixels). `plane` is the destination.
@compute @workgroup_size(IMAGE_WORKGROUP, 1, 1)
fn halve(@builtin(global_invocation_id) gid: vec3<u32>) {
    let y = gid.y;
    if (!texel_in_plane(gid.x, y)) {
        return;
    }
    // The source is at least 2 * width wide: pixels 8 tx .. 8 tx + 7 of
    // its row 2 y are its texels 2 tx and 2 tx + 1 (the second is past
    // the row only for pixels past this row's end).
    let last = i32(textureDimensions(layer).x) - 1;
    let a = textureLoad(layer, vec2<i32>(i32(2u * gid.x), i32(2u * y)), 0);
    let b = textureLoad(layer, vec2<i32>(min(i32(2u * gid.x + 1u), last), i32(2u * y)), 0);
    textureStore(dst, vec2<u32>(gid.x, y), vec4<f32>(a.x, a.z, b.x, b.z));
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
    let y = gid.y;
    if (!texel_in_plane(gid.x, y)) {
        return;
    }
    let sw = plane.width / 2u;
    let sh = plane.height / 2u;
    let ty = upsample_tap(y, sh);
    let sy = u32(ty.x);
    let sy1 = min(sy + 1u, sh - 1u);
    var t: vec4<f32>;
    for (var c = 0u; c < 4u; c++) {
        let tx = upsample_tap(min(4u * gid.x + c, plane.width - 1u), sw);
        let sx = u32(tx.x);
        let sx1 = min(sx + 1u, sw - 1u);
        let r0 = grey[sy * sw + sx] * (1.0 - tx.y) + grey[sy * sw + sx1] * tx.y;
        let r1 = grey[sy1 * sw + sx] * (1.0 - tx.y) + grey[sy1 * sw + sx1] * tx.y;
        t[c] = r0 * (1.0 - ty.y) + r1 * ty.y;
    }
    textureStore(dst, vec2<u32>(gid.x, y), t);
}
