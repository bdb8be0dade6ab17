// Compiled after topk.wgsl (its bindings and helpers), only on adapters
// with SUBGROUP_WIDTH-wide subgroups.

// Pass 1 for batches of queries: a subgroup scores SUBGROUP_WIDTH queries
// against its rows at once, so that each map read serves all of them. Lane
// l gathers row (block + l) and query (q0 + l), one vec4 at a time; the
// block's SUBGROUP_WIDTH rows reach every lane by subgroupBroadcast (a
// register shuffle), and each lane keeps the top N of its own query. On
// llvmpipe every storage read at a non-constant index is a per-lane gather,
// so the plain scan spends two gathers per (row, query) and vec4; this one
// spends two per SUBGROUP_WIDTH rows. Rows past the end and queries past the
// batch are loaded clamped and never offered or written.
@compute @workgroup_size(SUBGROUP_WIDTH, 1, 1)
fn scan_batched(@builtin(workgroup_id) wg: vec3<u32>, @builtin(subgroup_invocation_id) lane: u32) {
    let slot = wg.x;
    let q = wg.y * SUBGROUP_WIDTH + lane;
    let q_read = min(q, sp.queries - 1u);
    let start = slot * sp.rows_per_invocation;
    if (start >= sp.rows) {
        return; // a whole workgroup past the chunk
    }
    let end = min(start + sp.rows_per_invocation, sp.rows);
    let info = query_info[q_read];
    clear_top();
    for (var block = start; block < end; block += SUBGROUP_WIDTH) {
        let row = min(block + lane, sp.rows - 1u);
        //#unroll r SUBGROUP_WIDTH
        var acc{r} = vec4<f32>(0.0);
        //#end
        for (var j = 0u; j < sp.d4; j++) {
            let m = map_vec4(row * sp.d4 + j);
            let x = queries[q_read * sp.d4 + j];
            //#unroll r SUBGROUP_WIDTH
            acc{r} += subgroupBroadcast(m, {r}u) * x;
            //#end
        }
        //#unroll r SUBGROUP_WIDTH
        consider(acc{r}, block + {r}u, end, info);
        //#end
    }
    if (q < sp.queries) {
        write_candidates(q, sp.first_invocation + slot);
    }
}

fn consider(acc: vec4<f32>, row: u32, end: u32, info: QueryInfo) {
    if (row >= end) {
        return;
    }
    let score = acc.x + acc.y + acc.z + acc.w;
    if (better(score, sp.first_row + row, top_score[sp.top_n - 1u], top_index[sp.top_n - 1u]) && eligible(info, row)) {
        offer(score, sp.first_row + row, sp.top_n);
    }
}

// Pass 1 for a single query: a subgroup splits each row's D4 vec4s over its
// lanes (lane l takes vec4s l, l + SUBGROUP_WIDTH, ...), each lane holding
// its share of the query in registers (D4_PER_LANE vec4s, loaded once), and
// subgroupAdd joins the partial dot products. Every map read is a distinct,
// contiguous vec4, where the plain scan gathers the query again for every
// row. All lanes hold the same score, so all keep the same top N; lane 0
// writes it. D4_PER_LANE is ceil(d4 / SUBGROUP_WIDTH) for the map's width.
@compute @workgroup_size(SUBGROUP_WIDTH, 1, 1)
fn scan_split(@builtin(workgroup_id) wg: vec3<u32>, @builtin(subgroup_invocation_id) lane: u32) {
    let slot = wg.x;
    let q = wg.y;
    let start = slot * sp.rows_per_invocation;
    if (start >= sp.rows) {
        return; // a whole workgroup past the chunk
    }
    let end = min(start + sp.rows_per_invocation, sp.rows);
    let info = query_info[q];
    // The lane's share of the query; zero past d4, so that the clamped map
    // reads there add nothing.
    //#unroll k D4_PER_LANE
    let j{k} = {k}u * SUBGROUP_WIDTH + lane;
    let x{k} = select(vec4<f32>(0.0), queries[q * sp.d4 + min(j{k}, sp.d4 - 1u)], j{k} < sp.d4);
    let m{k} = min(j{k}, sp.d4 - 1u);
    //#end
    clear_top();
    for (var row = start; row < end; row++) {
        var acc = vec4<f32>(0.0);
        let base = row * sp.d4;
        //#unroll k D4_PER_LANE
        acc += map_vec4(base + m{k}) * x{k};
        //#end
        let score = subgroupAdd(acc.x + acc.y + acc.z + acc.w);
        if (better(score, sp.first_row + row, top_score[sp.top_n - 1u], top_index[sp.top_n - 1u]) && eligible(info, row)) {
            offer(score, sp.first_row + row, sp.top_n);
        }
    }
    if (lane == 0u) {
        write_candidates(q, sp.first_invocation + slot);
    }
}
