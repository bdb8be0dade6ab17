//! The descriptor network against torchvision.
//!
//! The expected descriptors were computed by torchvision 0.29 / torch 2.15
//! (CPU, float32) with `weights-tools/make_fixtures.py`, on weights from
//! `weights-tools/synthetic.py` (seed 7), which `pairloc::nn::synthetic`
//! regenerates bit for bit, and on the committed photos in
//! `tests/fixtures/images/`.

mod common;

use common::*;
use pairloc::nn::preprocess::{self, Preprocess};
use pairloc::nn::resnet::Engine;
use pairloc::nn::synthetic;
use pairloc::nn::weights::BackboneWeights;

/// From the same input tensor: max |a - e| / max |e|. f32 accumulation in
/// another order over up to 4608 terms per output, 36 layers deep; measured
/// on llvmpipe 2.1e-7 .. 5.3e-7 (resnet18 image 0 the worst), so about 30x
/// the worst: a systematic error of 1e-5 (a wrong BN epsilon is 1e-4) fails.
const TENSOR_MAX_REL: f32 = 1.5e-5;
/// From the same input tensor: `1 - cosine` is about half the squared
/// relative error (1e-13 here); 1e-9 allows the tolerance above.
const TENSOR_MIN_COSINE: f64 = 1.0 - 1e-9;
/// PNG through decode, resize and crop: Pillow's resampling is reproduced
/// exactly (measured 0 on both PNGs); 1e-6 is about 4 ulp of the inputs.
const PNG_TENSOR_MAX_ABS: f32 = 1e-6;
/// JPEG through our decoder (zune-jpeg, via `image`) vs libjpeg-turbo (PIL):
/// IDCT and chroma upsampling differ by a few levels on some pixels, the
/// same on every run. Measured on rocket.jpg: 1.48e-4 and 1 - cosine 1e-8;
/// twice those.
const JPEG_DESCRIPTOR_MIN_COSINE: f64 = 1.0 - 2e-8;
const JPEG_DESCRIPTOR_MAX_REL: f32 = 3e-4;

const SEED: u64 = 7;
const IMAGES: [&str; 3] = ["chelsea.png", "coffee.png", "rocket.jpg"];

fn engine(arch: &str) -> Engine {
    let blocks = synthetic::block_counts(arch).unwrap();
    let weights = BackboneWeights::from_tensors(&synthetic::resnet_state_dict(blocks, SEED)).unwrap();
    Engine::new(gpu(), &weights).unwrap()
}

fn assert_matches(actual: &[f32], expected: &[f32], dim: usize, max_rel: f32, min_cos: f64, what: &str) {
    for (i, (a, e)) in actual.chunks(dim).zip(expected.chunks(dim)).enumerate() {
        let rel = max_rel_err(a, e);
        let cos = cosine(a, e);
        eprintln!("{what} image {i}: max rel err {rel:.3e}, 1 - cosine {:.2e}", 1.0 - cos);
        assert!(rel <= max_rel, "{what} image {i}: max rel err {rel:.3e} > {max_rel:.1e}");
        assert!(cos >= min_cos, "{what} image {i}: 1 - cosine {:.2e} > {:.1e}", 1.0 - cos, 1.0 - min_cos);
    }
}

#[test]
fn resnet34_matches_torchvision_from_tensors() {
    let (input, shape) = load_npy("inputs.npy");
    let (expected, _) = load_npy("resnet34_seed7.npy");
    let mut e = engine("resnet34");
    let got = e.embed_nchw(&input, shape[0], shape[2], shape[3]).unwrap();
    assert_matches(&got, &expected, 512, TENSOR_MAX_REL, TENSOR_MIN_COSINE, "resnet34");
}

#[test]
fn resnet34_single_images_match_the_batch() {
    let (input, shape) = load_npy("inputs.npy");
    let (expected, _) = load_npy("resnet34_seed7.npy");
    let mut e = engine("resnet34");
    let per = 3 * shape[2] * shape[3];
    for i in 0..shape[0] {
        let got = e.embed_nchw(&input[i * per..(i + 1) * per], 1, shape[2], shape[3]).unwrap();
        assert_matches(&got, &expected[i * 512..(i + 1) * 512], 512, TENSOR_MAX_REL, TENSOR_MIN_COSINE, "resnet34 batch 1");
    }
}

