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
    use pairloc::gpu::ConvVariant;
    use pairloc::matching::SubgroupTile;
    for variant in [ConvVariant::UniformInput, ConvVariant::Tiled, ConvVariant::Subgroup] {
        for pixels in [8, 24, 40] {
            validate(&format!("conv {variant:?} {pixels} px"), &pairloc::gpu::conv::shader_source(variant, pixels));
        }
    }
    validate("pool.wgsl", &pairloc::gpu::pool::shader_source());
    validate("winograd.wgsl", &pairloc::gpu::winograd::shader_source());
    for d4 in [1, 9, 128] {
        validate("topk.wgsl", &pairloc::retrieval::shader_source(false, d4));
        validate(&format!("topk.wgsl + topk_subgroup.wgsl, {d4} vec4s"), &pairloc::retrieval::shader_source(true, d4));
    }
    validate("synth.wgsl", include_str!("../shaders/synth.wgsl"));
    validate("copy.wgsl", &pairloc::gpu::wgsl::assemble(&[("COPY_WORKGROUP", 64)], &[include_str!("../shaders/copy.wgsl")]));
    validate("match.wgsl + match_mutual.wgsl", &pairloc::matching::shader_source(None));
    for tile in [SubgroupTile::WIDE, SubgroupTile::NARROW] {
        validate(&format!("match.wgsl + match_subgroup.wgsl + match_mutual.wgsl, {tile:?}"), &pairloc::matching::shader_source(Some(tile)));
    }
    validate("normalize.wgsl", &pairloc::retrieval::normalize_source());
    validate("head_input.wgsl", &pairloc::nn::head::gather_source());
    let names = ["sift_scale_space.wgsl", "sift_keypoints.wgsl", "sift_gradients.wgsl", "sift_orientation.wgsl", "sift_descriptors.wgsl"];
    for (name, source) in names.iter().zip(pairloc::features::gpu::shader_sources()) {
        validate(name, &source);
    }
    for (sigma, source) in pairloc::features::gpu::blur_sources() {
        validate(&format!("sift_blur.wgsl, sigma {sigma:.3}"), &source);
    }
}
