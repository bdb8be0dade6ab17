// Compiled after match.wgsl (its bindings and helpers), only on adapters
// with SUBGROUP_WIDTH-wide subgroups.

// Variant for CPU adapters with 8-wide subgroups (llvmpipe). The tiled
// kernel reads each B word from workgroup memory at a loop-carried index,
// which llvmpipe turns into one scalar load per lane although every lane
// reads the same word: 8 loads per word used. Here a subgroup owns
// 2 * SUBGROUP_WIDTH rows of A, two per lane in registers (`lo`: row
// lane, `hi`: row lane + SUBGROUP_WIDTH), and walks B SUBGROUP_WIDTH rows
// at a time: lane l gathers B row (start + l), a different row per lane so
// no load is wasted, and subgroupBroadcast (a register shuffle) hands each
// row to every lane, where it scores against both of the lane's rows.
// Two rows per lane halve the broadcasts per product (measured on
// llvmpipe, 30 pairs of 1024 x 1024: 1.66x faster than one row; three or
// more rows spill and run 1.6x slower than one). The same scores as the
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
    if (task.a_rows == 0u) {
        return; // a way-back task past those planned (match_mutual.wgsl)
    }
    let row_lo = a_row(task, lane);
    let row_hi = a_row(task, lane + SUBGROUP_WIDTH);
    //#unroll j 8
    let lo{j} = row_word4(row_lo, {j}u);
    let hi{j} = row_word4(row_hi, {j}u);
    //#end
    // Scores as i32 so that -1 marks "none yet" below any real score.
    // The running two best of each row, as plain variables: llvmpipe
    // keeps a struct passed through a function in memory (measured 2x slower).
    var best_lo = -1;
    var second_lo = -1;
    var index_lo = NO_INDEX;
    var best_hi = -1;
    var second_hi = -1;
    var index_hi = NO_INDEX;
    for (var start = 0u; start < task.b_rows; start += SUBGROUP_WIDTH) {
        let own = task.b_first + min(start + lane, task.b_rows - 1u);
        //#unroll j 8
        let b{j} = row_word4(own, {j}u);
        //#end
        let rows = min(SUBGROUP_WIDTH, task.b_rows - start);
        //#unroll k SUBGROUP_WIDTH
        let x{k}0 = subgroupBroadcast(b0, {k}u);
        let x{k}1 = subgroupBroadcast(b1, {k}u);
        let x{k}2 = subgroupBroadcast(b2, {k}u);
        let x{k}3 = subgroupBroadcast(b3, {k}u);
        let x{k}4 = subgroupBroadcast(b4, {k}u);
        let x{k}5 = subgroupBroadcast(b5, {k}u);
        let x{k}6 = subgroupBroadcast(b6, {k}u);
        let x{k}7 = subgroupBroadcast(b7, {k}u);
        let s{k}lo = i32(dot16(lo0, x{k}0) + dot16(lo1, x{k}1) + dot16(lo2, x{k}2) + dot16(lo3, x{k}3) + dot16(lo4, x{k}4) + dot16(lo5, x{k}5) + dot16(lo6, x{k}6) + dot16(lo7, x{k}7));
        let s{k}hi = i32(dot16(hi0, x{k}0) + dot16(hi1, x{k}1) + dot16(hi2, x{k}2) + dot16(hi3, x{k}3) + dot16(hi4, x{k}4) + dot16(hi5, x{k}5) + dot16(hi6, x{k}6) + dot16(hi7, x{k}7));
        if ({k}u < rows && s{k}lo > best_lo) {
            second_lo = best_lo;
            best_lo = s{k}lo;
            index_lo = start + {k}u;
        } else if ({k}u < rows && s{k}lo > second_lo) {
            second_lo = s{k}lo;
        }
        if ({k}u < rows && s{k}hi > best_hi) {
            second_hi = best_hi;
            best_hi = s{k}hi;
            index_hi = start + {k}u;
        } else if ({k}u < rows && s{k}hi > second_hi) {
            second_hi = s{k}hi;
        }
        //#end
    }
    if (lane < task.a_rows) {
        nearest[task.out_first + lane] = Nearest(index_lo, f32(best_lo), f32(second_lo), 0u);
    }
    if (lane + SUBGROUP_WIDTH < task.a_rows) {
        nearest[task.out_first + lane + SUBGROUP_WIDTH] = Nearest(index_hi, f32(best_hi), f32(second_hi), 0u);
    }
}
