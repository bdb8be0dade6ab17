// A plain copy, one vec4 per invocation: the memory-bandwidth yardstick that
// the retrieval benchmark reports its map reads against (benches/pipeline.rs).
@group(0) @binding(0) var<storage, read> src: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> dst: array<vec4<f32>>;

@compute @workgroup_size(COPY_WORKGROUP, 1, 1)
fn copy(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.y * nwg.x * COPY_WORKGROUP + gid.x;
    if (i < arrayLength(&src)) {
        dst[i] = src[i];
    }
}
