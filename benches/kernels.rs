//! Kernel benchmarks: every distinct convolution of ResNet34 at 224 x 224
//! (GFLOP/s) and the whole forward at batch 1 and 8 (images/s), on the adapter
//! `pairloc` picks (`$PAIRLOC_ADAPTER` to choose, `$PAIRLOC_CONV_VARIANT` to
//! force a kernel variant). The adapter's name is printed with each group,
//! and the conv kernel's short name (its whole description printed before
//! the group); titles are kept short enough for criterion to keep whole
//! (common/).

mod common;

use common::Group;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use pairloc::gpu::conv::{ConvGeometry, ConvHost, ConvKernel, ConvLayer, Epilogue};
use pairloc::gpu::winograd::{WinogradKernels, WinogradLayer};
use pairloc::gpu::{submit, ActivationShape, Gpu};
use pairloc::nn::resnet::Engine;
use pairloc::nn::synthetic;
use pairloc::nn::weights::BackboneWeights;
use std::sync::Arc;
use std::time::Duration;

/// (name, in channels, out channels, kernel, stride, input side)
const RESNET34_CONVS: [(&str, usize, usize, usize, usize, usize); 11] = [
    ("conv1 7x7/2 3-64 @224", 3, 64, 7, 2, 224),
    ("layer1 3x3 64-64 @56", 64, 64, 3, 1, 56),
    ("layer2.0 3x3/2 64-128 @56", 64, 128, 3, 2, 56),
    ("layer2 3x3 128-128 @28", 128, 128, 3, 1, 28),
    ("layer2 down 1x1/2 64-128 @56", 64, 128, 1, 2, 56),
    ("layer3.0 3x3/2 128-256 @28", 128, 256, 3, 2, 28),
    ("layer3 3x3 256-256 @14", 256, 256, 3, 1, 14),
    ("layer3 down 1x1/2 128-256 @28", 128, 256, 1, 2, 28),
    ("layer4.0 3x3/2 256-512 @14", 256, 512, 3, 2, 14),
    ("layer4 3x3 512-512 @7", 512, 512, 3, 1, 7),
    ("layer4 down 1x1/2 256-512 @14", 256, 512, 1, 2, 14),
];

fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = pairloc::rng::SplitMix64(seed);
    (0..len).map(|_| rng.next_signed_unit()).collect()
}

/// A group of `what` on `gpu`'s conv kernel, named by its short name, its
/// description printed.
fn conv_group(what: &str, gpu: &Gpu) -> Group {
    use pairloc::gpu::ConvVariant;
    println!("{what} on {}: conv kernel {}", gpu.info.name, gpu.conv_variant.describe(gpu.subgroup_pixels));
    let names = [ConvVariant::UniformInput, ConvVariant::Subgroup, ConvVariant::Tiled].map(|v| v.name());
    Group::with_detail(what, gpu, " | ", gpu.conv_variant.name(), common::longest(names))
}

fn convs(c: &mut Criterion) {
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    let kernel = ConvKernel::new(&gpu);
    let name = conv_group("conv", &gpu);
    let mut group = c.benchmark_group(&name.name);
    group.sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    for (layer_name, ci, co, k, stride, side) in RESNET34_CONVS {
        let geometry = ConvGeometry { in_channels: ci, out_channels: co, kernel: k, stride, pad: k / 2 };
        let host = ConvHost::from_oihw(geometry, &values(co * ci * k * k, 1), &values(co, 2));
        let layer = ConvLayer::upload(&gpu, layer_name, &host).unwrap();
        let shape = ActivationShape { n: 1, h: side, w: side, c: ci };
        let input = gpu.storage_init("input", &values(shape.padded_len(), 3)).unwrap();
        let (oh, ow) = geometry.output_size(side, side).unwrap();
        let out_shape = ActivationShape { n: 1, h: oh, w: ow, c: co };
        let output = gpu.storage("output", out_shape.bytes()).unwrap();
        let epilogue = Epilogue { relu: true, residual: None };
        let (dispatch, _) = kernel.dispatch(&gpu, &layer, (&input, shape), &output, epilogue).unwrap();
        let flops = 2 * geometry.macs_per_pixel() * (oh * ow) as u64;
        group.throughput(Throughput::Elements(flops));
        group.bench_function(name.title(format!("{layer_name} (FLOP)")), |b| {
            b.iter(|| {
                submit(&gpu, std::slice::from_ref(&dispatch), |_| {});
                gpu.wait().unwrap();
            })
        });
    }
    // conv1 as the engine runs it: a 4x4 stride-1 convolution on the
    // input's space-to-depth (nn::stem), counted in conv1's own FLOP.
    let geometry = ConvGeometry { in_channels: 3, out_channels: 64, kernel: 7, stride: 2, pad: 3 };
    let host = pairloc::nn::stem::weights(&ConvHost::from_oihw(geometry, &values(64 * 3 * 49, 1), &values(64, 2)));
    let layer = ConvLayer::upload(&gpu, "conv1 s2d", &host).unwrap();
    let shape = pairloc::nn::stem::input_shape(1, 224, 224);
    let input = gpu.storage_init("input", &values(shape.padded_len(), 3)).unwrap();
    let output = gpu.storage("output", ActivationShape { n: 1, h: 112, w: 112, c: 64 }.bytes()).unwrap();
    let (dispatch, out) = kernel.dispatch(&gpu, &layer, (&input, shape), &output, Epilogue { relu: true, residual: None }).unwrap();
    assert_eq!((out.h, out.w), (112, 112));
    group.throughput(Throughput::Elements(2 * geometry.macs_per_pixel() * 112 * 112));
    group.bench_function(name.title("conv1 4x4 on space-to-depth (FLOP)".into()), |b| {
        b.iter(|| {
            submit(&gpu, std::slice::from_ref(&dispatch), |_| {});
            gpu.wait().unwrap();
        })
    });
    group.finish();
}

