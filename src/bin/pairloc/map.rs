//! `pairloc map build | add | info`.

use crate::DeviceArgs;
use clap::{Args, Subcommand};
use pairloc::batch::OnBadImage;
use pairloc::data::dataset;
use pairloc::data::feature_file::{self, FeatureFile, BYTES_PER_KEYPOINT};
use pairloc::data::map_file::Map;
use pairloc::data::poses::PosedImage;
use pairloc::features::FeatureOptions;
use pairloc::gpu::Gpu;
use pairloc::geometry::camera::Camera;
use pairloc::mapping::{add_images, add_map_features, build_map, build_map_beside_features, dataset_root, has_intrinsics, scene_counts, write_features, write_new_map, MapAndFeatures, MapFeatures};
use pairloc::nn::preprocess::Preprocess;
use pairloc::nn::model::Model;
use pairloc::nn::resnet::Engine;
use pairloc::{Error, Result};
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Subcommand)]
pub enum MapCommand {
    /// Encode a dataset split into a new map file.
    Build(BuildArgs),
    /// Append a dataset's images that are not in the map yet (the others are not re-encoded).
    Add(AddArgs),
    /// Print counts per scene, the weights' fingerprint and the size.
    Info {
        /// The map file.
        #[arg(long)]
        map: PathBuf,
    },
}

#[derive(Args)]
pub struct DatasetArgs {
    /// Weights (safetensors) or `synthetic:resnet34[:SEED]`.
    #[arg(long)]
    pub weights: String,
    /// A 7-Scenes root or scene folder, a Cambridge folder or dataset_*.txt,
    /// a COLMAP images.txt, or a CSV of posed images.
    #[arg(long)]
    pub dataset: PathBuf,
    /// `train` or `test` (7-Scenes split files; Cambridge dataset_{train,test}.txt).
    #[arg(long, default_value = "train")]
    pub split: String,
    /// 7scenes, cambridge, colmap or csv (default: detected from the layout).
    #[arg(long)]
    pub format: Option<String>,
    /// Folder of a COLMAP model's images (default: beside images.txt).
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// Report unreadable images and leave them out instead of failing.
    #[arg(long)]
    pub skip_bad: bool,
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    #[command(flatten)]
    pub device: DeviceArgs,
}

/// Local features for geometric relative poses, kept in `<map>.features`.
#[derive(Args)]
pub struct FeatureArgs {
    /// Do not compute local features (the map then serves learned relative
    /// poses only). Without intrinsics from the dataset or --intrinsics,
    /// features are left out with a message.
    #[arg(long)]
    pub no_features: bool,
    /// The map images' camera: fx,fy,cx,cy (in the images' pixels),
    /// fx,fy,cx,cy,width,height, the preset 7scenes (f 525, c (320, 240) at
    /// 640x480), or an intrinsics.txt; overrides the dataset's
    /// (intrinsics.txt, COLMAP cameras.txt, CSV fx,fy,cx,cy columns).
    #[arg(long)]
    pub intrinsics: Option<String>,
    /// SIFT keypoints kept per image, strongest first (0: all).
    #[arg(long, default_value_t = FeatureOptions::default().max_keypoints)]
    pub max_keypoints: usize,
    #[command(flatten)]
    pub sift: crate::SiftArgs,
}

#[derive(Args)]
pub struct BuildArgs {
    #[command(flatten)]
    pub data: DatasetArgs,
    #[command(flatten)]
    pub features: FeatureArgs,
    /// The map file to write (atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// Short side after resizing (default: the model's, from its metadata, else 256).
    #[arg(long)]
    pub resize: Option<usize>,
    /// Centre crop (default: the model's, else 224).
    #[arg(long)]
    pub crop: Option<usize>,
}

#[derive(Args)]
pub struct AddArgs {
    #[command(flatten)]
    pub data: DatasetArgs,
    /// Features are computed for every map image of the dataset that has
    /// none yet, so `map add` also gives an older map its features.
    #[command(flatten)]
    pub features: FeatureArgs,
    /// The map file to extend (rewritten atomically).
    #[arg(long)]
    pub map: PathBuf,
}

