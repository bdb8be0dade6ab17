//! Each WGSL kernel against a plain CPU reference (f64 accumulation), on
//! shapes that stress the edges: channel counts that are not multiples of 4,
//! odd spatial sizes, stride 2 with padding, batch > 1, more pixel blocks
//! than one grid dimension holds, and every conv variant the adapter runs.

mod common;

use common::*;
use pairloc::gpu::conv::{ConvGeometry, ConvHost, ConvKernel, ConvLayer, Epilogue};
use pairloc::gpu::pool::{MaxPoolGeometry, PoolKernels};
use pairloc::gpu::{nchw_to_nhwc4, nhwc4_to_nchw, submit, ActivationShape, ConvVariant, Gpu};
use pairloc::rng::SplitMix64;
use std::sync::Arc;

/// f32 accumulation against f64, relative to the output's largest value.
const KERNEL_MAX_REL: f32 = 1e-5;

fn random(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = SplitMix64(seed);
    (0..len).map(|_| rng.next_signed_unit()).collect()
}

/// NCHW convolution with bias, optional residual (NCHW) and ReLU.
fn conv_reference(
    x: &[f32],
    s: ActivationShape,
    g: ConvGeometry,
    w: &[f32],
    b: &[f32],
    residual: Option<&[f32]>,
    relu: bool,
) -> (Vec<f32>, ActivationShape) {
    let (oh, ow) = g.output_size(s.h, s.w).unwrap();
    let (ci, co, k) = (g.in_channels, g.out_channels, g.kernel);
    let mut out = vec![0.0f32; s.n * co * oh * ow];
    for n in 0..s.n {
        for o in 0..co {
            for y in 0..oh {
                for xx in 0..ow {
                    let mut acc = b[o] as f64;
                    for i in 0..ci {
                        for kh in 0..k {
                            for kw in 0..k {
                                let iy = (y * g.stride + kh) as isize - g.pad as isize;
                                let ix = (xx * g.stride + kw) as isize - g.pad as isize;
                                if iy < 0 || ix < 0 || iy >= s.h as isize || ix >= s.w as isize {
                                    continue;
                                }
                                let xv = x[((n * ci + i) * s.h + iy as usize) * s.w + ix as usize] as f64;
                                acc += xv * w[((o * ci + i) * k + kh) * k + kw] as f64;
                            }
                        }
                    }
                    let idx = ((n * co + o) * oh + y) * ow + xx;
                    if let Some(r) = residual {
                        acc += r[idx] as f64;
                    }
                    out[idx] = if relu { acc.max(0.0) as f32 } else { acc as f32 };
                }
            }
        }
    }
    (out, ActivationShape { n: s.n, h: oh, w: ow, c: co })
}

/// A device running `variant`, or `None` with the skip named on stderr
/// (a failure where `common::REQUIRE_ALL_VARIANTS` is set).
fn open_variant(variant: ConvVariant) -> Option<Arc<Gpu>> {
    let gpu = Gpu::new(None).expect("a Vulkan adapter (scripts/ensure-vulkan.sh installs lavapipe)");
    let name = gpu.info.name.clone();
    let opened = gpu.with_conv_variant(variant).map(Arc::new);
    if opened.is_none() {
        common::skip_variant(&format!("{name} cannot run the {variant:?} conv variant"));
    }
    opened
}

/// Every conv variant this adapter can run, each skip named; uniform-input
/// and tiled run everywhere, so at least those two.
fn variants() -> Vec<(ConvVariant, Arc<Gpu>)> {
    let all: Vec<_> = [ConvVariant::Subgroup, ConvVariant::UniformInput, ConvVariant::Tiled]
        .into_iter()
        .filter_map(|v| open_variant(v).map(|g| (v, g)))
        .collect();
    assert!(all.len() >= 2, "only {} conv variants could be opened", all.len());
    all
}

struct ConvCase {
    n: usize,
    h: usize,
    w: usize,
    geometry: ConvGeometry,
    residual: bool,
    relu: bool,
}

