//! Building and extending maps: encode a dataset's images once and keep
//! their descriptors with their poses, and their local features (for the
//! geometric relative poses) with their cameras.

use crate::batch::{embed_files, OnBadImage};
use crate::data::map_file::{Map, MapEntry};
use crate::data::poses::PosedImage;
use crate::data::feature_file::{self, FeatureFile, FeatureRecord};
use crate::error::{Error, Result};
use crate::features::{Extractor, FeatureOptions, Gray};
use crate::geometry::camera::Camera;
use crate::gpu::Gpu;
use crate::nn::model::Model;
use crate::nn::preprocess::Preprocess;
use crate::nn::resnet::Engine;
use std::sync::Arc;
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// A path as the map stores it: relative to `root` where it lies inside it.
fn stored_path(path: &Path, root: &Path) -> PathBuf {
    path.strip_prefix(root).map(Path::to_path_buf).unwrap_or_else(|_| path.to_path_buf())
}

/// Appends the images that are not in the map yet (by stored path); returns
/// how many were added. `root` is the folder stored paths are relative to.
pub fn add_images(
    map: &mut Map,
    engine: &mut Engine,
    images: &[PosedImage],
    root: &Path,
    batch: usize,
    on_bad: OnBadImage<'_>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<usize> {
    let known: HashSet<PathBuf> = map.entries.iter().map(|e| e.path.clone()).collect();
    let fresh: Vec<&PosedImage> = images.iter().filter(|i| !known.contains(&stored_path(&i.path, root))).collect();
    let paths: Vec<PathBuf> = fresh.iter().map(|i| i.path.clone()).collect();
    let (rows, kept) = embed_files(engine, &paths, map.preprocess, batch, on_bad, progress)?;
    let by_path: std::collections::HashMap<&Path, &PosedImage> = fresh.iter().map(|i| (i.path.as_path(), *i)).collect();
    let d = engine.descriptor_len();
    for (row, path) in rows.chunks(d).zip(&kept) {
        let image = by_path[path.as_path()];
        map.entries.push(MapEntry {
            path: stored_path(path, root),
            scene: image.scene.clone(),
            pose: image.pose,
            descriptor: row.to_vec(),
        });
    }
    Ok(kept.len())
}

/// A new map of `images` encoded by `model` (the one path `pairloc map
/// build` and `pairloc demo` share): stored paths relative to `root`.
/// `progress(encoded, all)` after each batch.
pub fn build_map(
    gpu: Arc<Gpu>,
    model: &Model,
    preprocess: Preprocess,
    images: &[PosedImage],
    root: &Path,
    batch: usize,
    on_bad: OnBadImage<'_>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Map> {
    let mut map = Map::new(model.backbone.descriptor_len(), &model.fingerprint, preprocess);
    let mut engine = Engine::new(gpu, &model.backbone)?;
    add_images(&mut map, &mut engine, images, root, batch, on_bad, progress)?;
    Ok(map)
}

/// Per scene: (name, images), in order of first appearance.
pub fn scene_counts(map: &Map) -> Vec<(String, usize)> {
    map.scenes().into_iter().map(|s| {
        let n = map.entries.iter().filter(|e| e.scene == s).count();
        (s, n)
    }).collect()
}

/// Local features of the dataset images that are in `map` but not in
/// `have` (stored paths), each with its camera: `camera` where given (it
/// overrides the dataset's), else the dataset's. `progress(done, all)`.
pub fn extract_features(
    gpu: &Arc<Gpu>,
    map: &Map,
    images: &[PosedImage],
    root: &Path,
    camera: Option<Camera>,
    options: FeatureOptions,
    have: &dyn Fn(&Path) -> bool,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<FeatureRecord>> {
    let in_map: HashSet<&Path> = map.entries.iter().map(|e| e.path.as_path()).collect();
    let todo: Vec<(&PosedImage, PathBuf)> = images
        .iter()
        .map(|i| (i, stored_path(&i.path, root)))
        .filter(|(_, stored)| in_map.contains(stored.as_path()) && !have(stored))
        .collect();
    let job = |extractor: &mut Extractor, (image, stored): &(&PosedImage, PathBuf)| {
        let camera = camera.or(image.camera).ok_or_else(|| {
            Error::Invalid(format!(
                "{}: the dataset gives no camera intrinsics for it; pass --intrinsics fx,fy,cx,cy (or 7scenes), or --no-features",
                image.path.display()
            ))
        })?;
        features_of(extractor, &image.path, stored, &camera)
    };
    crate::par::ordered_pool(&todo, crate::features::CONCURRENT_IMAGES, |w| Ok(Extractor::for_worker(options, gpu, w)), job, progress)
}

/// One image's record: SIFT on its grey image, keypoints undistorted.
fn features_of(extractor: &mut Extractor, path: &Path, stored: &Path, camera: &Camera) -> Result<FeatureRecord> {
    let rgb = crate::nn::preprocess::load(path)?;
    let k = camera
        .for_image(rgb.width as u32, rgb.height as u32)
        .map_err(|reason| Error::Image { path: path.to_path_buf(), reason })?;
    let mut features = extractor.extract(&Gray::from_rgb(&rgb))?;
    features.keypoints = camera.undistort_points(&k, &features.keypoints).iter().map(|p| [p[0] as f32, p[1] as f32]).collect();
    Ok(FeatureRecord { path: stored.to_path_buf(), camera: k, features })
}

/// The dataset root that stored paths are relative to: the folder itself,
/// or the folder of a dataset file (COLMAP `images.txt`, a CSV).
pub fn dataset_root(dataset: &Path) -> PathBuf {
    if dataset.is_dir() { dataset.to_path_buf() } else { dataset.parent().map(Path::to_path_buf).unwrap_or_default() }
}

/// What [`add_map_features`] did.
#[derive(Clone, Debug, PartialEq)]
pub enum MapFeatures {
    /// Neither `camera` nor the dataset gives intrinsics: no feature file
    /// (the map serves learned relative poses only).
    NoIntrinsics,
    /// The feature file (`path`) now holds these images' features too.
    Written { path: PathBuf, images: usize, keypoints: usize },
}

/// Computes the local features the map's feature file (beside `map_path`)
/// lacks and rewrites it atomically; with `keep`, its records are kept,
/// else it is made anew. What `pairloc map build` and `map add` run.
#[allow(clippy::too_many_arguments)]
pub fn add_map_features(
    gpu: &Arc<Gpu>,
    map: &Map,
    map_path: &Path,
    images: &[PosedImage],
    dataset: &Path,
    camera: Option<Camera>,
    options: FeatureOptions,
    keep: bool,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<MapFeatures> {
    if camera.is_none() && images.iter().all(|i| i.camera.is_none()) {
        return Ok(MapFeatures::NoIntrinsics);
    }
    let path = feature_file::path_for_map(map_path);
    let existing = if keep && path.is_file() { Some(FeatureFile::open(&path)?) } else { None };
    let have = |p: &Path| existing.as_ref().is_some_and(|f| f.contains(p));
    let fresh = extract_features(gpu, map, images, &dataset_root(dataset), camera, options, &have, progress)?;
    feature_file::write(&path, existing.as_ref().map(|_| path.as_path()), &fresh)?;
    let keypoints = fresh.iter().map(|r| r.features.len()).sum();
    Ok(MapFeatures::Written { path, images: fresh.len(), keypoints })
}
