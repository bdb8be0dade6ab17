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

// The octave's DoG layers 0..OCTAVE_LAYERS + 1, octave.layer_stride apart:
// one binding, so that a layer known only at run time (the refinement's)
// is an offset, not a switch between bindings (llvmpipe ran every case's
// per-lane loads).
@group(0) @binding(0) var<storage, read> dog: array<f32>;
@group(0) @binding(5) var<storage, read_write> raw_out: array<RawKeypoint>;
@group(0) @binding(6) var<storage, read_write> counts: array<atomic<u32>>;
@group(0) @binding(7) var<uniform> octave: Octave;

fn dog_at(layer: i32, r: i32, c: i32) -> f32 {
    return dog[u32(layer) * octave.layer_stride + u32(r) * octave.row_stride + u32(c)];
}

// The largest and smallest DoG value of the three pixels (r, c - 1..c + 1)
// of a layer, and the centre's value (the extremum test's candidate, so
// that it is not loaded again); a row outside the plane reads its nearest
// row (the extrema kernel slides over such a row without testing next to
// it).
fn row_extent(layer: i32, r: i32, c: i32) -> vec3<f32> {
    let row = clamp(r, 0, i32(octave.height) - 1);
    let left = dog_at(layer, row, c - 1);
    let centre = dog_at(layer, row, c);
    let right = dog_at(layer, row, c + 1);
    return vec3<f32>(max(max(left, centre), right), min(min(left, centre), right), centre);
}

// The extent of a 3 x 3 patch from its three rows' extents.
fn patch_of(up: vec3<f32>, mid: vec3<f32>, down: vec3<f32>) -> vec2<f32> {
    return vec2<f32>(max(max(up.x, mid.x), down.x), min(min(up.y, mid.y), down.y));
}

// OpenCV's test: a value over the threshold that is >= all 26 neighbours
// (positive) or <= all of them (negative); ties count, the host's
// duplicate removal collapses the copies a plateau gives. The value is in
// its own patch, so ">= the patches' maximum" is ">= every neighbour".
fn is_extremum(v: f32, below: vec2<f32>, own: vec2<f32>, above: vec2<f32>) -> bool {
    if (!(abs(v) > octave.threshold)) {
        return false;
    }
    if (v > 0.0) {
        return v >= max(max(below.x, own.x), above.x);
    }
    return v <= min(min(below.y, own.y), above.y);
}

// The 3 x 3 x 3 DoG values around (layer, r, c): index 9 * (layer offset
// + 1) + 3 * (row offset + 1) + column offset + 1. The refinement moves
// between layers, so its layer is not a literal: the layer below's offset
// is computed once. (With a binding per layer, a switch per read made
// SwiftShader's compiler run for minutes on this kernel, until Chromium's
// GPU watchdog killed the GPU process.)
fn cube_at(layer: i32, r: i32, c: i32) -> array<f32, 27> {
    var v: array<f32, 27>;
    let below = u32(layer - 1) * octave.layer_stride;
    for (var dr = -1; dr <= 1; dr++) {
        for (var dc = -1; dc <= 1; dc++) {
            let i = below + u32(r + dr) * octave.row_stride + u32(c + dc);
            let k = 3 * (dr + 1) + dc + 1;
            v[k] = dog[i];
            v[k + 9] = dog[i + octave.layer_stride];
            v[k + 18] = dog[i + 2u * octave.layer_stride];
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

// One invocation per EXTREMA_ROWS pixels of a column, every extremum
// layer of each: the 3 x 3 patches of the five DoG layers slide down the
// column a row at a time, so a pixel reads the three new values of each
// layer's next row (15 loads; its centres are among them) instead of five
// whole patches (48). llvmpipe turns each load into one per lane (measured on
// a 640x480 photo: 25 -> 22 ms for all octaves). The refinement runs
// after the walk, once per extremum of the busiest lane: run per row, a
// SIMD group took it whenever any of its 8 pixels of that row was one
// (9 of those 22 ms; the whole SIFT 91-96 -> 83-85 ms after the change).
@compute @workgroup_size(IMAGE_WORKGROUP, 1, 1)
fn extrema(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = i32(gid.x);
    let r0 = i32(gid.y * EXTREMA_ROWS);
    if (c < IMG_BORDER || c >= i32(octave.width) - IMG_BORDER) {
        return;
    }
    // Layers spelt out (OCTAVE_LAYERS is 3, checked by the host): each
    // layer's window of extents is its own registers.
    //#unroll l 5
    var up{l} = row_extent({l}, r0 - 1, c);
    var mid{l} = row_extent({l}, r0, c);
    //#end
    // Bit 4 i + layer: an extremum at row r0 + i of that layer.
    var found = 0u;
    for (var i = 0; i < i32(EXTREMA_ROWS); i++) {
        let r = r0 + i;
        //#unroll l 5
        let down{l} = row_extent({l}, r + 1, c);
        let e{l} = patch_of(up{l}, mid{l}, down{l});
        up{l} = mid{l};
        mid{l} = down{l};
        //#end
        if (r < IMG_BORDER || r >= i32(octave.height) - IMG_BORDER) {
            continue;
        }
        let bits = 4u * u32(i);
        // Row r's extents are `up` now; their centres are the candidates.
        found |= select(0u, 2u << bits, is_extremum(up1.z, e0, e1, e2));
        found |= select(0u, 4u << bits, is_extremum(up2.z, e1, e2, e3));
        found |= select(0u, 8u << bits, is_extremum(up3.z, e2, e3, e4));
    }
    // One refinement in the program (it is long), entered once per extremum
    // after the walk: a SIMD group runs it as often as its busiest lane has
    // extrema, not once for every row where any lane has one.
    while (found != 0u) {
        let bit = firstTrailingBit(found);
        found &= found - 1u;
        refine_and_append(i32(bit % 4u), r0 + i32(bit / 4u), c);
    }
}
