// SIFT keypoints of one octave (src/features/gpu.rs builds the passes):
// extrema of the difference of Gaussians with OpenCV's sub-pixel and
// sub-scale refinement (`adjustLocalExtrema`), then its contrast and edge
// tests. Formulas, constants and units are OpenCV's (as kornia-imgproc,
// the CPU reference, ports them): DoG values in 0..255 units, scaled by
// 1/255 for the fit. sift_orientation.wgsl takes the keypoints on.
//
// Keypoints are appended through atomic counters, so their order varies
// from run to run; the host sorts the final list (OpenCV's
// `removeDuplicatedSorted` order) before it keeps the strongest, which
// makes the result deterministic. A list that fills up counts on without
// writing, and the host runs the image again with room for the count.
//
// sift_types.wgsl, OCTAVE_LAYERS (OpenCV's nOctaveLayers) and
// IMAGE_WORKGROUP are prepended by the host.

// The octave's DoG layers 0..OCTAVE_LAYERS + 1 as one array texture of
// four pixels of a row a texel (sift_blur.wgsl writes them): the walk
// below reads four pixels a fetch, and the refinement's layer, known only
// at run time, is an index rather than a switch between bindings.
@group(0) @binding(0) var dog: texture_2d_array<f32>;
@group(0) @binding(5) var<storage, read_write> raw_out: array<RawKeypoint>;
@group(0) @binding(6) var<storage, read_write> counts: array<atomic<u32>>;
@group(0) @binding(7) var<uniform> octave: Octave;

fn dog_at(layer: i32, r: i32, c: i32) -> f32 {
    return textureLoad(dog, vec2<i32>(c / 4, r), layer, 0)[c % 4];
}

// The largest and smallest DoG values of the 1 x 3 neighbourhoods of the
// four pixels of texel `tx` of row r of a layer, and the pixels' own
// values (the extremum test's candidates, so that they are not loaded
// again); a row outside the plane reads its nearest row, and a texel
// outside the row its nearest texel (the walk slides over those without
// testing next to them).
struct RowExtent {
    high: vec4<f32>,
    low: vec4<f32>,
    centre: vec4<f32>,
}

fn row_extent(layer: i32, r: i32, tx: i32) -> RowExtent {
    let row = clamp(r, 0, i32(octave.height) - 1);
    let last = i32(row_texels(octave.width)) - 1;
    let before = textureLoad(dog, vec2<i32>(max(tx - 1, 0), row), layer, 0);
    let centre = textureLoad(dog, vec2<i32>(tx, row), layer, 0);
    let after = textureLoad(dog, vec2<i32>(min(tx + 1, last), row), layer, 0);
    let left = vec4<f32>(before.w, centre.xyz);
    let right = vec4<f32>(centre.yzw, after.x);
    return RowExtent(max(max(left, centre), right), min(min(left, centre), right), centre);
}

// The extents of four 3 x 3 patches from their three rows' extents.
struct Extent {
    high: vec4<f32>,
    low: vec4<f32>,
}

fn patch_of(up: RowExtent, mid: RowExtent, down: RowExtent) -> Extent {
    return Extent(max(max(up.high, mid.high), down.high), min(min(up.low, mid.low), down.low));
}

// OpenCV's test, for four pixels: a value over the threshold that is >=
// all 26 neighbours (positive) or <= all of them (negative); ties count,
// the host's duplicate removal collapses the copies a plateau gives. The
// value is in its own patch, so ">= the patches' maximum" is ">= every
// neighbour".
fn extrema_of(v: vec4<f32>, below: Extent, own: Extent, above: Extent) -> vec4<bool> {
    let over = abs(v) > vec4<f32>(octave.threshold);
    let highest = v >= max(max(below.high, own.high), above.high);
    let lowest = v <= min(min(below.low, own.low), above.low);
    return over & select(lowest, highest, v > vec4<f32>(0.0));
}

// The 3 x 3 x 3 DoG values around (layer, r, c): index 9 * (layer offset
// + 1) + 3 * (row offset + 1) + column offset + 1. The refinement moves
// between layers, so its layer is not a literal. (With a binding per
// layer, a switch per read made SwiftShader's compiler run for minutes on
// this kernel, until Chromium's GPU watchdog killed the GPU process.)
fn cube_at(layer: i32, r: i32, c: i32) -> array<f32, 27> {
    var v: array<f32, 27>;
    for (var ds = -1; ds <= 1; ds++) {
        for (var dr = -1; dr <= 1; dr++) {
            for (var dc = -1; dc <= 1; dc++) {
                v[9 * (ds + 1) + 3 * (dr + 1) + dc + 1] = dog_at(layer + ds, r + dr, c + dc);
            }
        }
    }
    return v;
}

