// Feature matching: for every descriptor of a set A, its best and
// second-best descriptor in a set B by dot product (Lowe's ratio test and the
// mutual check follow on the device: match_mutual.wgsl).
//
// Descriptors are RootSIFT quantised to bytes, packed four to a u32. Scores
// are integer dot products of the bytes (here `dot4U8Packed`, four products
// a word; match_subgroup.wgsl forms the same integers in f32): at most
// 128 * 255^2 < 2^24 (asserted in src/matching/mod.rs), so they are exact
// in the f32 written out and equal the CPU reference bit for bit. Loading packed words instead
// of vec4<f32> moves a quarter of the bytes: llvmpipe turns every
// workgroup-memory load of the inner loop into per-lane scalar loads, so
// that is where its time goes (measured: 2.6x faster than unpacking to f32
// in workgroup memory).
//
// One workgroup serves one task: WORKGROUP rows of A against all of B, B
// streamed through workgroup memory TILE_ROWS rows at a time (each row
// loaded once per workgroup, not once per invocation). Ties go to the lower
// B index. The constants D4 (u32 words per descriptor), TILE_ROWS,
// WORKGROUP and KEY_STRIDE are prepended by src/matching/mod.rs.

const NO_INDEX: u32 = 0xffffffffu;

struct Task {
    a_first: u32,   // descriptor index of the task's first A row
    a_rows: u32,    // A rows in this task (at most WORKGROUP)
    b_first: u32,   // descriptor index of B's first row
    b_rows: u32,
    out_first: u32, // where the task's first result goes
    // Read by the mutual check (match_mutual.wgsl, keep_matches) and the
    // reverse keys' writers:
    a_start: u32,      // the task's first A row within its pair
    key_first: u32,    // where the task's reverse keys start (one per B row)
    pair_a_rows: u32,  // A rows of the task's pair (its tasks: these / task_rows)
}

struct Nearest {
    index: u32,     // B row of the best score (NO_INDEX when B is empty)
    best: f32,
    second: f32,    // -1 when B has one row
    _pad: u32,
}

struct Params {
    tasks: u32,
    // Read by keep_matches (match_mutual.wgsl), `mutual` by the forward
    // kernels too (they write the reverse keys under MUTUAL_BY_KEYS):
    ratio_sq: f32,       // Lowe's ratio, squared on the host (the same f32 as its test)
    mutual: u32,         // keep only matches that are each other's best (MUTUAL_BY_KEYS) or not (MUTUAL_OFF)
    task_rows: u32,      // A rows a forward task holds at most
}

@group(0) @binding(0) var<storage, read> descriptors: array<u32>;
@group(0) @binding(1) var<storage, read> tasks: array<Task>;
@group(0) @binding(2) var<storage, read_write> nearest: array<Nearest>;
@group(0) @binding(3) var<uniform> params: Params;
// The reverse keys: for each task and B row, the best of the task's A
// rows for that B row, as
// score << REVERSE_ROW_BITS | (REVERSE_ROW_MASK - row within the task),
// so that the larger key is the higher score, then the lower row. Written
// by the forward kernels (either) where params.mutual == MUTUAL_BY_KEYS,
// read by keep_matches (match_mutual.wgsl).
@group(0) @binding(13) var<storage, read_write> reverse_keys: array<u32>;

// Four packed words (16 bytes) a vec4; a descriptor is 8 of them. Kept
// in named registers (not an array indexed in a loop: llvmpipe turns such
// an index into per-lane memory gathers).
const V4: u32 = 8u;
var<workgroup> tile: array<vec4<u32>, TILE_ROWS * V4>;
// The reverse keys of a tile: every lane's key for each of its B rows, a
// B row's keys side by side (so a lane's stores, one B row at a time, are
// consecutive words), KEY_STRIDE = WORKGROUP + 1 apart (so that the lanes
// reducing one B row each read words in different banks on a GPU). Then
// each B row's best over the workgroup in two steps: KEY_PARTS lanes a B
// row, each over WORKGROUP / KEY_PARTS lanes' keys, into key_parts; then
// one lane a row over its parts. Workgroup memory, not subgroup
// reductions, so that any adapter runs it (WebGPU's default 16 KiB holds
// the tile, 4 KiB, and these, 8.4 KiB).
const KEY_PARTS: u32 = WORKGROUP / TILE_ROWS;
var<workgroup> tile_keys: array<u32, TILE_ROWS * KEY_STRIDE>;
var<workgroup> key_parts: array<u32, WORKGROUP>;

