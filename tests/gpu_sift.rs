//! SIFT on the GPU (src/features/gpu.rs) against references we did not
//! write: OpenCV's `cv::SIFT` (tests/fixtures/sift/, made by
//! weights-tools/sift_reference.py: keypoints and descriptors of the
//! fixture photos with pairloc's settings) and kornia-imgproc's CPU SIFT
//! (the `cpu` backend) on the same grey pixels.
//!
//! For each reference keypoint the test looks for a keypoint of the other
//! set within 1 px and half a layer of scale (the nearest in angle of
//! those), and reports the share found, the position error and the
//! distance of the two RootSIFT descriptors (unit vectors: 0 equal,
//! sqrt 2 orthogonal). Tolerances are named below with what was measured.

mod common;

use pairloc::features::{root_sift_u8, Backend, Extractor, FeatureOptions, Gray, Keypoint, Sift, DESCRIPTOR_LEN, OCTAVE_LAYERS};

const PHOTOS: [&str; 3] = ["chelsea", "coffee", "rocket"];

// Measured on lavapipe (LLVM 15, Mesa 22.3.6), GPU against OpenCV 5.1 on the
// three photos (1024 keypoints each): 99.90-100 % found; position error
// median 3-4e-5 px, max 1.0e-2 px; descriptor distance median 0, p99
// 0.0055 (one u8 step is 1/255 = 0.0039). kornia-imgproc against OpenCV:
// 100 %, 0 px (max 4.9e-4), distance 0. The GPU's differences are float
// rounding in another order (blurs, the 3x3 solve, the histograms), so the
// tolerances are ~5x the measured.
const MIN_FOUND: f64 = 0.995;
const MEDIAN_POSITION_PX: f64 = 2e-4;
const MAX_POSITION_PX: f64 = 0.05;
const MEDIAN_DESCRIPTOR: f64 = 1.0 / 255.0;
const P99_DESCRIPTOR: f64 = 0.03;

/// Reference keypoints found again within 1 px and half a layer of scale.
struct Agreement {
    found: f64,
    median_position_px: f64,
    max_position_px: f64,
    median_descriptor: f64,
    /// The 99th percentile of the descriptor distances.
    p99_descriptor: f64,
}

fn gray(stem: &str) -> Gray {
    let image = image::open(common::fixture(&format!("sift/{stem}.gray.png"))).unwrap().to_luma8();
    Gray { width: image.width() as usize, height: image.height() as usize, pixels: image.as_raw().iter().map(|&v| v as f32).collect() }
}

fn opencv(stem: &str) -> Sift {
    let (table, shape) = common::load_npy(&format!("sift/{stem}.keypoints.npy"));
    assert_eq!(shape[1], 6);
    let bytes = std::fs::read(common::fixture(&format!("sift/{stem}.descriptors.npy"))).unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    let raw: Vec<u8> = npy.into_vec().unwrap();
    let descriptors = raw.chunks_exact(DESCRIPTOR_LEN).flat_map(|d| root_sift_u8(&d.iter().map(|&v| v as f32).collect::<Vec<_>>())).collect();
    let keypoints = table
        .chunks_exact(6)
        .map(|k| Keypoint { x: k[0], y: k[1], size: k[2], angle: k[3], response: k[4], octave: k[5] as i32 })
        .collect();
    Sift { width: 0, height: 0, keypoints, descriptors }
}

fn run(backend: Backend, image: &Gray) -> Sift {
    let gpu = common::gpu();
    let mut extractor = Extractor::new(FeatureOptions { backend, ..FeatureOptions::default() }, &gpu);
    extractor.detect(image).unwrap()
}

fn descriptor(s: &Sift, i: usize) -> impl Iterator<Item = f64> + '_ {
    s.descriptors[i * DESCRIPTOR_LEN..][..DESCRIPTOR_LEN].iter().map(|&v| v as f64 / 255.0)
}