fn check_conv(case: &ConvCase, seed: u64) {
    let g = case.geometry;
    let shape = ActivationShape { n: case.n, h: case.h, w: case.w, c: g.in_channels };
    let x = random(shape.n * shape.c * shape.h * shape.w, seed);
    let w = random(g.out_channels * g.in_channels * g.kernel * g.kernel, seed + 1);
    let b = random(g.out_channels, seed + 2);
    let (oh, ow) = g.output_size(case.h, case.w).unwrap();
    let out_shape = ActivationShape { n: case.n, h: oh, w: ow, c: g.out_channels };
    let r = case.residual.then(|| random(out_shape.n * out_shape.c * oh * ow, seed + 3));
    let (expected, _) = conv_reference(&x, shape, g, &w, &b, r.as_deref(), case.relu);
    let host = ConvHost::from_oihw(g, &w, &b);
    for (variant, gpu) in variants() {
        let kernel = ConvKernel::new(&gpu);
        let layer = ConvLayer::upload(&gpu, "test", &host).unwrap();
        let input = gpu.storage_init("x", &nchw_to_nhwc4(&x, shape)).unwrap();
        let residual = r.as_ref().map(|r| gpu.storage_init("r", &nchw_to_nhwc4(r, out_shape)).unwrap());
        let output = gpu.storage("y", out_shape.bytes()).unwrap();
        let epilogue = Epilogue { relu: case.relu, residual: residual.as_ref() };
        let (d, got_shape) = kernel.dispatch(&gpu, &layer, (&input, shape), &output, epilogue).unwrap();
        assert_eq!(got_shape, out_shape);
        submit(&gpu, &[d], |_| {});
        let padded = gpu.download(&output, out_shape.padded_len()).unwrap();
        // The channel padding must stay zero: the next layer reads it.
        let c4 = out_shape.c4() * 4;
        assert!(padded.chunks(c4).all(|px| px[g.out_channels..].iter().all(|&v| v == 0.0)), "{variant:?}: padding not zero");
        let got = nhwc4_to_nchw(&padded, out_shape);
        let err = max_rel_err(&got, &expected);
        assert!(err <= KERNEL_MAX_REL, "{variant:?} {g:?} {}x{}x{}: max rel err {err:.3e}", case.n, case.h, case.w);
    }
}

fn geometry(in_channels: usize, out_channels: usize, kernel: usize, stride: usize, pad: usize) -> ConvGeometry {
    ConvGeometry { in_channels, out_channels, kernel, stride, pad }
}

#[test]
fn conv3x3_odd_channels_residual_relu() {
    check_conv(&ConvCase { n: 2, h: 9, w: 11, geometry: geometry(5, 7, 3, 1, 1), residual: true, relu: true }, 10);
}

#[test]
fn conv7x7_stride2_like_the_stem() {
    check_conv(&ConvCase { n: 3, h: 13, w: 10, geometry: geometry(3, 6, 7, 2, 3), residual: false, relu: true }, 20);
}

/// The stem as the engine runs it (`nn::stem`: a 4x4 stride-1 convolution
/// on the input's space-to-depth), on even and odd sizes, against the
/// reference 7x7 stride-2 convolution, through every variant.
#[test]
fn stem_on_space_to_depth_equals_the_7x7_stride2_convolution() {
    let g = geometry(3, 20, 7, 2, 3);
    for (n, h, w, seed) in [(2, 16, 12, 40), (1, 13, 9, 50), (1, 1, 2, 60)] {
        let shape = ActivationShape { n, h, w, c: 3 };
        let x = random(n * 3 * h * w, seed);
        let (wt, b) = (random(20 * 3 * 49, seed + 1), random(20, seed + 2));
        let (expected, out_shape) = conv_reference(&x, shape, g, &wt, &b, None, true);
        let host = pairloc::nn::stem::weights(&ConvHost::from_oihw(g, &wt, &b));
        for (variant, gpu) in variants() {
            let kernel = ConvKernel::new(&gpu);
            let layer = ConvLayer::upload(&gpu, "stem", &host).unwrap();
            let input = gpu.storage_init("x", &pairloc::nn::stem::input(&x, n, h, w)).unwrap();
            let output = gpu.storage("y", out_shape.bytes()).unwrap();
            let epilogue = Epilogue { relu: true, residual: None };
            let (d, got_shape) = kernel.dispatch(&gpu, &layer, (&input, pairloc::nn::stem::input_shape(n, h, w)), &output, epilogue).unwrap();
            assert_eq!(got_shape, out_shape, "{variant:?} {h}x{w}");
            submit(&gpu, &[d], |_| {});
            let got = nhwc4_to_nchw(&gpu.download(&output, out_shape.padded_len()).unwrap(), out_shape);
            let err = max_rel_err(&got, &expected);
            assert!(err <= KERNEL_MAX_REL, "{variant:?} {n}x{h}x{w}: max rel err {err:.3e}");
        }
    }
}

