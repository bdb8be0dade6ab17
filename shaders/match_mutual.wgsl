// Compiled after match.wgsl and the subgroup kernel (their bindings,
// tasks and helpers): Lowe's ratio test and the mutual check on the
// device, so that a batch of pairs is matched in one submission and one
// word per row of A comes back (its match in B, or NO_INDEX), instead of
// every row's two nearest and a second submission for the way back.
//
// The subgroup kernel needs no way back: its forward pass writes each B
// row's best A row as reverse keys (match.wgsl), and keep_matches checks
// against them (params.mutual == MUTUAL_BY_KEYS). The way back below
// serves the tiled kernel (MUTUAL_WAY_BACK):
//
//   nearest_two ─→ pick_rows ─→ plan_back ─→ nearest_two ─→ keep_matches
//   all of A       B rows that   the way-back   (indirect)      ratio + mutual,
//   against B      pass the      tasks and      those rows      one word
//                  ratio, copied their grid     against A       per A row
//                  out once
//
// The way back scores only the picked rows of B (a wrong candidate image
// leaves few): pick_rows copies each picked row's descriptor once to the
// pair's next free slot, past the sets in the descriptor buffer, so the
// forward kernel runs over them unchanged, on as many tasks as the picked
// rows fill (plan_back writes them and the grid). The slots fill in any
// order; `picked` remembers each row's, so the result does not depend on it.
//
// pick_rows and keep_matches give one invocation to each row of A,
// ROW_GROUP to a workgroup: llvmpipe pays per workgroup, and the forward
// tasks of the subgroup kernel hold LANE_ROWS * SUBGROUP_WIDTH rows.

// Per-B-row slots of all pairs (a pair's from its b_slot_first): 0 while a
// row is not picked, then 1 + its slot.
@group(0) @binding(4) var<storage, read_write> picked: array<atomic<u32>>;
@group(0) @binding(5) var<storage, read_write> picked_counts: array<atomic<u32>>; // per pair
// The descriptor buffer of binding 0, written: picked rows go to its slots.
@group(0) @binding(6) var<storage, read_write> slot_descriptors: array<u32>;
// The way back's tasks (its A rows: the slots), written on the device,
// and their grid (x, y, z workgroups).
@group(0) @binding(7) var<storage, read_write> back_tasks: array<Task>;
@group(0) @binding(10) var<storage, read_write> back_grid: array<u32, 3>;
// One entry per pair with tasks: a_first, a_rows (its A), b_rows, pair, b_slot_first.
@group(0) @binding(11) var<storage, read> pair_table: array<Task>;
// The way back's nearest, per slot.
@group(0) @binding(8) var<storage, read> back_nearest: array<Nearest>;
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

// Each B row that an A row passing the ratio test picked takes its pair's
// next slot, once, and its descriptor is copied there. Dispatched over the
// forward tasks.
@compute @workgroup_size(ROW_GROUP)
fn pick_rows(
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
    if (!passes_ratio(n)) {
        return;
    }
    let flag = task.b_slot_first + n.index;
    // The first to claim the row (0 -> 1) lists it; a later claim must not
    // overwrite the slot stored below, and max(1 + slot, 1) does not.
    if (atomicMax(&picked[flag], 1u) != 0u) {
        return; // another row picked it first
    }
    let slot = task.b_slot_first + atomicAdd(&picked_counts[task.pair], 1u);
    atomicStore(&picked[flag], 1u + slot);
    let src_word = (task.b_first + n.index) * D4;
    let dst_word = (params.slot_row_first + slot) * D4;
    for (var w = 0u; w < D4; w++) {
        slot_descriptors[dst_word + w] = slot_descriptors[src_word + w];
    }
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

// The way back's tasks, task_rows slots each, for the rows each pair
// picked, packed pair after pair, and their grid. One workgroup: a lane
// per pair, ROW_GROUP pairs at a time, each writing its tasks after the
// earlier pairs' (a scan of the task counts in workgroup memory).
var<workgroup> tasks_before: array<u32, ROW_GROUP>;

@compute @workgroup_size(ROW_GROUP)
fn plan_back(@builtin(local_invocation_index) lane: u32) {
    var base = 0u; // tasks of the earlier chunks (the same in every lane)
    for (var first = 0u; first < params.pairs; first += ROW_GROUP) {
        let i = first + lane;
        var p = Task(0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u);
        var count = 0u;
        if (i < params.pairs) {
            p = pair_table[i];
            count = atomicLoad(&picked_counts[p.pair]);
        }
        let mine = (count + params.task_rows - 1u) / params.task_rows;
        // Inclusive scan (Hillis-Steele), then each lane's own tasks off it.
        tasks_before[lane] = mine;
        workgroupBarrier();
        for (var step = 1u; step < ROW_GROUP; step *= 2u) {
            var add = 0u;
            if (lane >= step) {
                add = tasks_before[lane - step];
            }
            workgroupBarrier();
            tasks_before[lane] += add;
            workgroupBarrier();
        }
        var n = base + tasks_before[lane] - mine;
        for (var start = 0u; start < count; start += params.task_rows) {
            let first_slot = p.b_slot_first + start;
            back_tasks[n] = Task(params.slot_row_first + first_slot, min(params.task_rows, count - start), p.a_first, p.a_rows, first_slot, p.pair, p.b_slot_first, start, 0u, 0u, 0u, 0u);
            n++;
        }
        base += tasks_before[ROW_GROUP - 1u];
        workgroupBarrier(); // every lane has read the scan before the next chunk writes it
    }
    if (lane == 0u) {
        // As split_blocks (src/gpu/mod.rs) spreads a grid over y and z.
        let y = clamp(base, 1u, MAX_WORKGROUPS_PER_DIM);
        back_grid[0] = 1u;
        back_grid[1] = select(0u, y, base > 0u);
        back_grid[2] = (base + y - 1u) / y;
    }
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
    switch params.mutual {
        case MUTUAL_WAY_BACK: {
            let slot = atomicLoad(&picked[task.b_slot_first + b]);
            return slot != 0u && back_nearest[slot - 1u].index == a;
        }
        case MUTUAL_BY_KEYS: {
            return best_of_b_row(task, b) == a;
        }
        default: {
            return true;
        }
    }
}

// The best A row (within the pair) of B row `b`: the highest score over
// the pair's tasks' keys, ties to the lower row (an earlier task's, or
// within a task the key's own order), as the way back's nearest_two.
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