fn dot16(a: vec4<u32>, b: vec4<u32>) -> u32 {
    return dot4U8Packed(a.x, b.x) + dot4U8Packed(a.y, b.y) + dot4U8Packed(a.z, b.z) + dot4U8Packed(a.w, b.w);
}

fn row_word4(row: u32, j: u32) -> vec4<u32> {
    let w = row * D4 + 4u * j;
    return vec4<u32>(descriptors[w], descriptors[w + 1u], descriptors[w + 2u], descriptors[w + 3u]);
}

// The task of a workgroup: tasks are spread over y and z (one grid
// dimension holds at most 65535 workgroups). The grid may overhang the
// last task: its callers return there.
fn task_index(wg: vec3<u32>, groups: vec3<u32>) -> u32 {
    return wg.z * groups.y + wg.y;
}

// The A row lane `lane` of a task holds, clamped to the task's last row so
// that lanes past it load a real row (their results are never written).
fn a_row(task: Task, lane: u32) -> u32 {
    return min(task.a_first + lane, task.a_first + task.a_rows - 1u);
}

@compute @workgroup_size(WORKGROUP)
fn nearest_two(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    let task_id = task_index(wg, groups);
    if (task_id >= params.tasks) {
        return;
    }
    let task = tasks[task_id];
    let has_row = lane < task.a_rows;
    // Lanes past the task's rows score its last row again (a_row clamps),
    // with the same score and a smaller tag: they never win a reverse key.
    let row = a_row(task, lane);
    let tag = REVERSE_ROW_MASK - lane;
    //#unroll j 8
    let a{j} = row_word4(row, {j}u);
    //#end
    // Scores as i32 so that -1 marks "none yet" below any real score.
    var best = -1;
    var second = -1;
    var best_index = NO_INDEX;
    for (var start = 0u; start < task.b_rows; start += TILE_ROWS) {
        let rows = min(TILE_ROWS, task.b_rows - start);
        for (var e = lane; e < TILE_ROWS * V4; e += WORKGROUP) {
            let r = e / V4;
            var v = vec4<u32>(0u);
            if (r < rows) {
                v = row_word4(task.b_first + start + r, e % V4);
            }
            tile[e] = v;
        }
        workgroupBarrier();
        for (var r = 0u; r < rows; r++) {
            let t = r * V4;
            let acc = dot16(a0, tile[t]) + dot16(a1, tile[t + 1u]) + dot16(a2, tile[t + 2u]) + dot16(a3, tile[t + 3u])
                + dot16(a4, tile[t + 4u]) + dot16(a5, tile[t + 5u]) + dot16(a6, tile[t + 6u]) + dot16(a7, tile[t + 7u]);
            tile_keys[r * KEY_STRIDE + lane] = (acc << REVERSE_ROW_BITS) | tag;
            let s = i32(acc);
            if (s > best) {
                second = best;
                best = s;
                best_index = start + r;
            } else if (s > second) {
                second = s;
            }
        }
        if (params.mutual == MUTUAL_BY_KEYS) {
            workgroupBarrier(); // the tile's keys are stored
            write_reverse_keys(task, start, rows, lane);
        }
        workgroupBarrier();
    }
    if (has_row) {
        nearest[task.out_first + lane] = Nearest(best_index, f32(best), f32(second), 0u);
    }
}

// The reverse keys of a tile's `rows` B rows (from B row `start`) into
// the task's, from every lane's keys in tile_keys.
fn write_reverse_keys(task: Task, start: u32, rows: u32, lane: u32) {
    let b = lane % TILE_ROWS;
    let part = lane / TILE_ROWS;
    let lanes_per_part = WORKGROUP / KEY_PARTS;
    var top = 0u;
    for (var i = part * lanes_per_part; i < (part + 1u) * lanes_per_part; i++) {
        top = max(top, tile_keys[b * KEY_STRIDE + i]);
    }
    key_parts[lane] = top;
    workgroupBarrier();
    if (lane < rows) {
        var key = key_parts[lane];
        for (var p = 1u; p < KEY_PARTS; p++) {
            key = max(key, key_parts[p * TILE_ROWS + lane]);
        }
        reverse_keys[task.key_first + start + lane] = key;
    }
}
