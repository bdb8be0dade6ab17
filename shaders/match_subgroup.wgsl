// Compiled after match.wgsl (its bindings and helpers), only on adapters
// with SUBGROUP_WIDTH-wide subgroups.

// Variant for CPU adapters with 8-wide subgroups (llvmpipe). The tiled
// kernel reads each B word from workgroup memory at a loop-carried index,
// which llvmpipe turns into one scalar load per lane although every lane
// reads the same word: 8 loads per word used. Here a subgroup owns
// SUBGROUP_WIDTH rows of A (one per lane, in registers) and walks B
// SUBGROUP_WIDTH rows at a time: lane l gathers B row (start + l), a
// different row per lane so no load is wasted, and subgroupBroadcast (a
// register shuffle) hands each row to every lane. The same scores as the
// tiled kernel and the CPU, rows offered in increasing order (ties to the
// lower index). Rows past B's end are loaded clamped and never offered.
@compute @workgroup_size(SUBGROUP_WIDTH)
fn nearest_two_subgroup(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let task_id = task_index(wg, groups);
    if (task_id >= params.tasks) {
        return; // whole workgroups past the last task
    }
    let task = tasks[task_id];
    let row = a_row(task, lane);
    //#unroll j 8
    let a{j} = row_word4(row, {j}u);
    //#end
    var best = -1;
    var second = -1;
    var best_index = NO_INDEX;
    for (var start = 0u; start < task.b_rows; start += SUBGROUP_WIDTH) {
        let own = task.b_first + min(start + lane, task.b_rows - 1u);
        //#unroll j 8
        let b{j} = row_word4(own, {j}u);
        //#end
        let rows = min(SUBGROUP_WIDTH, task.b_rows - start);
        //#unroll k SUBGROUP_WIDTH
        let s{k} = i32(dot16(a0, subgroupBroadcast(b0, {k}u)) + dot16(a1, subgroupBroadcast(b1, {k}u)) + dot16(a2, subgroupBroadcast(b2, {k}u)) + dot16(a3, subgroupBroadcast(b3, {k}u)) + dot16(a4, subgroupBroadcast(b4, {k}u)) + dot16(a5, subgroupBroadcast(b5, {k}u)) + dot16(a6, subgroupBroadcast(b6, {k}u)) + dot16(a7, subgroupBroadcast(b7, {k}u)));
        if ({k}u < rows && s{k} > best) {
            second = best;
            best = s{k};
            best_index = start + {k}u;
        } else if ({k}u < rows && s{k} > second) {
            second = s{k};
        }
        //#end
    }
    if (lane < task.a_rows) {
        nearest[task.out_first + lane] = Nearest(best_index, f32(best), f32(second), 0u);
    }
}
