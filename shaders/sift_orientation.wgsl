// SIFT orientations (src/features/gpu.rs): a 36-bin histogram of gradient
// directions around each keypoint of one octave, Gaussian-weighted,
// smoothed with [1 4 6 4 1] / 16, and one oriented keypoint per peak within
// 80 % of the highest, its angle from a parabola through the peak
// (OpenCV's `calcOrientationHist` and the loop after it in
// `findScaleSpaceExtrema`). Angles in degrees, counter-clockwise with y up,
// binned with fastAtan2 as the CPU reference bins them.
//
// One invocation per keypoint, in sample order (rows, then columns), so a
// histogram sums in the reference's order. Dispatched indirectly: the
// octave's keypoint count, known only on the device, sets the grid
// (`orientation_grid`).
//
// sift_types.wgsl, OCTAVE_LAYERS and KEYPOINT_WORKGROUP are prepended by
// the host.

// The gradients of the octave's Gaussian layers 1..=OCTAVE_LAYERS as one
// array texture of two pixels of a row a texel, (magnitude, direction in
// degrees) each (sift_gradients.wgsl writes them): one binding, so a
// keypoint's layer is an index, not a switch between bindings (llvmpipe
// ran every case's per-lane loads), and a sample is one texel fetch,
// which on llvmpipe costs less than a storage load.
@group(0) @binding(0) var gradients: texture_2d_array<f32>;
@group(0) @binding(3) var<storage, read> raw: array<RawKeypoint>;
@group(0) @binding(4) var<storage, read_write> counts: array<atomic<u32>>;
@group(0) @binding(5) var<storage, read_write> oriented: array<OrientedKeypoint>;
@group(0) @binding(6) var<uniform> octave: Octave;
// orientation_grid only: the indirect dispatch arguments of every octave.
@group(0) @binding(7) var<storage, read_write> grid: array<u32>;

fn raw_count() -> u32 {
    return min(atomicLoad(&counts[1u + octave.index]), octave.raw_capacity);
}

// The indirect grid of this octave's `orientation` dispatch.
@compute @workgroup_size(1, 1, 1)
fn orientation_grid() {
    let i = 3u * octave.index;
    grid[i] = (raw_count() + KEYPOINT_WORKGROUP - 1u) / KEYPOINT_WORKGROUP;
    grid[i + 1u] = 1u;
    grid[i + 2u] = 1u;
}

// (magnitude, direction) of pixel (r, c) of Gaussian layer `layer`.
fn gradient_at(layer: i32, r: i32, c: i32) -> vec2<f32> {
    let texel = textureLoad(gradients, vec2<i32>(c / 2, r), layer - 1, 0);
    return select(texel.xy, texel.zw, (c & 1) == 1);
}

@compute @workgroup_size(KEYPOINT_WORKGROUP, 1, 1)
fn orientation(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= raw_count()) {
        return;
    }
    let kp = raw[octave.raw_first + gid.x];
    let w = i32(octave.width);
    let h = i32(octave.height);
    let scale = kp.size * 0.5;
    let radius = i32(round(ORI_RADIUS * scale));
    let sigma = ORI_SIG_FCTR * scale;
    let exp_scale = -1.0 / (2.0 * sigma * sigma);

    var hist: array<f32, ORI_HIST_BINS>;
    for (var i = -radius; i <= radius; i++) {
        let y = kp.row + i;
        if (y <= 0 || y >= h - 1) {
            continue;
        }
        for (var j = -radius; j <= radius; j++) {
            let x = kp.column + j;
            if (x <= 0 || x >= w - 1) {
                continue;
            }
            let gradient = gradient_at(kp.layer, y, x);
            let weight = exp(f32(i * i + j * j) * exp_scale);
            var bin = i32(round(f32(ORI_HIST_BINS) / 360.0 * gradient.y));
            if (bin >= ORI_HIST_BINS) {
                bin -= ORI_HIST_BINS;
            }
            if (bin < 0) {
                bin += ORI_HIST_BINS;
            }
            hist[bin] += weight * gradient.x;
        }
    }

    var smoothed: array<f32, ORI_HIST_BINS>;
    var highest = 0.0;
    for (var i = 0; i < ORI_HIST_BINS; i++) {
        let n = ORI_HIST_BINS;
        smoothed[i] = (hist[(i + n - 2) % n] + hist[(i + 2) % n]) * (1.0 / 16.0)
            + (hist[(i + n - 1) % n] + hist[(i + 1) % n]) * (4.0 / 16.0)
            + hist[i] * (6.0 / 16.0);
        highest = max(highest, smoothed[i]);
    }
    let threshold = highest * ORI_PEAK_RATIO;
    for (var j = 0; j < ORI_HIST_BINS; j++) {
        let l = select(ORI_HIST_BINS - 1, j - 1, j > 0);
        let r = select(0, j + 1, j < ORI_HIST_BINS - 1);
        let v = smoothed[j];
        if (!(v > smoothed[l] && v > smoothed[r] && v >= threshold)) {
            continue;
        }
        var bin = f32(j) + 0.5 * (smoothed[l] - smoothed[r]) / (smoothed[l] - 2.0 * v + smoothed[r]);
        if (bin < 0.0) {
            bin += f32(ORI_HIST_BINS);
        } else if (bin >= f32(ORI_HIST_BINS)) {
            bin -= f32(ORI_HIST_BINS);
        }
        var angle = 360.0 - (360.0 / f32(ORI_HIST_BINS)) * bin;
        if (abs(angle - 360.0) < 1.1920929e-7) {
            angle = 0.0;
        }
        let slot = atomicAdd(&counts[ORIENTED_COUNT], 1u);
        if (slot < octave.oriented_capacity) {
            oriented[slot] = OrientedKeypoint(kp.x, kp.y, kp.size, kp.response, angle, kp.octave, u32(kp.layer), octave.index);
        }
    }
}
