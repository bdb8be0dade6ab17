// The head's input gathered on the GPU: for each retrieved (map image,
// query) pair, the map image's raw descriptor then the query's, as one
// 1x1 "pixel" of 2D channels in the padded NHWC layout that the head's
// first layer reads. The pairs' map indices come from retrieval's top-N
// output (score, index) as it lies on the device; an index past the map
// (retrieval's "no hit" marker) gives a row of zeros, which the host
// ignores. So the GPU-resident query path needs no readback between
// retrieval and the head.

struct Params {
    pairs: u32,        // queries x hits per query
    per_query: u32,    // hits per query
    dim: u32,          // descriptor length D
    map_rows: u32,
    query_stride: u32, // floats per query row in `queries`
    out_c4: u32,       // vec4s per pair in `pair_rows` (2D rounded up)
    _pad: vec2<u32>,
}

struct Hit {
    score: f32,
    index: u32,
}

@group(0) @binding(0) var<storage, read> hits: array<Hit>;            // [pairs]
@group(0) @binding(1) var<storage, read> map_rows: array<f32>;        // [map_rows][dim]
@group(0) @binding(2) var<storage, read> queries: array<f32>;         // [queries][query_stride]
@group(0) @binding(3) var<storage, read_write> pair_rows: array<vec4<f32>>; // [pairs][out_c4]
@group(0) @binding(4) var<uniform> p: Params;

fn channel(pair: u32, index: u32, c: u32) -> f32 {
    if (c < p.dim) {
        if (index >= p.map_rows) {
            return 0.0;
        }
        return map_rows[index * p.dim + c];
    }
    if (c < 2u * p.dim) {
        if (index >= p.map_rows) {
            return 0.0;
        }
        return queries[(pair / p.per_query) * p.query_stride + c - p.dim];
    }
    return 0.0;
}

@compute @workgroup_size(GATHER_WORKGROUP)
fn gather_pairs(@builtin(global_invocation_id) gid: vec3<u32>) {
    let v = gid.x;
    let pair = gid.y;
    if (v >= p.out_c4 || pair >= p.pairs) {
        return;
    }
    let index = hits[pair].index;
    let c = v * 4u;
    pair_rows[pair * p.out_c4 + v] =
        vec4<f32>(channel(pair, index, c), channel(pair, index, c + 1u), channel(pair, index, c + 2u), channel(pair, index, c + 3u));
}