fn angle_gap(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

fn agreement(reference: &Sift, other: &Sift) -> Agreement {
    let half_layer = 0.5 / OCTAVE_LAYERS as f32;
    let (mut positions, mut distances) = (Vec::new(), Vec::new());
    for (i, r) in reference.keypoints.iter().enumerate() {
        let near = other.keypoints.iter().enumerate().filter(|(_, o)| {
            (o.x - r.x).hypot(o.y - r.y) <= 1.0 && (o.size / r.size).log2().abs() <= half_layer
        });
        let Some((j, o)) = near.min_by(|a, b| angle_gap(a.1.angle, r.angle).total_cmp(&angle_gap(b.1.angle, r.angle))) else { continue };
        positions.push((o.x - r.x).hypot(o.y - r.y) as f64);
        distances.push(descriptor(reference, i).zip(descriptor(other, j)).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt());
    }
    let quantile = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v.get(((v.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(f64::NAN)
    };
    Agreement {
        found: positions.len() as f64 / reference.keypoints.len().max(1) as f64,
        median_position_px: quantile(&mut positions, 0.5),
        max_position_px: quantile(&mut positions, 1.0),
        median_descriptor: quantile(&mut distances, 0.5),
        p99_descriptor: quantile(&mut distances, 0.99),
    }
}

fn report(what: &str, a: &Agreement) {
    eprintln!(
        "{what}: {:.2} % found, position error median {:.1e} px, max {:.1e} px; descriptor distance median {:.4}, p99 {:.4}",
        100.0 * a.found,
        a.median_position_px,
        a.max_position_px,
        a.median_descriptor,
        a.p99_descriptor
    );
}

#[test]
fn gpu_sift_finds_opencvs_keypoints_and_descriptors() {
    for stem in PHOTOS {
        let image = gray(stem);
        let reference = opencv(stem);
        let gpu = run(Backend::Gpu, &image);
        let cpu = run(Backend::Cpu, &image);
        eprintln!("{stem} {}x{}: OpenCV {}, gpu {}, cpu {} keypoints", image.width, image.height, reference.keypoints.len(), gpu.keypoints.len(), cpu.keypoints.len());
        let against_opencv = agreement(&reference, &gpu);
        report("  gpu vs OpenCV", &against_opencv);
        report("  cpu vs OpenCV", &agreement(&reference, &cpu));
        let against_cpu = agreement(&cpu, &gpu);
        report("  gpu vs cpu", &against_cpu);
        for (what, a) in [("OpenCV", &against_opencv), ("kornia-imgproc", &against_cpu)] {
            assert!(a.found >= MIN_FOUND, "{stem}: {:.2} % of {what}'s keypoints found", 100.0 * a.found);
            assert!(a.median_position_px <= MEDIAN_POSITION_PX, "{stem}: median position error {} px against {what}", a.median_position_px);
            assert!(a.max_position_px <= MAX_POSITION_PX, "{stem}: max position error {} px against {what}", a.max_position_px);
            assert!(a.median_descriptor <= MEDIAN_DESCRIPTOR, "{stem}: median descriptor distance {} against {what}", a.median_descriptor);
            assert!(a.p99_descriptor <= P99_DESCRIPTOR, "{stem}: p99 descriptor distance {} against {what}", a.p99_descriptor);
        }
        assert_inside(&gpu, image.width, image.height);
    }
}

/// Every keypoint finite and inside the image, every descriptor present.
fn assert_inside(s: &Sift, width: usize, height: usize) {
    assert_eq!(s.descriptors.len(), s.keypoints.len() * DESCRIPTOR_LEN);
    for k in &s.keypoints {
        assert!(k.x.is_finite() && k.y.is_finite() && k.size.is_finite() && k.angle.is_finite() && k.response.is_finite(), "{k:?}");
        assert!(k.x >= 0.0 && k.y >= 0.0 && k.x <= (width - 1) as f32 && k.y <= (height - 1) as f32, "{k:?} outside {width}x{height}");
        assert!((0.0..360.0).contains(&k.angle) && k.size > 0.0, "{k:?}");
    }
}

/// Blank, tiny and odd-sized images: no panic; what is found lies inside.
#[test]
fn blank_tiny_and_odd_images_give_no_or_valid_keypoints() {
    let gpu = common::gpu();
    let mut extractor = Extractor::new(FeatureOptions::default(), &gpu);
    for (w, h) in [(640, 480), (1, 1), (7, 5), (15, 300), (16, 16), (17, 33)] {
        let blank = Gray { width: w, height: h, pixels: vec![128.0; w * h] };
        let s = extractor.detect(&blank).unwrap();
        assert!(s.keypoints.is_empty(), "{w}x{h} blank: {} keypoints", s.keypoints.len());
        assert!(s.descriptors.is_empty());
    }
    // Noise at odd sizes (planes of odd widths and heights down the
    // pyramid), after a larger image (the plan is rebuilt per size).
    let mut rng = common::Rng::new(3);
    for (w, h) in [(301, 203), (33, 47), (301, 203)] {
        let noise = Gray { width: w, height: h, pixels: (0..w * h).map(|_| (rng.uniform() * 255.0) as f32).collect() };
        let s = extractor.detect(&noise).unwrap();
        let cpu = run(Backend::Cpu, &noise);
        eprintln!("noise {w}x{h}: gpu {} keypoints, cpu {}", s.keypoints.len(), cpu.keypoints.len());
        assert_inside(&s, w, h);
        let a = agreement(&cpu, &s);
        report("  gpu vs cpu", &a);
        assert!(a.found >= MIN_FOUND, "noise {w}x{h}: {:.2} % of kornia's keypoints found", 100.0 * a.found);
    }
    let wrong = Gray { width: 10, height: 10, pixels: vec![0.0; 99] };
    assert!(extractor.detect(&wrong).is_err());
    // Taller than the adapter's textures: an error naming the size and the
    // limit, and the extractor still serves the next image.
    // A row is four pixels a texel; an image under upsample_below is doubled first.
    // (By default such images are scaled down to max_image_side first: not here.)
    let mut unscaled = Extractor::new(FeatureOptions { max_image_side: 0, ..FeatureOptions::default() }, &gpu);
    let limit = gpu.limits.max_texture_dimension_2d as usize;
    for (w, h) in [(8, limit + 1), (4 * limit + 4, 640), (2 * limit + 2, 16)] {
        let large = Gray { width: w, height: h, pixels: vec![128.0; w * h] };
        let e = unscaled.detect(&large).expect_err("a plane past the adapter's texture side");
        assert!(e.to_string().contains(&format!("{w}x{h} image")) && e.to_string().contains(&format!("{limit} texels a side")), "{e}");
        assert!(extractor.detect(&large).unwrap().keypoints.is_empty(), "{w}x{h} blank, scaled down");
    }
    let noise = Gray { width: 64, height: 48, pixels: (0..64 * 48).map(|_| (rng.uniform() * 255.0) as f32).collect() };
    assert_inside(&unscaled.detect(&noise).unwrap(), 64, 48);
}

/// An image whose long side is over `max_image_side`: SIFT of its copy
/// scaled to that side, the keypoints in the image's own pixels (inside
/// it, pixel centres at integers on both sides), the descriptors as found.
#[test]
fn an_image_over_the_side_limit_is_described_at_it_in_its_own_pixels() {
    let gpu = common::gpu();
    let photo = Gray::from_rgb(&pairloc::nn::preprocess::load(&common::fixture("images/coffee.png")).unwrap());
    let (w, h) = (3 * photo.width, 3 * photo.height); // 1800x1200, over 1600
    // Each pixel three times each way: a photo at three times the resolution.
    let big = Gray { width: w, height: h, pixels: (0..w * h).map(|i| photo.pixels[(i / w / 3) * photo.width + (i % w) / 3]).collect() };
    let options = FeatureOptions::default();
    let small = pairloc::features::scaled_to_fit(&big, options.max_image_side).expect("over the limit");
    assert_eq!((small.width, small.height), (1600, 1067));
    let mut extractor = Extractor::new(options, &gpu);
    let (found, of_small) = (extractor.detect(&big).unwrap(), extractor.detect(&small).unwrap());
    assert_eq!((found.width, found.height), (w as u32, h as u32));
    assert_eq!(found.descriptors, of_small.descriptors);
    assert!(found.keypoints.len() > 500, "{} keypoints", found.keypoints.len());
    assert_inside(&found, w, h);
    let (rx, ry) = (w as f32 / 1600.0, h as f32 / 1067.0);
    for (k, s) in found.keypoints.iter().zip(&of_small.keypoints) {
        assert_eq!((k.x, k.y, k.angle, k.response, k.octave), ((s.x + 0.5) * rx - 0.5, (s.y + 0.5) * ry - 0.5, s.angle, s.response, s.octave));
        assert!((k.size / s.size - 0.5 * (rx + ry)).abs() < 1e-5);
    }
    // Off, the image is described at its own size: other keypoints.
    let native = Extractor::new(FeatureOptions { max_image_side: 0, ..options }, &gpu).detect(&big).unwrap();
    assert_ne!(native.keypoints.len(), 0);
    assert_ne!(native.descriptors, found.descriptors);
}

/// `pairloc features` writes what the library finds, in the documented
/// layout, and names a file it cannot read.
#[test]
fn features_command_writes_keypoints_and_descriptors() {
    let out = common::temp_dir("features-command");
    let photo = common::fixture("images/chelsea.png");
    let run = |args: &[&std::ffi::OsStr]| std::process::Command::new(env!("CARGO_BIN_EXE_pairloc")).arg("features").args(args).output().unwrap();
    let done = run(&[photo.as_os_str(), "--out".as_ref(), out.as_os_str(), "--sift".as_ref(), "gpu".as_ref()]);
    assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
    let (table, shape) = pairloc::data::npy::read_f32(&out.join("chelsea.png.keypoints.npy")).unwrap();
    let (descriptors, dshape) = pairloc::data::npy::read_f32(&out.join("chelsea.png.descriptors.npy")).unwrap();
    let expected = run_rgb(&photo);
    assert_eq!(shape, [expected.keypoints.len(), 6]);
    assert_eq!(dshape, [expected.keypoints.len(), DESCRIPTOR_LEN]);
    for (row, k) in table.chunks_exact(6).zip(&expected.keypoints) {
        assert_eq!(row, [k.x, k.y, k.size, k.angle, k.response, k.octave as f32]);
    }
    assert!(descriptors.iter().zip(&expected.descriptors).all(|(&a, &b)| a == b as f32));
    let missing = out.join("no-such-photo.png");
    let failed = run(&[missing.as_os_str(), "--out".as_ref(), out.as_os_str()]);
    assert!(!failed.status.success());
    assert!(String::from_utf8_lossy(&failed.stderr).contains("no-such-photo.png"), "{}", String::from_utf8_lossy(&failed.stderr));
    let _ = std::fs::remove_dir_all(&out);
}

/// `pairloc features --dir`: same-named images of two folders keep their
/// folders below the one they share (neither overwrites the other), and
/// an unreadable image stops the run, naming it, unless --skip-bad, which
/// names it and describes the rest.
#[test]
fn features_command_keeps_folders_and_skips_bad_images_on_request() {
    let root = common::temp_dir("features-folders");
    let (images, out) = (root.join("images"), root.join("out"));
    let (first, second) = (images.join("seq-01/frame.png"), images.join("seq-02/deeper/frame.png"));
    for (from, to) in [("images/chelsea.png", &first), ("images/coffee.png", &second)] {
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(common::fixture(from), to).unwrap();
    }
    let bad = images.join("seq-01/bad.png");
    std::fs::write(&bad, b"not an image").unwrap();
    let run = |extra: &[&str]| {
        let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_pairloc"));
        command.arg("features").arg("--dir").arg(&images).arg("--out").arg(&out).args(["--sift", "gpu"]).args(extra);
        command.output().unwrap()
    };
    let stopped = run(&[]);
    assert!(!stopped.status.success());
    assert!(String::from_utf8_lossy(&stopped.stderr).contains("bad.png"), "{}", String::from_utf8_lossy(&stopped.stderr));
    let _ = std::fs::remove_dir_all(&out);
    let done = run(&["--skip-bad"]);
    let said = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "{said}");
    assert!(said.contains("skipped") && said.contains("bad.png"), "{said}");
    for (image, stem) in [(&first, "seq-01/frame.png"), (&second, "seq-02/deeper/frame.png")] {
        let (table, shape) = pairloc::data::npy::read_f32(&out.join(format!("{stem}.keypoints.npy"))).unwrap();
        let expected = run_rgb(image);
        assert_eq!(shape, [expected.keypoints.len(), 6], "{stem}");
        assert_eq!(table[..6], [expected.keypoints[0].x, expected.keypoints[0].y, expected.keypoints[0].size, expected.keypoints[0].angle, expected.keypoints[0].response, expected.keypoints[0].octave as f32], "{stem}");
        let (descriptors, _) = pairloc::data::npy::read_f32(&out.join(format!("{stem}.descriptors.npy"))).unwrap();
        assert!(descriptors.iter().zip(&expected.descriptors).all(|(&a, &b)| a == b as f32), "{stem}");
    }
    assert!(!out.join("seq-01/bad.png.keypoints.npy").exists());
    let _ = std::fs::remove_dir_all(&root);
}

fn run_rgb(path: &std::path::Path) -> Sift {
    run(Backend::Gpu, &Gray::from_rgb(&pairloc::nn::preprocess::load(path).unwrap()))
}