#[test]
fn conv1x1_stride2_shortcut() {
    check_conv(&ConvCase { n: 2, h: 9, w: 9, geometry: geometry(6, 10, 1, 2, 0), residual: false, relu: false }, 30);
}

#[test]
fn conv3x3_stride2_many_output_channels() {
    // 70 output channels: 18 vec4 columns, more than one workgroup's worth.
    check_conv(&ConvCase { n: 1, h: 15, w: 8, geometry: geometry(13, 70, 3, 2, 1), residual: true, relu: true }, 40);
}

#[test]
fn conv_with_more_pixel_blocks_than_one_grid_dimension() {
    // 800 x 700 = 560 000 pixels: more than 65 535 blocks of 8 (or of 4).
    check_conv(&ConvCase { n: 1, h: 800, w: 700, geometry: geometry(4, 4, 1, 1, 0), residual: false, relu: false }, 50);
}

fn max_pool_reference(x: &[f32], s: ActivationShape, g: MaxPoolGeometry) -> Vec<f32> {
    let (oh, ow) = g.output_size(s.h, s.w).unwrap();
    let mut out = vec![f32::NEG_INFINITY; s.n * s.c * oh * ow];
    for nc in 0..s.n * s.c {
        for y in 0..oh {
            for xx in 0..ow {
                for kh in 0..g.kernel {
                    for kw in 0..g.kernel {
                        let iy = (y * g.stride + kh) as isize - g.pad as isize;
                        let ix = (xx * g.stride + kw) as isize - g.pad as isize;
                        if iy >= 0 && ix >= 0 && iy < s.h as isize && ix < s.w as isize {
                            let v = x[(nc * s.h + iy as usize) * s.w + ix as usize];
                            let o = &mut out[(nc * oh + y) * ow + xx];
                            *o = o.max(v);
                        }
                    }
                }
            }
        }
    }
    out
}

#[test]
fn max_pool_3x3_stride2_padded_odd_sizes() {
    let gpu = gpu();
    let pools = PoolKernels::new(&gpu);
    let g = MaxPoolGeometry { kernel: 3, stride: 2, pad: 1 };
    for (n, h, w, c) in [(2, 9, 7, 5), (1, 112, 112, 64), (3, 4, 5, 3)] {
        let shape = ActivationShape { n, h, w, c };
        // All negative: padding must not win as a zero would.
        let x: Vec<f32> = random(n * c * h * w, 60).iter().map(|v| v - 2.0).collect();
        let expected = max_pool_reference(&x, shape, g);
        let input = gpu.storage_init("x", &nchw_to_nhwc4(&x, shape)).unwrap();
        let (oh, ow) = g.output_size(h, w).unwrap();
        let out_shape = ActivationShape { n, h: oh, w: ow, c };
        let output = gpu.storage("y", out_shape.bytes()).unwrap();
        let (d, got_shape) = pools.max_pool(&gpu, g, (&input, shape), &output).unwrap();
        assert_eq!(got_shape, out_shape);
        submit(&gpu, &[d], |_| {});
        let got = nhwc4_to_nchw(&gpu.download(&output, out_shape.padded_len()).unwrap(), out_shape);
        assert_eq!(got, expected, "max pool {n}x{h}x{w}x{c}");
    }
}

