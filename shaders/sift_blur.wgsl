// SIFT's separable Gaussian blurs (src/features/gpu.rs builds the passes):
// a row pass, then a column pass that writes the difference of Gaussians
// as well, with OpenCV's border (BORDER_REFLECT_101). The same recipe as
// OpenCV's `buildGaussianPyramid` / `buildDoGPyramid` and kornia-imgproc's
// CPU SIFT, so that the extrema are theirs: each layer is the previous one
// blurred by the incremental sigma, rows first, then columns, with
// `getGaussianKernel`'s taps.
//
// One module per blur: the host prepends its taps (`TAPS`, TAP_COUNT of
// them, as f32 literals) and the tap loops are unrolled over them, so the
// taps are immediates (loaded from a buffer, every tap was a per-lane
// load on llvmpipe).
//
// Every plane of the scale space is an rgba32float texture of four pixels
// along a row a texel: the blurs read and write them so, and the keypoint
// kernels read the layers and DoGs they write. On llvmpipe (one 27-tap
// pass over 640x480 alone) a texel fetch of four pixels costs about what
// a storage load of one f32 does (llvmpipe loads storage lane by lane),
// and four f32 stores several times one vec4 or texel store: rows 6.1 ->
// 2.0 ms, columns 6.4 -> 1.8 ms against one f32 a storage access.
//
// The row pass has two entry points: `blur_rows` for the blocks whose
// window lies inside the row, which read it as whole texels (their
// alignment is a constant of the taps), and `blur_rows_border` for the
// few blocks at either end, which reflect each pixel. In one kernel the
// border's path cost every block its loads (llvmpipe runs both sides of a
// branch). The column pass reads whole texels in either case (a row is
// reflected as a whole).
//
// sift_types.wgsl (`Plane`), IMAGE_WORKGROUP, BLUR_BLOCK, BLOCK_TEXELS,
// TAP_COUNT, TAPS, the window's constants and the COLUMN_WRITES_* bits
// are prepended by the host.

@group(0) @binding(0) var src: texture_2d<f32>;
// Rows: the row-blurred plane. Columns: the layer, for the next blur.
@group(0) @binding(1) var dst: texture_storage_2d<rgba32float, write>;
@group(0) @binding(2) var<uniform> plane: Plane;
// Column pass only: the layer below (the DoG's subtrahend) and the DoG.
@group(0) @binding(4) var previous: texture_2d<f32>;
@group(0) @binding(5) var dog: texture_storage_2d<rgba32float, write>;

// A row block's window (RADIUS, ALIGN, WINDOW and WINDOW_TEXELS from the
// host, src/features/gpu.rs's RowWindow): WINDOW pixels from RADIUS
// before the block, the first ALIGN pixels into its first texel (blocks
// start on texels), over WINDOW_TEXELS texels.

// OpenCV's BORDER_REFLECT_101 (gfedcb|abcdefgh|gfedcba), for offsets of
// less than one image size less a pixel, which the blurs' radii (at most
// 13, on planes of at least 16 pixels) keep to for every sample an output
// reads; samples beyond that (for a block's outputs past the end, which
// are not written) are clamped. A 1-pixel side reflects to 0.
fn reflect101(i: i32, n: i32) -> i32 {
    if (n == 1) {
        return 0;
    }
    var j = i;
    if (j < 0) {
        j = -j;
    }
    if (j >= n) {
        j = 2 * n - j - 2;
    }
    return clamp(j, 0, n - 1);
}

// The row block's outputs as BLOCK_TEXELS texels, from its window of
// pixels `v` (pixel x0 - RADIUS + m at v[ALIGN + m]). Each output sums its
// taps in order, as the CPU's blur does.
fn blur_row_window(v: array<f32, 4 * WINDOW_TEXELS>) -> array<vec4<f32>, BLOCK_TEXELS> {
    var o: array<vec4<f32>, BLOCK_TEXELS>;
    //#unroll k TAP_COUNT
    //#unroll q BLOCK_TEXELS
    o[{q}] += TAPS[{k}] * vec4<f32>(v[ALIGN + 4u * {q}u + {k}u], v[ALIGN + 4u * {q}u + {k}u + 1u], v[ALIGN + 4u * {q}u + {k}u + 2u], v[ALIGN + 4u * {q}u + {k}u + 3u]);
    //#end
    //#end
    return o;
}

