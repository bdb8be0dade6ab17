// Feature matching: for every descriptor of a set A, its best and
// second-best descriptor in a set B by dot product (Lowe's ratio test and the
// mutual check happen on the host from these).
//
// Descriptors are RootSIFT quantised to bytes, packed four to a u32. Scores
// are computed on the bytes as integers held in f32: a product is at most
// 255^2 and 128 of them sum to under 2^24, so every partial sum is exact and
// the result equals the CPU reference bit for bit, in any order of summation.
//
// One workgroup serves one task: WORKGROUP rows of A against all of B, B
// streamed through workgroup memory TILE_ROWS rows at a time (each row
// loaded once per workgroup, not once per invocation). Ties go to the lower
// B index. The constants D4 (u32 words per descriptor), TILE_ROWS and
// WORKGROUP are prepended by src/matching/mod.rs.

const NO_INDEX: u32 = 0xffffffffu;

struct Task {
    a_first: u32,   // descriptor index of the task's first A row
    a_rows: u32,    // A rows in this task (at most WORKGROUP)
    b_first: u32,   // descriptor index of B's first row
    b_rows: u32,
    out_first: u32, // where the task's first result goes
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

struct Nearest {
    index: u32,     // B row of the best score (NO_INDEX when B is empty)
    best: f32,
    second: f32,    // -1 when B has one row
    _pad: u32,
}

struct Params {
    tasks: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<storage, read> descriptors: array<u32>;
@group(0) @binding(1) var<storage, read> tasks: array<Task>;
@group(0) @binding(2) var<storage, read_write> nearest: array<Nearest>;
@group(0) @binding(3) var<uniform> params: Params;

var<workgroup> tile: array<vec4<f32>, TILE_ROWS * D4>;

fn bytes(word: u32) -> vec4<f32> {
    return vec4<f32>(vec4<u32>(word & 0xffu, (word >> 8u) & 0xffu, (word >> 16u) & 0xffu, word >> 24u));
}

@compute @workgroup_size(WORKGROUP)
fn nearest_two(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    let task_id = wg.z * groups.y + wg.y;
    if (task_id >= params.tasks) {
        return;
    }
    let task = tasks[task_id];
    let has_row = lane < task.a_rows;
    var a: array<vec4<f32>, D4>;
    if (has_row) {
        for (var k = 0u; k < D4; k++) {
            a[k] = bytes(descriptors[(task.a_first + lane) * D4 + k]);
        }
    }
    var best = -1.0;
    var second = -1.0;
    var best_index = NO_INDEX;
    for (var start = 0u; start < task.b_rows; start += TILE_ROWS) {
        let rows = min(TILE_ROWS, task.b_rows - start);
        for (var e = lane; e < TILE_ROWS * D4; e += WORKGROUP) {
            let r = e / D4;
            var v = vec4<f32>(0.0);
            if (r < rows) {
                v = bytes(descriptors[(task.b_first + start + r) * D4 + e % D4]);
            }
            tile[e] = v;
        }
        workgroupBarrier();
        if (has_row) {
            for (var r = 0u; r < rows; r++) {
                var acc = vec4<f32>(0.0);
                for (var k = 0u; k < D4; k++) {
                    acc += a[k] * tile[r * D4 + k];
                }
                let s = (acc.x + acc.y) + (acc.z + acc.w);
                if (s > best) {
                    second = best;
                    best = s;
                    best_index = start + r;
                } else if (s > second) {
                    second = s;
                }
            }
        }
        workgroupBarrier();
    }
    if (has_row) {
        nearest[task.out_first + lane] = Nearest(best_index, best, second, 0u);
    }
}
