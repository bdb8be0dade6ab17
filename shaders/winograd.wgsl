// Winograd F(2x2, 3x3) transforms for 3x3 stride-1 pad-1 convolutions over
// NHWC activations (channels padded to vec4s, see conv.wgsl). The
// convolution becomes: V = B^T d B per 4x4 input tile (this file), 16
// independent GEMMs M[xi] = V[xi] U[xi] (the conv kernel's grouped mode, U =
// G g G^T made at load), then Y = A^T M A per tile with bias, residual and
// ReLU (this file): 2.25x fewer multiplies than the direct convolution.
//
// Tile t covers output pixels (2ty..2ty+1, 2tx..2tx+1) of image n,
// t = (n * tiles_h + ty) * tiles_w + tx; transformed element xi = 4 i + j;
// V and M are [16][tiles][c4].

struct Params {
    batch: u32,
    h: u32,
    w: u32,
    c4: u32,
    tiles_h: u32,
    tiles_w: u32,
    flags: u32,
    _pad: u32,
}


@group(0) @binding(0) var<storage, read> src: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> dst: array<vec4<f32>>;
@group(0) @binding(2) var<uniform> p: Params;
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> residual: array<vec4<f32>>;

fn tile_count() -> u32 {
    return p.batch * p.tiles_h * p.tiles_w;
}

// Tiles over y and z (65535 workgroups per dimension), ROWS per workgroup
// (LANES, ROWS and the FLAG_ bits come from the host).
fn tile_index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.z * nwg.y * ROWS + gid.y;
}

// (tx, ty, image) of tile t.
fn tile_position(t: u32) -> vec3<u32> {
    return vec3<u32>(t % p.tiles_w, (t / p.tiles_w) % p.tiles_h, t / (p.tiles_w * p.tiles_h));
}

fn load_pixel(n: u32, y: i32, x: i32, c: u32) -> vec4<f32> {
    let inside = y >= 0 && x >= 0 && y < i32(p.h) && x < i32(p.w);
    let index = select(0u, ((n * p.h + u32(y)) * p.w + u32(x)) * p.c4 + c, inside);
    return select(vec4<f32>(0.0), src[index], inside);
}

// B^T x for a column or row of 4.
fn bt(x0: vec4<f32>, x1: vec4<f32>, x2: vec4<f32>, x3: vec4<f32>) -> array<vec4<f32>, 4> {
    return array<vec4<f32>, 4>(x0 - x2, x1 + x2, x2 - x1, x1 - x3);
}

@compute @workgroup_size(LANES, ROWS, 1)
fn input_transform(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let c = gid.x;
    let t = tile_index(gid, nwg);
    let tiles = tile_count();
    if (c >= p.c4 || t >= tiles) {
        return;
    }
    let tile = tile_position(t);
    let tx = tile.x;
    let ty = tile.y;
    let n = tile.z;
    let y0 = i32(2u * ty) - 1;
    let x0 = i32(2u * tx) - 1;
    // Columns first: for each input row i, B^T over the 4 columns.
    var rows: array<array<vec4<f32>, 4>, 4>;
    for (var i = 0; i < 4; i++) {
        rows[i] = bt(load_pixel(n, y0 + i, x0, c), load_pixel(n, y0 + i, x0 + 1, c),
                     load_pixel(n, y0 + i, x0 + 2, c), load_pixel(n, y0 + i, x0 + 3, c));
    }
    for (var j = 0; j < 4; j++) {
        let v = bt(rows[0][j], rows[1][j], rows[2][j], rows[3][j]);
        for (var i = 0; i < 4; i++) {
            let xi = u32(4 * i + j);
            dst[(xi * tiles + t) * p.c4 + c] = v[i];
        }
    }
}

// A^T x for 4 values: 2 outputs.
fn at(m0: vec4<f32>, m1: vec4<f32>, m2: vec4<f32>, m3: vec4<f32>) -> array<vec4<f32>, 2> {
    return array<vec4<f32>, 2>(m0 + m1 + m2, m1 - m2 - m3);
}

@compute @workgroup_size(LANES, ROWS, 1)
fn output_transform(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let c = gid.x;
    let t = tile_index(gid, nwg);
    let tiles = tile_count();
    if (c >= p.c4 || t >= tiles) {
        return;
    }
    let tile = tile_position(t);
    let tx = tile.x;
    let ty = tile.y;
    let n = tile.z;
    // A^T over each row of M (j), then over the columns.
    var half: array<array<vec4<f32>, 2>, 4>;
    for (var i = 0u; i < 4u; i++) {
        let base = 4u * i;
        half[i] = at(src[(base * tiles + t) * p.c4 + c], src[((base + 1u) * tiles + t) * p.c4 + c],
                     src[((base + 2u) * tiles + t) * p.c4 + c], src[((base + 3u) * tiles + t) * p.c4 + c]);
    }
    let b = bias[c];
    for (var x = 0u; x < 2u; x++) {
        let col = at(half[0][x], half[1][x], half[2][x], half[3][x]);
        for (var y = 0u; y < 2u; y++) {
            let oy = 2u * ty + y;
            let ox = 2u * tx + x;
            if (oy < p.h && ox < p.w) {
                let index = ((n * p.h + oy) * p.w + ox) * p.c4 + c;
                var v = col[y] + b;
                if ((p.flags & FLAG_RESIDUAL) != 0u) {
                    v += residual[index];
                }
                if ((p.flags & FLAG_RELU) != 0u) {
                    v = max(v, vec4<f32>(0.0));
                }
                dst[index] = v;
            }
        }
    }
}