// Gradient (dx, dy, ds) and Hessian of the DoG at the centre of a cube, in
// the fit's units (values / 255).
struct Fit {
    g: vec3<f32>,
    h: mat3x3<f32>,
}

// The cube's value at (layer offset, row offset, column offset).
fn at(v: array<f32, 27>, ds: i32, dr: i32, dc: i32) -> f32 {
    return v[9 * (ds + 1) + 3 * (dr + 1) + dc + 1];
}

fn fit_of(v: array<f32, 27>) -> Fit {
    let v2 = at(v, 0, 0, 0) * 2.0;
    let deriv = IMG_SCALE * 0.5;
    let cross = IMG_SCALE * 0.25;
    let dx = (at(v, 0, 0, 1) - at(v, 0, 0, -1)) * deriv;
    let dy = (at(v, 0, 1, 0) - at(v, 0, -1, 0)) * deriv;
    let ds = (at(v, 1, 0, 0) - at(v, -1, 0, 0)) * deriv;
    let dxx = (at(v, 0, 0, 1) + at(v, 0, 0, -1) - v2) * IMG_SCALE;
    let dyy = (at(v, 0, 1, 0) + at(v, 0, -1, 0) - v2) * IMG_SCALE;
    let dss = (at(v, 1, 0, 0) + at(v, -1, 0, 0) - v2) * IMG_SCALE;
    let dxy = (at(v, 0, 1, 1) - at(v, 0, 1, -1) - at(v, 0, -1, 1) + at(v, 0, -1, -1)) * cross;
    let dxs = (at(v, 1, 0, 1) - at(v, 1, 0, -1) - at(v, -1, 0, 1) + at(v, -1, 0, -1)) * cross;
    let dys = (at(v, 1, 1, 0) - at(v, 1, -1, 0) - at(v, -1, 1, 0) + at(v, -1, -1, 0)) * cross;
    // Symmetric, so column-major is row-major.
    return Fit(vec3<f32>(dx, dy, ds), mat3x3<f32>(vec3<f32>(dxx, dxy, dxs), vec3<f32>(dxy, dyy, dys), vec3<f32>(dxs, dys, dss)));
}

// The refinement of the extremum at (layer, r, c), appended when it passes
// the contrast and edge tests (adjustLocalExtrema, step for step).
fn refine_and_append(layer0: i32, r0: i32, c0: i32) {
    let w = i32(octave.width);
    let h = i32(octave.height);
    var layer = layer0;
    var r = r0;
    var c = c0;
    var offset = vec3<f32>(0.0);  // (xc, xr, xi): column, row, layer
    var step = 0;
    // The cube and fit where the loop stops are the ones the tests use.
    var v: array<f32, 27>;
    var f: Fit;
    loop {
        if (step >= MAX_INTERP_STEPS) {
            return;
        }
        v = cube_at(layer, r, c);
        f = fit_of(v);
        let det = determinant(f.h);
        if (det == 0.0) {
            return;
        }
        // -H^-1 g by Cramer's rule.
        let x = -(inverse3(f.h, det) * f.g);
        offset = x;
        if (all(abs(x) < vec3<f32>(0.5))) {
            break;
        }
        if (any(abs(x) > vec3<f32>(715827882.0))) {  // INT_MAX / 3, as OpenCV
            return;
        }
        c += i32(round(x.x));
        r += i32(round(x.y));
        layer += i32(round(x.z));
        if (layer < 1 || layer > i32(OCTAVE_LAYERS) || c < IMG_BORDER || c >= w - IMG_BORDER || r < IMG_BORDER || r >= h - IMG_BORDER) {
            return;
        }
        step++;
    }
    let contrast = at(v, 0, 0, 0) * IMG_SCALE + dot(f.g, offset) * 0.5;
    if (abs(contrast) * f32(OCTAVE_LAYERS) < octave.contrast) {
        return;
    }
    let dxx = f.h[0][0];
    let dyy = f.h[1][1];
    let dxy = f.h[0][1];
    let trace = dxx + dyy;
    let det2 = dxx * dyy - dxy * dxy;
    if (det2 <= 0.0 || trace * trace * octave.edge >= (octave.edge + 1.0) * (octave.edge + 1.0) * det2) {
        return;
    }
    let slot = atomicAdd(&counts[1u + octave.index], 1u);
    if (slot >= octave.raw_capacity) {
        return;
    }
    let sub_layer = i32(round((offset.z + 0.5) * 255.0));
    raw_out[octave.raw_first + slot] = RawKeypoint(
        f32(c) + offset.x,
        f32(r) + offset.y,
        octave.sigma * exp2((f32(layer) + offset.z) / f32(OCTAVE_LAYERS)) * 2.0,
        abs(contrast),
        i32(octave.index) + (layer << 8u) + (sub_layer << 16u),
        layer,
        c,
        r,
    );
}