// One invocation per inside block of BLUR_BLOCK pixels of a row (blocks
// plane.interior_first .. plane.interior_end), those of every row in one
// line of invocations, as for the border.
@compute @workgroup_size(IMAGE_WORKGROUP, 1, 1)
fn blur_rows(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = line_index(gid, groups);
    let per_row = plane.interior_end - plane.interior_first;
    if (i >= per_row * plane.height) {
        return;
    }
    let block = plane.interior_first + i % per_row;
    let y = i32(i / per_row);
    let first = i32(block * BLOCK_TEXELS) - i32((RADIUS + ALIGN) / 4u);
    var v: array<f32, 4 * WINDOW_TEXELS>;
    //#unroll t WINDOW_TEXELS
    let t{t} = textureLoad(src, vec2<i32>(first + {t}, y), 0);
    v[4 * {t}] = t{t}.x;
    v[4 * {t} + 1] = t{t}.y;
    v[4 * {t} + 2] = t{t}.z;
    v[4 * {t} + 3] = t{t}.w;
    //#end
    let o = blur_row_window(v);
    //#unroll q BLOCK_TEXELS
    textureStore(dst, vec2<i32>(i32(block * BLOCK_TEXELS) + {q}, y), o[{q}]);
    //#end
}

// One invocation per block of a row outside interior_first ..
// interior_end, those of every row in one line of invocations (a
// workgroup a row, for a few blocks each, cost more than the blocks: 42
// against 7 ms a 640x480 image on llvmpipe):
// each pixel of its window reflected at the row's ends.
@compute @workgroup_size(IMAGE_WORKGROUP, 1, 1)
fn blur_rows_border(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = line_index(gid, groups);
    let blocks = (plane.width + BLUR_BLOCK - 1u) / BLUR_BLOCK;
    let per_row = plane.interior_first + blocks - plane.interior_end;
    if (i >= per_row * plane.height) {
        return;
    }
    let slot = i % per_row;
    let block = select(slot, plane.interior_end + slot - plane.interior_first, slot >= plane.interior_first);
    let y = i32(i / per_row);
    let x0 = i32(block * BLUR_BLOCK);
    let w = i32(plane.width);
    var v: array<f32, 4 * WINDOW_TEXELS>;
    //#unroll m WINDOW
    let p{m} = reflect101(x0 - i32(RADIUS) + {m}, w);
    v[ALIGN + {m}u] = textureLoad(src, vec2<i32>(p{m} / 4, y), 0)[p{m} % 4];
    //#end
    let o = blur_row_window(v);
    for (var q = 0; q < i32(BLOCK_TEXELS) && x0 + 4 * q < w; q++) {
        textureStore(dst, vec2<i32>(x0 / 4 + q, y), o[q]);
    }
}

// One invocation per texel (four columns) and block of BLUR_BLOCK rows,
// in one line of invocations (a row of texels is a fraction of a
// workgroup in the upper octaves): the window's rows are whole texels,
// reflected at the top and bottom.
@compute @workgroup_size(IMAGE_WORKGROUP, 1, 1)
fn blur_columns(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = line_index(gid, groups);
    let texels = row_texels(plane.width);
    let blocks = (plane.height + BLUR_BLOCK - 1u) / BLUR_BLOCK;
    if (i >= texels * blocks) {
        return;
    }
    let tx = i32(i % texels);
    let y0 = i32(i / texels * BLUR_BLOCK);
    let h = i32(plane.height);
    let s = y0 - i32(RADIUS);
    let inside = s >= 0 && y0 + i32(WINDOW - RADIUS) <= h;
    var v: array<vec4<f32>, WINDOW>;
    //#unroll m WINDOW
    v[{m}] = textureLoad(src, vec2<i32>(tx, select(reflect101(s + {m}, h), s + {m}, inside)), 0);
    //#end
    //#unroll j BLUR_BLOCK
    if (y0 + {j} < h) {
        var o = vec4<f32>(0.0);
        //#unroll k TAP_COUNT
        o += TAPS[{k}] * v[{j} + {k}];
        //#end
        let y = y0 + {j};
        if ((plane.column_writes & COLUMN_WRITES_LAYER) != 0u) {
            textureStore(dst, vec2<i32>(tx, y), o);
        }
        if ((plane.column_writes & COLUMN_WRITES_DOG) != 0u) {
            textureStore(dog, vec2<i32>(tx, y), o - textureLoad(previous, vec2<i32>(tx, y), 0));
        }
    }
    //#end
}
