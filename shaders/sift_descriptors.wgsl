// SIFT descriptors (src/features/gpu.rs): OpenCV's `calcSIFTDescriptor`
// for the keypoints the host kept, one Gaussian layer of one octave per
// dispatch (the layer is then one binding: chosen per invocation, each of
// a sample's loads ran once per layer on llvmpipe), one invocation per
// keypoint. Gradients of the keypoint's Gaussian layer (sift_gradients.wgsl
// computed them, one texel fetch a sample) in a window of
// 3 sigma per cell, rotated to the keypoint's angle, Gaussian-weighted and
// spread trilinearly over 4 x 4 cells x 8 directions; then normalised,
// clamped at 0.2, renormalised and rounded to OpenCV's 0..255 integers
// (x 512). The output is what the matcher reads: RootSIFT (L1-normalised
// square root, x 255, rounded half up) as bytes, four to a u32, exactly as
// `features::root_sift_u8` quantises kornia's descriptors.
//
// sift_types.wgsl and KEYPOINT_WORKGROUP are prepended by the host.

struct Task {
    x: f32,          // position in the octave's pixels
    y: f32,
    scale: f32,      // half the keypoint's size, in the octave's pixels
    angle: f32,      // 360 - KeyPoint::angle (clockwise), in [0, 360)
    out: u32,        // row of the descriptor in `descriptors`
    _pad0: u32,      // (the layer is the dispatch's: `gauss`)
    _pad1: u32,
    _pad2: u32,
}

struct Describe {
    width: u32,
    height: u32,
    first: u32,      // this layer's tasks
    count: u32,
}

// The layer's gradients, two pixels of a row a texel, (magnitude,
// direction in degrees) each (sift_gradients.wgsl writes them).
@group(0) @binding(0) var gradients: texture_2d<f32>;
@group(0) @binding(1) var<storage, read> tasks: array<Task>;
@group(0) @binding(2) var<storage, read_write> descriptors: array<u32>;
@group(0) @binding(3) var<uniform> params: Describe;

const D: i32 = 4;          // cells per side (SIFT_DESCR_WIDTH)
const N: i32 = 8;          // directions per cell (SIFT_DESCR_HIST_BINS)
const LEN: i32 = 128;      // D * D * N
const SCL_FCTR: f32 = 3.0; // cell width in sigmas
const MAG_THR: f32 = 0.2;
const INT_FCTR: f32 = 512.0;

// The columns j of window row i whose rotated position can fall in the
// 4 x 4 grid (-1 < bin < D on both axes): each axis is linear in j, so
// the row crosses the rotated square in one interval. Widened by a column
// each side against rounding; the loop still tests every sample, so the
// samples taken, and their order, are those of the whole row, and a SIMD
// group walks about half the window it did (the square's corners).
fn inside_span(i: f32, cos_t: f32, sin_t: f32, half: f32, columns: vec2<i32>) -> vec2<i32> {
    // cbin = j cos_t - i sin_t + half, rbin = j sin_t + i cos_t + half.
    let c = axis_span(cos_t, half - i * sin_t);
    let r = axis_span(sin_t, half + i * cos_t);
    let lo = max(max(c.x, r.x) - 1.0, f32(columns.x));
    let hi = min(min(c.y, r.y) + 1.0, f32(columns.y));
    return vec2<i32>(i32(ceil(lo)), i32(floor(hi)));
}

// The j with -1 < slope * j + offset < D, as an interval (empty: lo > hi).
fn axis_span(slope: f32, offset: f32) -> vec2<f32> {
    if (abs(slope) < 1e-12) {
        if (offset > -1.0 && offset < f32(D)) {
            return vec2<f32>(-1e9, 1e9);
        }
        return vec2<f32>(1e9, -1e9);
    }
    let a = (-1.0 - offset) / slope;
    let b = (f32(D) - offset) / slope;
    return vec2<f32>(min(a, b), max(a, b));
}

// (magnitude, direction) of pixel (r, c).
fn gradient_at(r: i32, c: i32) -> vec2<f32> {
    let texel = textureLoad(gradients, vec2<i32>(c / 2, r), 0);
    return select(texel.xy, texel.zw, (c & 1) == 1);
}