pub fn run(cmd: &MapCommand) -> Result<()> {
    match cmd {
        MapCommand::Build(a) => {
            let camera = a.features.camera()?;
            let images = a.data.images()?;
            let model = Model::load(&a.data.weights)?;
            let prep = model.preprocess_or(a.resize, a.crop);
            let mut report = |path: &Path, e: &Error| eprintln!("skipped {}: {e}", path.display());
            let on_bad = if a.data.skip_bad { OnBadImage::Skip(&mut report) } else { OnBadImage::Fail };
            let gpu = a.data.device.open()?;
            let root = dataset_root(&a.data.dataset);
            if a.features.no_features || !has_intrinsics(camera, &images) {
                eprintln!("encoding {} images...", images.len());
                let map = map_with_bar(gpu, &model, prep, &images, &root, a.data.batch, on_bad)?;
                let stale = write_new_map(&map, &a.out)?;
                eprintln!("wrote {} ({} images)", a.out.display(), map.entries.len());
                report_stale_features(stale.as_deref());
                if !a.features.no_features {
                    report_features(MapFeatures::NoIntrinsics, &a.data.dataset, &a.out);
                }
                return Ok(());
            }
            eprintln!("encoding {} images and their local features...", images.len());
            let built = map_and_features_with_bars(gpu, &model, prep, &images, &root, a.data.batch, on_bad, camera, a.features.options())?;
            let stale = write_new_map(&built.map, &a.out)?;
            eprintln!("wrote {} ({} images)", a.out.display(), built.map.entries.len());
            let records = built.features.inspect_err(|_| report_stale_features(stale.as_deref()))?;
            let done = write_features(&feature_file::path_for_map(&a.out), None, &records)?;
            report_features(done, &a.data.dataset, &a.out);
            Ok(())
        }
        MapCommand::Add(a) => {
            let mut map = Map::read(&a.map)?;
            let camera = a.features.camera()?;
            let images = a.data.images()?;
            let gpu = a.data.device.open()?;
            let added = add_to(gpu.clone(), &mut map, &a.map, &a.data, &images)?;
            map.write(&a.map)?;
            eprintln!("added {added} images to {} ({} in all)", a.map.display(), map.entries.len());
            if !a.features.no_features {
                add_features(&gpu, &map, &a.map, &images, &a.data.dataset, camera, &a.features, true)?;
            }
            Ok(())
        }
        MapCommand::Info { map } => info(map),
    }
}

/// [`build_map`] with a progress bar: `map build`'s pass without
/// features, and the demo's where its features are cached.
pub fn map_with_bar(gpu: Arc<Gpu>, model: &Model, prep: Preprocess, images: &[PosedImage], root: &Path, batch: usize, on_bad: OnBadImage<'_>) -> Result<Map> {
    let bar = crate::localize::progress_bar(images.len());
    let map = build_map(gpu, model, prep, images, root, batch, on_bad, &mut |done, _| bar.set_position(done as u64));
    bar.finish_and_clear();
    map
}

/// [`build_map_beside_features`] with a progress bar for each side
/// (`encoding`, `features`): `map build`'s pass, and the demo's and the
/// bench's where they map.
#[allow(clippy::too_many_arguments)]
pub fn map_and_features_with_bars(
    gpu: Arc<Gpu>,
    model: &Model,
    prep: Preprocess,
    images: &[PosedImage],
    root: &Path,
    batch: usize,
    on_bad: OnBadImage<'_>,
    camera: Option<Camera>,
    options: FeatureOptions,
) -> Result<MapAndFeatures> {
    let bars = indicatif::MultiProgress::new();
    let encode_bar = bars.add(crate::localize::labelled_progress_bar(images.len(), "encoding"));
    let sift_bar = bars.add(crate::localize::labelled_progress_bar(images.len(), "features"));
    let mut extracted = crate::localize::follow(&sift_bar);
    let built = build_map_beside_features(gpu, model, prep, images, root, batch, on_bad, camera, options, &mut |done, _| encode_bar.set_position(done as u64), &mut extracted);
    encode_bar.finish_and_clear();
    sift_bar.finish_and_clear();
    built
}

impl FeatureArgs {
    fn camera(&self) -> Result<Option<Camera>> {
        self.intrinsics.as_deref().map(Camera::parse_arg).transpose()
    }

    fn options(&self) -> FeatureOptions {
        FeatureOptions { max_keypoints: self.max_keypoints, backend: self.sift.backend, ..FeatureOptions::default() }
    }
}

