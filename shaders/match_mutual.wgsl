// Compiled after match.wgsl and the subgroup kernel (their bindings,
// tasks and helpers): Lowe's ratio test and the mutual check on the
// device, so that a batch of pairs is matched in one submission and one
// word per row of A comes back (its match in B, or NO_INDEX), instead of
// every row's two nearest.
//
//   nearest_two(_subgroup) ─→ keep_matches
//   all of A against B,       ratio test, and the mutual check against
//   each B row's best A row    the reverse keys; one word per A row
//   per task (reverse keys)
//
// The forward kernels form each B row's best A row while they score it
// (the reverse keys, match.wgsl), so the mutual check scores nothing
// again. (Until 2026-12-24 the tiled kernel had a "way back": the B rows
// that the ratio test picked, copied out and scored against all of A in
// a second, indirect forward pass; docs/performance.md has the figures.)
//
// keep_matches gives one invocation to each row of A, ROW_GROUP to a
// workgroup: llvmpipe pays per workgroup, and the forward tasks of the
// subgroup kernel hold LANE_ROWS * SUBGROUP_WIDTH rows.

@group(0) @binding(9) var<storage, read_write> matched: array<u32>; // per A row, as `nearest`

// The host's test on the same f32s (src/matching/mod.rs, `passes_ratio`):
// squared distances of unit vectors are 2 (FULL_SCORE - s) / FULL_SCORE,
// and the common factor is left out, so both sides are exact integers
// below 2^24 and the one product is correctly rounded (WGSL and Vulkan
// both require it): the device and the host agree on every row.
fn passes_ratio(n: Nearest) -> bool {
    if (n.index == NO_INDEX) {
        return false;
    }
    if (n.second < 0.0) {
        return true; // B has one row
    }
    let full = f32(FULL_SCORE);
    return max(full - n.best, 0.0) < params.ratio_sq * max(full - n.second, 0.0);
}

// (task, row within it) of invocation `lane` of a per-row kernel.
fn row_of(wg: vec3<u32>, groups: vec3<u32>, lane: u32) -> vec2<u32> {
    let row = task_index(wg, groups) * ROW_GROUP + lane;
    return vec2<u32>(row / params.task_rows, row % params.task_rows);
}

// Is it a row of A (not past the last task, nor past its task's rows)?
fn is_row(at: vec2<u32>) -> bool {
    return at.x < params.tasks && at.y < tasks[at.x].a_rows;
}

// One word per A row: the B row it matches, or NO_INDEX. Dispatched over
// the forward tasks.
@compute @workgroup_size(ROW_GROUP)
fn keep_matches(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    let at = row_of(wg, groups, lane);
    if (!is_row(at)) {
        return;
    }
    let task = tasks[at.x];
    let n = nearest[task.out_first + at.y];
    var m = NO_INDEX;
    if (passes_ratio(n) && is_mutual(task, n.index, task.a_start + at.y)) {
        m = n.index;
    }
    matched[task.out_first + at.y] = m;
}

// Is A row `a` (within its pair) the best of B row `b`, by the check
// that params.mutual names (any A row is, without one)?
fn is_mutual(task: Task, b: u32, a: u32) -> bool {
    return params.mutual != MUTUAL_BY_KEYS || best_of_b_row(task, b) == a;
}

// The best A row (within the pair) of B row `b`: the highest score over
// the pair's tasks' keys, ties to the lower row (an earlier task's, or
// within a task the key's own order), as nearest_two's own ties.
fn best_of_b_row(task: Task, b: u32) -> u32 {
    // The pair's tasks are consecutive, their keys b_rows apart.
    let first_key = task.key_first - (task.a_start / params.task_rows) * task.b_rows;
    let pair_tasks = (task.pair_a_rows + params.task_rows - 1u) / params.task_rows;
    var best_score = 0u;
    var best_row = NO_INDEX;
    for (var t = 0u; t < pair_tasks; t++) {
        let key = reverse_keys[first_key + t * task.b_rows + b];
        let score = key >> REVERSE_ROW_BITS;
        if (best_row == NO_INDEX || score > best_score) {
            best_score = score;
            best_row = t * params.task_rows + REVERSE_ROW_MASK - (key & REVERSE_ROW_MASK);
        }
    }
    return best_row;
}
