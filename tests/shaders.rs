//! Every WGSL file parses and validates with naga, without a device (the
//! subgroup kernel after conv.wgsl, as the engine compiles it).

fn validate(name: &str, source: &str) {
    let module = naga::front::wgsl::parse_str(source).unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(source)));
    naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
        .validate(&module)
        .unwrap_or_else(|e| panic!("{name}: {e:?}"));
}

#[test]
fn all_shaders_validate() {
    let conv = include_str!("../shaders/conv.wgsl");
    validate("conv.wgsl", conv);
    validate("conv_subgroup.wgsl", &[conv, include_str!("../shaders/conv_subgroup.wgsl")].concat());
    validate("pool.wgsl", include_str!("../shaders/pool.wgsl"));
    validate("winograd.wgsl", include_str!("../shaders/winograd.wgsl"));
    validate("topk.wgsl", include_str!("../shaders/topk.wgsl"));
    validate("synth.wgsl", include_str!("../shaders/synth.wgsl"));
    validate("match.wgsl", &pairloc::matching::shader_source());
}