#[test]
fn global_average_pool_odd_sizes() {
    let gpu = gpu();
    let pools = PoolKernels::new(&gpu);
    for (n, h, w, c) in [(2, 5, 3, 6), (1, 7, 7, 512), (3, 1, 1, 3)] {
        let shape = ActivationShape { n, h, w, c };
        let x = random(n * c * h * w, 70);
        let mut expected = vec![0.0f32; n * c];
        for (i, e) in expected.iter_mut().enumerate() {
            let sum: f64 = x[i * h * w..(i + 1) * h * w].iter().map(|&v| v as f64).sum();
            *e = (sum / (h * w) as f64) as f32;
        }
        let input = gpu.storage_init("x", &nchw_to_nhwc4(&x, shape)).unwrap();
        let out_shape = ActivationShape { n, h: 1, w: 1, c };
        let output = gpu.storage("y", out_shape.bytes()).unwrap();
        let (d, got_shape) = pools.global_avg_pool(&gpu, (&input, shape), &output).unwrap();
        assert_eq!(got_shape, out_shape);
        submit(&gpu, &[d], |_| {});
        let got = nhwc4_to_nchw(&gpu.download(&output, out_shape.padded_len()).unwrap(), out_shape);
        let err = max_rel_err(&got, &expected);
        assert!(err <= KERNEL_MAX_REL, "avg pool {n}x{h}x{w}x{c}: {err:.3e}");
    }
}

#[test]
fn winograd_matches_the_direct_reference_on_odd_sizes() {
    use pairloc::gpu::winograd::{WinogradKernels, WinogradLayer};
    // Winograd runs only beside the subgroup kernel; without it, the skip is named.
    let Some(gpu) = open_variant(ConvVariant::Subgroup) else { return };
    let (kernel, wk) = (ConvKernel::new(&gpu), WinogradKernels::new(&gpu));
    // Odd sizes leave partial 2x2 tiles at the right and bottom edges.
    for (n, h, w, ci, co, seed) in [(2, 7, 9, 5, 7, 80), (1, 14, 14, 64, 70, 81), (3, 1, 3, 4, 4, 82)] {
        let g = geometry(ci, co, 3, 1, 1);
        let shape = ActivationShape { n, h, w, c: ci };
        let out_shape = ActivationShape { c: co, ..shape };
        let x = random(n * ci * h * w, seed);
        let wt = random(co * ci * 9, seed + 1);
        let b = random(co, seed + 2);
        let r = random(n * co * h * w, seed + 3);
        let (expected, _) = conv_reference(&x, shape, g, &wt, &b, Some(&r), true);
        let layer = WinogradLayer::upload(&gpu, "test", &ConvHost::from_oihw(g, &wt, &b)).unwrap();
        let (vb, mb) = layer.scratch_bytes(shape);
        let (v, m) = (gpu.storage("v", vb).unwrap(), gpu.storage("m", mb).unwrap());
        let input = gpu.storage_init("x", &nchw_to_nhwc4(&x, shape)).unwrap();
        let residual = gpu.storage_init("r", &nchw_to_nhwc4(&r, out_shape)).unwrap();
        let output = gpu.storage("y", out_shape.bytes()).unwrap();
        let epilogue = Epilogue { relu: true, residual: Some(&residual) };
        let (ds, got_shape) = wk.dispatch(&gpu, &kernel, &layer, (&input, shape), (&v, &m), &output, epilogue).unwrap();
        assert_eq!(got_shape, out_shape);
        submit(&gpu, &ds, |_| {});
        let got = nhwc4_to_nchw(&gpu.download(&output, out_shape.padded_len()).unwrap(), out_shape);
        let err = max_rel_err(&got, &expected);
        assert!(err <= KERNEL_MAX_REL, "winograd {n}x{h}x{w} {ci}->{co}: max rel err {err:.3e}");
    }
}
