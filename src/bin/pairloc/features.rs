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
//!
//! `<image name>` is the image's path below the folder all the inputs
//! share: its bare name when they lie in one folder, with their subfolders
//! when they do not, so that same-named images of two folders (a dataset's
//! `seq-01/frame-000000.color.png` and `seq-02/...`) never overwrite each
//! other's files.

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
    /// Report unreadable images (and images SIFT cannot take) on stderr and
    /// go on with the others, instead of stopping at the first.
    #[arg(long)]
    pub skip_bad: bool,
    #[command(flatten)]
    pub device: DeviceArgs,
    #[command(flatten)]
    pub inputs: crate::inputs::ImageInputs,
}

pub fn run(args: &FeaturesArgs) -> Result<()> {
    let images = args.inputs.paths()?;
    let jobs = destinations(&args.out, &images);
    std::fs::create_dir_all(&args.out).map_err(|e| Error::io(&args.out, e))?;
    let gpu = args.device.open()?;
    let options = FeatureOptions { max_keypoints: args.max_keypoints, backend: args.sift.backend, ..FeatureOptions::default() };
    let on = if options.backend.resolve() == Backend::Gpu { gpu.info.name.as_str() } else { "the CPU (kornia-imgproc)" };
    eprintln!("SIFT on {on}");
    let bar = crate::localize::progress_bar(jobs.len());
    // Each image's files are written as it finishes. A failing image stops
    // the ones after it, as one after another would, unless --skip-bad asks
    // to go on past images that cannot be read or described (a write that
    // fails still stops the run).
    let describe = |extractor: &mut Extractor, path: &Path| extractor.detect(&Gray::from_rgb(&pairloc::nn::preprocess::load(path)?)).map_err(|e| e.of_image(path));
    let job = |extractor: &mut Extractor, (path, stem): &(PathBuf, PathBuf)| {
        let sift = match describe(extractor, path) {
            Ok(sift) => sift,
            Err(e @ (Error::Image { .. } | Error::Io { .. })) if args.skip_bad => {
                bar.suspend(|| eprintln!("skipped {}: {e}", path.display()));
                return Ok(false);
            }
            Err(e) => return Err(e),
        };
        let written = write(stem, &sift)?;
        bar.suspend(|| eprintln!("{}: {} keypoints -> {}", path.display(), sift.keypoints.len(), written.display()));
        Ok(true)
    };
    let done = pairloc::par::ordered_pool(&jobs, pairloc::features::CONCURRENT_IMAGES, |w| Ok(Extractor::for_worker(options, &gpu, w)), job, &mut |_, _| bar.inc(1))?;
    bar.finish_and_clear();
    let written = done.iter().filter(|&&w| w).count();
    eprintln!("wrote the features of {written} images to {}, skipped {}", args.out.display(), done.len() - written);
    Ok(())
}

/// Each image with the path its files are named after: `out` joined with
/// the image's path below the folder the inputs share (see the module's
/// comment). Paths are resolved first (symbolic links, `..`), so one image
/// given twice is described once; a path that does not resolve (a missing
/// file, whose run fails naming it) keeps its own name and takes no part
/// in choosing the shared folder.
fn destinations(out: &Path, images: &[PathBuf]) -> Vec<(PathBuf, PathBuf)> {
    let resolved: Vec<Option<PathBuf>> = images.iter().map(|p| std::fs::canonicalize(p).ok()).collect();
    let shared = resolved.iter().flatten().filter_map(|p| p.parent()).fold(None, |shared: Option<PathBuf>, folder| {
        Some(match shared {
            None => folder.to_path_buf(),
            Some(s) => s.components().zip(folder.components()).take_while(|(a, b)| a == b).map(|(a, _)| a).collect(),
        })
    });
    let mut seen = std::collections::HashSet::new();
    images
        .iter()
        .zip(&resolved)
        .filter(|(_, r)| r.as_ref().is_none_or(|r| seen.insert(r.clone())))
        .map(|(image, r)| {
            let below = match (r, &shared) {
                (Some(r), Some(shared)) if r.starts_with(shared) => r.strip_prefix(shared).map(Path::to_path_buf).unwrap_or_default(),
                _ => image.file_name().map(PathBuf::from).unwrap_or_else(|| image.clone()),
            };
            (image.clone(), out.join(below))
        })
        .collect()
}

/// Writes one image's two files, `stem` with `.keypoints.npy` and
/// `.descriptors.npy` appended (its folder made where missing); returns the
/// keypoints file.
fn write(stem: &Path, sift: &Sift) -> Result<PathBuf> {
    let named = |suffix: &str| {
        let mut name = stem.as_os_str().to_os_string();
        name.push(suffix);
        PathBuf::from(name)
    };
    if let Some(folder) = stem.parent() {
        std::fs::create_dir_all(folder).map_err(|e| Error::io(folder, e))?;
    }
    let table: Vec<f32> = sift.keypoints.iter().flat_map(|k| [k.x, k.y, k.size, k.angle, k.response, k.octave as f32]).collect();
    let keypoints = named(".keypoints.npy");
    npy::write_f32(&keypoints, &table, &[sift.keypoints.len(), 6])?;
    npy::write_u8(&named(".descriptors.npy"), &sift.descriptors, &[sift.keypoints.len(), DESCRIPTOR_LEN])?;
    Ok(keypoints)
}