#[test]
fn resnet34_non_square_input_matches_torchvision() {
    let (input, shape) = load_npy("input_rect.npy");
    assert_eq!(&shape[2..], &[136, 204]);
    let (expected, _) = load_npy("resnet34_seed7_rect.npy");
    let mut e = engine("resnet34");
    let got = e.embed_nchw(&input, 1, 136, 204).unwrap();
    assert_matches(&got, &expected, 512, TENSOR_MAX_REL, TENSOR_MIN_COSINE, "resnet34 136x204");
}

#[test]
fn resnet18_matches_torchvision_from_tensors() {
    let (input, shape) = load_npy("inputs.npy");
    let (expected, _) = load_npy("resnet18_seed7.npy");
    let mut e = engine("resnet18");
    let got = e.embed_nchw(&input, shape[0], shape[2], shape[3]).unwrap();
    assert_matches(&got, &expected, 512, TENSOR_MAX_REL, TENSOR_MIN_COSINE, "resnet18");
}

/// 64x64 inputs (the bundled model's crop): where the subgroup kernel
/// runs, layer3 and layer4 are too small for Winograd to pay and take the
/// direct form, layer1 and layer2 Winograd, both against torchvision. The
/// form is chosen on one image's shape, so a batch gives each image
/// exactly the descriptor it gets alone.
#[test]
fn resnet18_small_inputs_match_torchvision_in_both_forms() {
    use pairloc::gpu::conv::ConvKernel;
    use pairloc::gpu::winograd::pays;
    use pairloc::gpu::{ActivationShape, ConvVariant};
    let (input, shape) = load_npy("inputs_64.npy");
    assert_eq!(&shape[1..], &[3, 64, 64]);
    let (expected, _) = load_npy("resnet18_seed7_64.npy");
    let mut e = engine("resnet18");
    if e.gpu().conv_variant == ConvVariant::Subgroup {
        let kernel = ConvKernel::new(e.gpu());
        let winograd = |n: usize, side: usize, c: usize| pays(&kernel, ActivationShape { n, h: side, w: side, c });
        assert!(winograd(1, 16, 64) && winograd(1, 8, 128), "layer1 and layer2 at 64x64 run Winograd");
        assert!(!winograd(1, 4, 256) && !winograd(1, 2, 512), "layer3 and layer4 of one 64x64 image run direct");
    }
    let batch = e.embed_nchw(&input, shape[0], 64, 64).unwrap();
    assert_matches(&batch, &expected, 512, TENSOR_MAX_REL, TENSOR_MIN_COSINE, "resnet18 64x64 batch");
    let per = 3 * 64 * 64;
    for i in 0..shape[0] {
        let one = e.embed_nchw(&input[i * per..(i + 1) * per], 1, 64, 64).unwrap();
        assert_matches(&one, &expected[i * 512..(i + 1) * 512], 512, TENSOR_MAX_REL, TENSOR_MIN_COSINE, &format!("resnet18 64x64 single, input {i},"));
        assert!(one == batch[i * 512..(i + 1) * 512], "input {i}: alone, its descriptor differs from the batch's");
    }
}

#[test]
fn png_preprocessing_reproduces_torchvision_exactly() {
    let (input, _) = load_npy("inputs.npy");
    let per = 3 * 224 * 224;
    for (i, name) in IMAGES.iter().enumerate().filter(|(_, n)| n.ends_with(".png")) {
        let img = preprocess::load(&fixture(&format!("images/{name}"))).unwrap();
        let ours = Preprocess::default().tensor(&img).unwrap();
        let theirs = &input[i * per..(i + 1) * per];
        let max_abs = ours.iter().zip(theirs).fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        eprintln!("{name}: max |ours - torchvision| = {max_abs:.3e}");
        assert!(max_abs <= PNG_TENSOR_MAX_ABS, "{name}: preprocessing differs by {max_abs}");
    }
}

#[test]
fn whole_image_path_matches_torchvision() {
    let (expected, _) = load_npy("resnet34_seed7.npy");
    let mut e = engine("resnet34");
    for (i, name) in IMAGES.iter().enumerate() {
        let img = preprocess::load(&fixture(&format!("images/{name}"))).unwrap();
        let tensor = Preprocess::default().tensor(&img).unwrap();
        let got = e.embed_nchw(&tensor, 1, 224, 224).unwrap();
        let exp = &expected[i * 512..(i + 1) * 512];
        let (max_rel, min_cos) = if name.ends_with(".jpg") {
            (JPEG_DESCRIPTOR_MAX_REL, JPEG_DESCRIPTOR_MIN_COSINE)
        } else {
            (TENSOR_MAX_REL, TENSOR_MIN_COSINE)
        };
        assert_matches(&got, exp, 512, max_rel, min_cos, name);
    }
}