// The inverse of a 3x3 matrix from its adjugate (Cramer's rule, OpenCV's
// DECOMP_LU gives the same solution up to rounding).
fn inverse3(m: mat3x3<f32>, det: f32) -> mat3x3<f32> {
    let a = m[0];
    let b = m[1];
    let c = m[2];
    let adj = transpose(mat3x3<f32>(cross(b, c), cross(c, a), cross(a, b)));
    return adj * (1.0 / det);
}

// One invocation per texel (four columns) and EXTREMA_ROWS rows, every
// extremum layer of each pixel: the 3 x 3 patches of the five DoG layers
// slide down the columns a row at a time, so a row reads three texels of
// each layer (15 fetches for four pixels; the centres are among them)
// instead of five whole patches a pixel (48 loads). On llvmpipe a texel
// fetch costs about what a storage load of one f32 does. The refinement
// runs after the walk, once per extremum of the busiest lane: run per
// row, a SIMD group took it whenever any of its pixels of that row was
// one. The invocations run in one line (`line_index`).
@compute @workgroup_size(IMAGE_WORKGROUP, 1, 1)
fn extrema(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let texels = row_texels(octave.width);
    let invocation = line_index(gid, groups);
    if (invocation >= texels * ((octave.height + EXTREMA_ROWS - 1u) / EXTREMA_ROWS)) {
        return;
    }
    let tx = i32(invocation % texels);
    let r0 = i32(invocation / texels * EXTREMA_ROWS);
    let c = 4 * tx + vec4<i32>(0, 1, 2, 3);
    let tested = (c >= vec4<i32>(IMG_BORDER)) & (c < vec4<i32>(i32(octave.width) - IMG_BORDER));
    if (!any(tested)) {
        return;
    }
    // Layers spelt out (OCTAVE_LAYERS is 3, checked by the host): each
    // layer's window of extents is its own registers.
    //#unroll l 5
    var up{l} = row_extent({l}, r0 - 1, tx);
    var mid{l} = row_extent({l}, r0, tx);
    //#end
    // Bit 4 i + layer of found[j]: an extremum at row r0 + i of that
    // layer in column c[j].
    var found = vec4<u32>(0u);
    for (var i = 0; i < i32(EXTREMA_ROWS); i++) {
        let r = r0 + i;
        //#unroll l 5
        let down{l} = row_extent({l}, r + 1, tx);
        let e{l} = patch_of(up{l}, mid{l}, down{l});
        up{l} = mid{l};
        mid{l} = down{l};
        //#end
        if (r < IMG_BORDER || r >= i32(octave.height) - IMG_BORDER) {
            continue;
        }
        let bits = vec4<u32>(4u * u32(i));
        // Row r's extents are `up` now; their centres are the candidates.
        found |= select(vec4<u32>(0u), vec4<u32>(2u) << bits, tested & extrema_of(up1.centre, e0, e1, e2));
        found |= select(vec4<u32>(0u), vec4<u32>(4u) << bits, tested & extrema_of(up2.centre, e1, e2, e3));
        found |= select(vec4<u32>(0u), vec4<u32>(8u) << bits, tested & extrema_of(up3.centre, e2, e3, e4));
    }
    // One refinement in the program (it is long), entered once per extremum
    // after the walk: a SIMD group runs it as often as its busiest lane has
    // extrema, not once for every row where any lane has one.
    // The four columns' extrema in one loop, so that it runs as often as
    // the busiest lane has extrema in all of them.
    while (any(found != vec4<u32>(0u))) {
        let j = select(select(select(3, 2, found.z != 0u), 1, found.y != 0u), 0, found.x != 0u);
        let bits = found[j];
        found[j] = bits & (bits - 1u);
        let bit = firstTrailingBit(bits);
        refine_and_append(i32(bit % 4u), r0 + i32(bit / 4u), c[j]);
    }
}