/// Computes the features the map's feature file lacks and rewrites it
/// (atomically; with `keep`, its records are kept).
#[allow(clippy::too_many_arguments)]
fn add_features(gpu: &Arc<Gpu>, map: &Map, map_path: &Path, images: &[PosedImage], dataset: &Path, camera: Option<Camera>, args: &FeatureArgs, keep: bool) -> Result<()> {
    let bar = crate::localize::progress_bar(0);
    let mut progress = crate::localize::follow(&bar);
    let done = add_map_features(gpu, map, map_path, images, dataset, camera, args.options(), keep, &mut progress)?;
    bar.finish_and_clear();
    report_features(done, dataset, map_path);
    Ok(())
}

/// Says that the features of the map a build replaced are gone (where
/// the build writes none in their place).
fn report_stale_features(removed: Option<&Path>) {
    if let Some(path) = removed {
        eprintln!("removed {}: the local features of the map this one replaces", path.display());
    }
}

/// What became of the map's local features, in a line.
fn report_features(done: MapFeatures, dataset: &Path, map_path: &Path) {
    match done {
        MapFeatures::NoIntrinsics => eprintln!(
            "no local features: {} gives no camera intrinsics, so {} serves learned relative poses only; \
             pass --intrinsics fx,fy,cx,cy (or 7scenes for the original 7-Scenes) to add them",
            dataset.display(),
            map_path.display()
        ),
        MapFeatures::Written { path, images, keypoints } => {
            eprintln!("wrote features of {images} images to {} ({:.0} keypoints per image)", path.display(), keypoints as f64 / images.max(1) as f64)
        }
    }
}

impl DatasetArgs {
    fn images(&self) -> Result<Vec<PosedImage>> {
        let (split, format) = (crate::parse_split(&self.split)?, crate::parse_format(self.format.as_deref())?);
        dataset::load(&self.dataset, split, format, self.images.as_deref())
    }
}

/// Encodes the images that `map` (read from `path`) lacks; the weights must
/// be the map's.
fn add_to(gpu: Arc<Gpu>, map: &mut Map, path: &Path, a: &DatasetArgs, images: &[PosedImage]) -> Result<usize> {
    let model = Model::load(&a.weights)?;
    map.check_weights(&model.fingerprint, path)?;
    let mut engine = Engine::new(gpu, &model.backbone)?;
    let mut report = |path: &Path, e: &Error| eprintln!("skipped {}: {e}", path.display());
    let on_bad = if a.skip_bad { OnBadImage::Skip(&mut report) } else { OnBadImage::Fail };
    let bar = crate::localize::progress_bar(images.len());
    let added = add_images(map, &mut engine, images, &dataset_root(&a.dataset), a.batch, on_bad, &mut crate::localize::follow(&bar));
    bar.finish_and_clear();
    added
}

fn info(path: &Path) -> Result<()> {
    let map = Map::read(path)?;
    let size = std::fs::metadata(path).map_err(|e| Error::io(path, e))?.len();
    println!("map:            {}", path.display());
    println!("images:         {}", map.entries.len());
    println!("descriptor:     {} floats", map.descriptor_len);
    println!("weights:        {}", map.weights_fingerprint);
    println!("preprocessing:  resize {}, crop {}", map.preprocess.resize, map.preprocess.crop);
    println!("size:           {:.2} MiB", size as f64 / (1 << 20) as f64);
    let features_path = feature_file::path_for_map(path);
    if features_path.is_file() {
        let file = FeatureFile::open(&features_path)?;
        let bytes = std::fs::metadata(&features_path).map_err(|e| Error::io(&features_path, e))?.len();
        let per_image = bytes as f64 / file.images().max(1) as f64;
        println!("features:       {} of {} images, {:.0} keypoints and {:.1} KiB per image ({} bytes a keypoint), {}", file.images(), map.entries.len(), file.keypoints() as f64 / file.images().max(1) as f64, per_image / 1024.0, BYTES_PER_KEYPOINT, features_path.display());
    } else {
        println!("features:       none (learned relative poses only; `pairloc map add --map {} --dataset ...` adds them)", path.display());
    }
    for (scene, n) in scene_counts(&map) {
        println!("scene {scene}: {n} images");
    }
    Ok(())
}