@compute @workgroup_size(KEYPOINT_WORKGROUP, 1, 1)
fn describe(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= params.count) {
        return;
    }
    let t = tasks[params.first + gid.x];
    let w = i32(params.width);
    let h = i32(params.height);
    let px = i32(round(t.x));
    let py = i32(round(t.y));
    let hist_width = SCL_FCTR * t.scale;
    let radians = t.angle * (3.14159265358979 / 180.0);
    let cos_t = cos(radians) / hist_width;
    let sin_t = sin(radians) / hist_width;
    let bins_per_degree = f32(N) / 360.0;
    let exp_scale = -1.0 / (f32(D * D) * 0.5);
    let diagonal = i32(sqrt(f32(w * w + h * h)));
    let radius = min(i32(round(hist_width * 1.4142135623730951 * f32(D + 1) * 0.5)), diagonal);
    let half = f32(D) / 2.0 - 0.5;

    var hist: array<f32, LEN>;
    let rows = vec2<i32>(max(-radius, 1 - py), min(radius, h - 2 - py));
    let columns = vec2<i32>(max(-radius, 1 - px), min(radius, w - 2 - px));
    for (var i = rows.x; i <= rows.y; i++) {
        let y = py + i;
        let span = inside_span(f32(i), cos_t, sin_t, half, columns);
        for (var j = span.x; j <= span.y; j++) {
            let c_rot = f32(j) * cos_t - f32(i) * sin_t;
            let r_rot = f32(j) * sin_t + f32(i) * cos_t;
            let rbin = r_rot + half;
            let cbin = c_rot + half;
            if (!(rbin > -1.0 && rbin < f32(D) && cbin > -1.0 && cbin < f32(D))) {
                continue;
            }
            let x = px + j;
            let gradient = gradient_at(y, x);
            let magnitude = gradient.x * exp((c_rot * c_rot + r_rot * r_rot) * exp_scale);
            var obin = (gradient.y - t.angle) * bins_per_degree;
            let r0 = i32(floor(rbin));
            let c0 = i32(floor(cbin));
            var o0 = i32(floor(obin));
            let fr = rbin - f32(r0);
            let fc = cbin - f32(c0);
            let fo = obin - f32(o0);
            if (o0 < 0) {
                o0 += N;
            }
            if (o0 >= N) {
                o0 -= N;
            }
            let o1 = (o0 + 1) % N;
            // Trilinear: the four cells about the sample (those inside the
            // 4 x 4 grid) and two directions each.
            for (var dr = 0; dr < 2; dr++) {
                let r = r0 + dr;
                if (r < 0 || r >= D) {
                    continue;
                }
                let wr = select(magnitude - magnitude * fr, magnitude * fr, dr == 1);
                for (var dc = 0; dc < 2; dc++) {
                    let c = c0 + dc;
                    if (c < 0 || c >= D) {
                        continue;
                    }
                    let wrc = select(wr - wr * fc, wr * fc, dc == 1);
                    let cell = (r * D + c) * N;
                    hist[cell + o0] += wrc - wrc * fo;
                    hist[cell + o1] += wrc * fo;
                }
            }
        }
    }

    var norm2 = 0.0;
    for (var k = 0; k < LEN; k++) {
        norm2 += hist[k] * hist[k];
    }
    let clamp_at = sqrt(norm2) * MAG_THR;
    var clamped2 = 0.0;
    for (var k = 0; k < LEN; k++) {
        let v = min(hist[k], clamp_at);
        hist[k] = v;
        clamped2 += v * v;
    }
    // OpenCV's integers (round half to even, as saturate_cast), then RootSIFT.
    let scale = INT_FCTR / max(sqrt(clamped2), 1.1920929e-7);
    var l1 = 0.0;
    for (var k = 0; k < LEN; k++) {
        let v = clamp(round(hist[k] * scale), 0.0, 255.0);
        hist[k] = v;
        l1 += v;
    }
    let base = t.out * u32(LEN / 4);
    for (var k = 0; k < LEN / 4; k++) {
        var word = 0u;
        for (var b = 0; b < 4; b++) {
            var q = 0u;
            if (l1 > 0.0) {
                q = u32(clamp(floor(sqrt(hist[4 * k + b] / l1) * 255.0 + 0.5), 0.0, 255.0));
            }
            word |= q << (8u * u32(b));
        }
        descriptors[base + u32(k)] = word;
    }
}
