// Retrieval's query side on the GPU: each descriptor row scaled to unit
// length (zero rows stay zero), as `retrieval::normalized` does on the host,
// so that the dot products of the scan are cosine similarities. The
// GPU-resident query path runs it between the backbone's pooling and the
// scan, so no descriptor leaves the device.
//
// One workgroup per row: each invocation sums the squares of its strided
// vec4s, a tree in workgroup memory adds the partial sums, every invocation
// scales its vec4s by the reciprocal norm.

struct Params {
    rows: u32,
    d4: u32,        // vec4s per row (input and output alike)
    _pad: vec2<u32>,
}

@group(0) @binding(0) var<storage, read> rows_in: array<vec4<f32>>;          // [rows][d4]
@group(0) @binding(1) var<storage, read_write> rows_out: array<vec4<f32>>;   // [rows][d4]
@group(0) @binding(2) var<uniform> p: Params;

var<workgroup> partial: array<f32, NORMALIZE_WORKGROUP>;

@compute @workgroup_size(NORMALIZE_WORKGROUP)
fn normalize_rows(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    let row = wg.x;
    // `row` is uniform over the workgroup: every invocation reaches the barriers.
    let base = min(row, max(p.rows, 1u) - 1u) * p.d4;
    var sum = 0.0;
    for (var i = lane; i < p.d4; i += NORMALIZE_WORKGROUP) {
        let v = rows_in[base + i];
        sum += dot(v, v);
    }
    partial[lane] = sum;
    workgroupBarrier();
    for (var stride = NORMALIZE_WORKGROUP / 2u; stride > 0u; stride /= 2u) {
        if (lane < stride) {
            partial[lane] += partial[lane + stride];
        }
        workgroupBarrier();
    }
    let norm = sqrt(partial[0]);
    let scale = select(0.0, 1.0 / norm, norm > 0.0);
    if (row >= p.rows) {
        return;
    }
    for (var i = lane; i < p.d4; i += NORMALIZE_WORKGROUP) {
        rows_out[base + i] = rows_in[base + i] * scale;
    }
}