/// The 3x3 stride-1 layers through Winograd F(2x2, 3x3) (three dispatches),
/// counted in the direct convolution's FLOP for comparison.
fn winograd(c: &mut Criterion) {
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    if gpu.conv_variant != pairloc::gpu::ConvVariant::Subgroup {
        eprintln!("winograd: needs the subgroup conv kernel, not {}", gpu.conv_variant.name());
        return;
    }
    let kernel = ConvKernel::new(&gpu);
    let wk = WinogradKernels::new(&gpu);
    let name = Group::new("winograd", &gpu);
    let mut group = c.benchmark_group(&name.name);
    group.sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    for (layer_name, ci, co, k, stride, side) in RESNET34_CONVS.into_iter().filter(|c| c.3 == 3 && c.4 == 1) {
        let geometry = ConvGeometry { in_channels: ci, out_channels: co, kernel: k, stride, pad: 1 };
        let host = ConvHost::from_oihw(geometry, &values(co * ci * k * k, 1), &values(co, 2));
        let layer = WinogradLayer::upload(&gpu, layer_name, &host).unwrap();
        let shape = ActivationShape { n: 1, h: side, w: side, c: ci };
        let input = gpu.storage_init("input", &values(shape.padded_len(), 3)).unwrap();
        let (vb, mb) = layer.scratch_bytes(shape);
        let (v, m) = (gpu.storage("v", vb).unwrap(), gpu.storage("m", mb).unwrap());
        let output = gpu.storage("output", ActivationShape { c: co, ..shape }.bytes()).unwrap();
        let epilogue = Epilogue { relu: true, residual: None };
        let (dispatches, _) = wk.dispatch(&gpu, &kernel, &layer, (&input, shape), (&v, &m), &output, epilogue).unwrap();
        group.throughput(Throughput::Elements(2 * geometry.macs_per_pixel() * (side * side) as u64));
        group.bench_function(name.title(format!("{layer_name} (direct FLOP)")), |b| {
            b.iter(|| {
                submit(&gpu, &dispatches, |_| {});
                gpu.wait().unwrap();
            })
        });
        for (i, d) in dispatches.iter().enumerate() {
            group.bench_function(name.title(format!("{layer_name} step {i} (direct FLOP)")), |b| {
                b.iter(|| {
                    submit(&gpu, std::slice::from_ref(d), |_| {});
                    gpu.wait().unwrap();
                })
            });
        }
    }
    group.finish();
}

fn forward(c: &mut Criterion) {
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    let weights = BackboneWeights::from_tensors(&synthetic::resnet_state_dict([3, 4, 6, 3], 7)).unwrap();
    let mut engine = Engine::new(gpu.clone(), &weights).unwrap();
    let name = conv_group("resnet34 forward 224", &gpu);
    let mut group = c.benchmark_group(&name.name);
    group.sample_size(10).measurement_time(Duration::from_secs(10)).warm_up_time(Duration::from_secs(1));
    for batch in [1usize, 8] {
        let input = values(batch * 3 * 224 * 224, 4);
        group.throughput(Throughput::Elements(batch as u64));
        group.bench_function(name.title(format!("batch {batch} (images)")), |b| b.iter(|| engine.embed_nchw(&input, batch, 224, 224).unwrap()));
    }
    group.finish();
}

criterion_group!(benches, convs, winograd, forward);
criterion_main!(benches);
