// SIFT's gradients (src/features/gpu.rs): the magnitude and direction of
// every pixel of an octave's Gaussian layers 1..=OCTAVE_LAYERS, the layers
// keypoints are found in, once, for the orientation histograms and the
// descriptors to read. Each of their window samples took four per-lane
// texel fetches, a square root and an arctangent; it now takes one fetch.
// Windows overlap, and a 640x480 frame's orientations and 1 024
// descriptors take more samples than those layers have pixels: on
// llvmpipe this pass costs 9 ms and saves the two readers 22
// (docs/performance.md).
//
// The same f32 operations as the samples did (OpenCV's `calcSIFTDescriptor`
// and `calcOrientationHist`): dx = L(x + 1) - L(x - 1), dy = L(y - 1) -
// L(y + 1), the magnitude sqrt(dx^2 + dy^2), the direction fastAtan2(dy,
// dx) in degrees, so the histograms are what they were.
//
// Written two pixels a texel, (magnitude, direction) each. One invocation
// per texel column of GRADIENT_ROWS rows, sliding down so that each row
// fetches three texels (below, left, right) rather than five; invocations
// in a line (`line_index`: a workgroup per row left lanes idle on small
// octaves, and llvmpipe pays per workgroup). Pixels on the layer's border
// (no neighbour on one side) get whatever the clamped fetches give: both
// readers sample rows and columns 1 .. n - 2 only. sift_types.wgsl,
// IMAGE_WORKGROUP, GRADIENT_ROWS and OCTAVE_LAYERS are prepended by the
// host.

@group(0) @binding(0) var gauss: texture_2d_array<f32>;
@group(0) @binding(1) var gradients: texture_storage_2d_array<rgba32float, write>;
@group(0) @binding(2) var<uniform> plane: Plane;

@compute @workgroup_size(IMAGE_WORKGROUP, 1, 1)
fn gradients_of_layers(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let texels = row_texels(plane.width);
    let strips = (plane.height + GRADIENT_ROWS - 1u) / GRADIENT_ROWS;
    let i = line_index(gid, groups);
    if (i >= texels * strips * u32(OCTAVE_LAYERS)) {
        return;
    }
    let tx = i32(i % texels);
    let layer = i32(i / (texels * strips));
    let first = i32(((i / texels) % strips) * GRADIENT_ROWS);
    let end = min(first + i32(GRADIENT_ROWS), i32(plane.height));
    let last_texel = i32(texels) - 1;
    let last_row = i32(plane.height) - 1;
    var above = textureLoad(gauss, vec2<i32>(tx, max(first - 1, 0)), layer, 0);
    var row = textureLoad(gauss, vec2<i32>(tx, first), layer, 0);
    for (var y = first; y < end; y++) {
        let below = textureLoad(gauss, vec2<i32>(tx, min(y + 1, last_row)), layer, 0);
        let left = textureLoad(gauss, vec2<i32>(max(tx - 1, 0), y), layer, 0).w;
        let right = textureLoad(gauss, vec2<i32>(min(tx + 1, last_texel), y), layer, 0).x;
        let dx = vec4<f32>(row.y, row.z, row.w, right) - vec4<f32>(left, row.x, row.y, row.z);
        let dy = above - below;
        let magnitude = sqrt(dx * dx + dy * dy);
        let direction = vec4<f32>(fast_atan2_deg(dy.x, dx.x), fast_atan2_deg(dy.y, dx.y), fast_atan2_deg(dy.z, dx.z), fast_atan2_deg(dy.w, dx.w));
        textureStore(gradients, vec2<i32>(2 * tx, y), layer, vec4<f32>(magnitude.x, direction.x, magnitude.y, direction.y));
        textureStore(gradients, vec2<i32>(2 * tx + 1, y), layer, vec4<f32>(magnitude.z, direction.z, magnitude.w, direction.w));
        above = row;
        row = below;
    }
}
