// Retrieval: dot-product scores of queries against a map of descriptors, and
// the top N per query, without the scores ever leaving the GPU.
//
// Pass 1 (`scan`, f32 or f16 map by the HALF override), per map chunk: invocation g of a query
// scores the rows [g * rows_per_invocation, ...) of the chunk and keeps its
// own top N (private, sorted); it writes them as candidates. Pass 2
// (`merge`): one workgroup per query reduces all candidates to the top N.
// `scan_batched` (topk_subgroup.wgsl) is pass 1 for batches on adapters with
// subgroups: one map read serves several queries.
// Order: higher score first, ties to the lower map index; NaN scores never
// enter. Rows whose scene label differs from the query's (when it has one)
// and the query's excluded indices are skipped.

const NO_INDEX: u32 = 0xffffffffu;
const ANY_LABEL: u32 = 0xffffffffu;

struct ScanParams {
    rows: u32,               // rows in this chunk
    first_row: u32,          // map index of the chunk's row 0
    d4: u32,                 // vec4s per descriptor
    top_n: u32,
    rows_per_invocation: u32,
    invocations: u32,        // per query, over all chunks
    first_invocation: u32,   // this chunk's first invocation slot
    queries: u32,            // in the batch
}

struct QueryInfo {
    label: u32,
    exclude_offset: u32,
    exclude_count: u32,
    _pad: u32,
}

struct Candidate {
    score: f32,
    index: u32,
}

@group(0) @binding(0) var<storage, read> queries: array<vec4<f32>>;      // [q][d4]
@group(0) @binding(1) var<storage, read> query_info: array<QueryInfo>;
@group(0) @binding(2) var<storage, read> excluded: array<u32>;
@group(0) @binding(3) var<storage, read> labels: array<u32>;             // [chunk rows]
@group(0) @binding(4) var<storage, read_write> candidates: array<Candidate>; // [q][invocations][top_n]
@group(0) @binding(5) var<uniform> sp: ScanParams;
@group(0) @binding(6) var<storage, read> map_f32: array<vec4<f32>>;      // [rows][d4]
@group(0) @binding(7) var<storage, read> map_f16: array<vec2<u32>>;      // [rows][d4], 4 halves each

// Set per pipeline: the map holds f16 (packed in pairs) instead of f32.
override HALF: bool = false;

fn map_vec4(i: u32) -> vec4<f32> {
    if (HALF) {
        let packed = map_f16[i];
        return vec4<f32>(unpack2x16float(packed.x), unpack2x16float(packed.y));
    }
    return map_f32[i];
}

fn better(s: f32, i: u32, t: f32, j: u32) -> bool {
    return s > t || (s == t && i < j);
}

fn is_excluded(info: QueryInfo, index: u32) -> bool {
    for (var e = 0u; e < info.exclude_count; e++) {
        if (excluded[info.exclude_offset + e] == index) {
            return true;
        }
    }
    return false;
}

var<private> top_score: array<f32, MAX_TOP>;
var<private> top_index: array<u32, MAX_TOP>;

fn clear_top() {
    for (var k = 0u; k < MAX_TOP; k++) {
        top_score[k] = -0x1.fffffep+127f; // the lowest f32 (hex: exact): a real score ties it and wins on index
        top_index[k] = NO_INDEX;
    }
}

// Inserts into the sorted private list if it beats the last entry.
fn offer(score: f32, index: u32, n: u32) {
    if (!better(score, index, top_score[n - 1u], top_index[n - 1u])) {
        return;
    }
    var k = n - 1u;
    while (k > 0u && better(score, index, top_score[k - 1u], top_index[k - 1u])) {
        top_score[k] = top_score[k - 1u];
        top_index[k] = top_index[k - 1u];
        k -= 1u;
    }
    top_score[k] = score;
    top_index[k] = index;
}

fn write_candidates(q: u32, slot: u32) {
    let base = (q * sp.invocations + slot) * sp.top_n;
    for (var k = 0u; k < sp.top_n; k++) {
        candidates[base + k] = Candidate(top_score[k], top_index[k]);
    }
}

fn eligible(info: QueryInfo, row: u32) -> bool {
    if (info.label != ANY_LABEL && labels[row] != info.label) {
        return false;
    }
    return info.exclude_count == 0u || !is_excluded(info, sp.first_row + row);
}

@compute @workgroup_size(SCAN_WORKGROUP, 1, 1)
fn scan(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.y;
    let g = gid.x;
    let per_chunk = (sp.rows + sp.rows_per_invocation - 1u) / sp.rows_per_invocation;
    if (g >= per_chunk) {
        return;
    }
    clear_top();
    let info = query_info[q];
    let start = g * sp.rows_per_invocation;
    let end = min(start + sp.rows_per_invocation, sp.rows);
    for (var row = start; row < end; row++) {
        var acc = vec4<f32>(0.0);
        for (var j = 0u; j < sp.d4; j++) {
            acc += map_vec4(row * sp.d4 + j) * queries[q * sp.d4 + j];
        }
        let score = acc.x + acc.y + acc.z + acc.w;
        if (better(score, sp.first_row + row, top_score[sp.top_n - 1u], top_index[sp.top_n - 1u]) && eligible(info, row)) {
            offer(score, sp.first_row + row, sp.top_n);
        }
    }
    write_candidates(q, sp.first_invocation + g);
}

// --- pass 2 -----------------------------------------------------------------

struct MergeParams {
    invocations: u32,
    top_n: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> merge_in: array<Candidate>;
@group(0) @binding(1) var<storage, read_write> merge_out: array<Candidate>; // [q][top_n]
@group(0) @binding(2) var<uniform> mp: MergeParams;

var<workgroup> shared_score: array<f32, SCAN_WORKGROUP * MAX_TOP>;
var<workgroup> shared_index: array<u32, SCAN_WORKGROUP * MAX_TOP>;

@compute @workgroup_size(SCAN_WORKGROUP, 1, 1)
fn merge(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let q = wg.x;
    let n = mp.top_n;
    clear_top();
    let total = mp.invocations * n;
    for (var c = lid.x; c < total; c += SCAN_WORKGROUP) {
        let cand = merge_in[q * total + c];
        offer(cand.score, cand.index, n);
    }
    for (var k = 0u; k < n; k++) {
        shared_score[lid.x * MAX_TOP + k] = top_score[k];
        shared_index[lid.x * MAX_TOP + k] = top_index[k];
    }
    workgroupBarrier();
    if (lid.x == 0u) {
        clear_top();
        for (var lane = 0u; lane < SCAN_WORKGROUP; lane++) {
            for (var k = 0u; k < n; k++) {
                offer(shared_score[lane * MAX_TOP + k], shared_index[lane * MAX_TOP + k], n);
            }
        }
        for (var k = 0u; k < n; k++) {
            merge_out[q * n + k] = Candidate(top_score[k], top_index[k]);
        }
    }
}
