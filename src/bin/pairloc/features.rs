//! `pairloc features`: SIFT keypoints and descriptors of images, as .npy
//! files anyone can read (the layout of tests/fixtures/sift/, which
//! weights-tools/sift_reference.py writes with OpenCV):
//!
//! - `<image name>.keypoints.npy`: N x 6 float32, one row per keypoint:
//!   x, y (pixels, x right, y down, pixel centres at integers), size
//!   (diameter, pixels), angle (degrees in [0, 360), OpenCV's), response,
//!   octave (OpenCV's packing, as a float);
//! - `<image name>.descriptors.npy`: N x 128 uint8, RootSIFT quantised
//!   (`round(255 sqrt(d / |d|_1))`, so unit L2 norm at 1/255 a step).

use crate::DeviceArgs;
use clap::Args;
use pairloc::data::npy;
use pairloc::features::{Backend, Extractor, FeatureOptions, Gray, Sift, DESCRIPTOR_LEN};
use pairloc::{Error, Result};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct FeaturesArgs {
    /// Folder the .npy files go to (made if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// SIFT keypoints kept per image, strongest first (0: all).
    #[arg(long, default_value_t = FeatureOptions::default().max_keypoints)]
    pub max_keypoints: usize,
    #[command(flatten)]
    pub sift: crate::SiftArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
    /// Images (PNG, JPEG).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
}

pub fn run(args: &FeaturesArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out).map_err(|e| Error::io(&args.out, e))?;
    let gpu = args.device.open()?;
    let options = FeatureOptions { max_keypoints: args.max_keypoints, backend: args.sift.backend, ..FeatureOptions::default() };
    let on = if options.backend.resolve() == Backend::Gpu { gpu.info.name.as_str() } else { "the CPU (kornia-imgproc)" };
    eprintln!("SIFT on {on}");
    let bar = crate::localize::progress_bar(args.images.len());
    // Each image's files are written as it finishes; a failing image stops
    // the ones after it, as one after another would.
    let job = |extractor: &mut Extractor, path: &PathBuf| {
        let sift = extractor.detect(&Gray::from_rgb(&pairloc::nn::preprocess::load(path)?)).map_err(|e| e.of_image(path))?;
        let written = write(&args.out, path, &sift)?;
        bar.suspend(|| eprintln!("{}: {} keypoints -> {}", path.display(), sift.keypoints.len(), written.display()));
        Ok(())
    };
    pairloc::par::ordered_pool(&args.images, pairloc::features::CONCURRENT_IMAGES, |w| Ok(Extractor::for_worker(options, &gpu, w)), job, &mut |_, _| bar.inc(1))?;
    bar.finish_and_clear();
    Ok(())
}

/// Writes one image's two files; returns the keypoints file.
fn write(out: &Path, image: &Path, sift: &Sift) -> Result<PathBuf> {
    let name = image.file_name().ok_or_else(|| Error::Invalid(format!("{}: not a file name", image.display())))?.to_string_lossy();
    let table: Vec<f32> = sift.keypoints.iter().flat_map(|k| [k.x, k.y, k.size, k.angle, k.response, k.octave as f32]).collect();
    let keypoints = out.join(format!("{name}.keypoints.npy"));
    npy::write_f32(&keypoints, &table, &[sift.keypoints.len(), 6])?;
    npy::write_u8(&out.join(format!("{name}.descriptors.npy")), &sift.descriptors, &[sift.keypoints.len(), DESCRIPTOR_LEN])?;
    Ok(keypoints)
}
