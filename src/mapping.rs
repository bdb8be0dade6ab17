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
use crate::geometry::Pose;
use crate::gpu::Gpu;
use crate::nn::model::Model;
use crate::nn::preprocess::Preprocess;
use crate::nn::resnet::Engine;
use std::sync::Arc;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// A path as the map stores it: relative to `root` where it lies inside it.
pub fn stored_path(path: &Path, root: &Path) -> PathBuf {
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
    let known: HashMap<PathBuf, Pose> = map.entries.iter().map(|e| (e.path.clone(), e.pose)).collect();
    check_same_images(&known, images, root)?;
    let fresh: Vec<&PosedImage> = images.iter().filter(|i| !known.contains_key(&stored_path(&i.path, root))).collect();
    let paths: Vec<PathBuf> = fresh.iter().map(|i| i.path.clone()).collect();
    let (rows, kept) = embed_files(engine, &paths, map.preprocess, batch, on_bad, progress)?;
    let by_path: HashMap<&Path, &PosedImage> = fresh.iter().map(|i| (i.path.as_path(), *i)).collect();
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

/// That each of `images` whose stored path the map has (`known`, with the
/// map's poses) is the map's image: at its pose ([`Pose::is_stored_copy_of`]).
/// Another is another dataset's image under the same path (two datasets
/// of one layout: every 7-Scenes scene has a `seq-01/frame-000000.color.png`),
/// or the dataset's poses have changed since the map was made; adding
/// would skip it as mapped. An error naming it, before anything is encoded.
fn check_same_images(known: &HashMap<PathBuf, Pose>, images: &[PosedImage], root: &Path) -> Result<()> {
    for image in images {
        let stored = stored_path(&image.path, root);
        match known.get(&stored) {
            Some(mapped) if !mapped.is_stored_copy_of(&image.pose) => {
                return Err(Error::Invalid(format!(
                    "{}: the map's image {} is {}: this is another image under the same path (another dataset of the same layout), or the dataset's poses changed since the map was made. Map paths are relative to the dataset folder given: map both datasets from a folder above them (7-Scenes: its root, where paths begin with the scene), or build the map anew (`pairloc map build`) for new poses",
                    image.path.display(),
                    stored.display(),
                    mapped.apart_text(&image.pose, "this one")
                )));
            }
            _ => {}
        }
    }
    Ok(())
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

/// A new map of `images` (as [`build_map`]) and their local features (as
/// [`extract_features`] on that map), computed side by side: the encoder
/// on `gpu`, SIFT on [`Gpu::beside`] devices, each image decoded by both.
/// On a CPU adapter that fills each side's idle cores with the other's
/// work (measured: docs/performance.md). `features` is `Err` where one
/// image's features fail (no intrinsics, a camera that does not fit it);
/// the map is still whole. An image the encoder cannot read is the
/// encoder's to report or fail on; the features leave it out.
#[cfg(not(target_arch = "wasm32"))]
#[allow(clippy::too_many_arguments)]
pub fn build_map_beside_features(
    gpu: Arc<Gpu>,
    model: &Model,
    preprocess: Preprocess,
    images: &[PosedImage],
    root: &Path,
    batch: usize,
    on_bad: OnBadImage<'_>,
    camera: Option<Camera>,
    options: FeatureOptions,
    encoded: &mut dyn FnMut(usize, usize),
    extracted: &mut (dyn FnMut(usize, usize) + Send),
) -> Result<MapAndFeatures> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let sift_gpu = gpu.beside()?;
    // Set once the encoder fails: the features of images after it are not needed.
    let encoder_failed = AtomicBool::new(false);
    let todo: Vec<(&PosedImage, PathBuf)> = images.iter().map(|i| (i, stored_path(&i.path, root))).collect();
    let job = |extractor: &mut Extractor, (image, stored): &(&PosedImage, PathBuf)| -> Result<Option<FeatureRecord>> {
        if encoder_failed.load(Ordering::Relaxed) {
            return Ok(None);
        }
        match crate::nn::preprocess::load(&image.path) {
            // The map's entry takes the dataset's pose (add_images).
            Ok(rgb) => features_of(extractor, image, &rgb, stored, image.pose, camera).map(Some),
            Err(_) => Ok(None),
        }
    };
    let (map, features) = std::thread::scope(|scope| {
        let sift = scope.spawn(|| {
            crate::par::ordered_pool(&todo, crate::features::CONCURRENT_IMAGES, |w| Ok(Extractor::for_worker(options, &sift_gpu, w)), job, extracted)
        });
        let map = build_map(gpu.clone(), model, preprocess, images, root, batch, on_bad, encoded);
        if map.is_err() {
            encoder_failed.store(true, Ordering::Relaxed);
        }
        (map, sift.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)))
    });
    let map = map?;
    // Each side reads the files itself: one changed during the build may
    // be read by one and not the other, and the features stay the map's.
    let in_map: std::collections::HashSet<&Path> = map.entries.iter().map(|e| e.path.as_path()).collect();
    let features = features.map(|all| all.into_iter().flatten().filter(|r| in_map.contains(r.path.as_path())).collect());
    Ok(MapAndFeatures { map, features })
}

/// What [`build_map_beside_features`] made.
pub struct MapAndFeatures {
    pub map: Map,
    /// The map images' feature records, in the map's order of images.
    pub features: Result<Vec<FeatureRecord>>,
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
    // The records take the map's poses (the binding a feature file's
    // reader checks), which are the dataset's unless the dataset has moved
    // an image since it was mapped.
    let in_map: HashMap<&Path, &Pose> = map.entries.iter().map(|e| (e.path.as_path(), &e.pose)).collect();
    let todo: Vec<(&PosedImage, PathBuf, Pose)> = images
        .iter()
        .map(|i| (i, stored_path(&i.path, root)))
        .filter_map(|(i, stored)| {
            let pose = **in_map.get(stored.as_path())?;
            Some((i, stored, pose))
        })
        .filter(|(_, stored, _)| !have(stored))
        .collect();
    let job = |extractor: &mut Extractor, (image, stored, pose): &(&PosedImage, PathBuf, Pose)| {
        let rgb = crate::nn::preprocess::load(&image.path)?;
        features_of(extractor, image, &rgb, stored, *pose, camera)
    };
    crate::par::ordered_pool(&todo, crate::features::CONCURRENT_IMAGES, |w| Ok(Extractor::for_worker(options, gpu, w)), job, progress)
}

/// One image's record: SIFT on its grey image, keypoints undistorted, and
/// `pose`, the map's of the image. `camera` where given, else the dataset's.
fn features_of(extractor: &mut Extractor, image: &PosedImage, rgb: &crate::nn::preprocess::Rgb8, stored: &Path, pose: Pose, camera: Option<Camera>) -> Result<FeatureRecord> {
    let path = &image.path;
    let camera = camera.or(image.camera).ok_or_else(|| {
        Error::Invalid(format!(
            "{}: the dataset gives no camera intrinsics for it; pass --intrinsics fx,fy,cx,cy (or 7scenes), or --no-features",
            path.display()
        ))
    })?;
    let k = camera
        .for_image(rgb.width as u32, rgb.height as u32)
        .map_err(|reason| Error::Image { path: path.to_path_buf(), reason })?;
    let mut features = extractor.extract(&Gray::from_rgb(rgb)).map_err(|e| e.of_image(path))?;
    features.keypoints = camera.undistort_points(&k, &features.keypoints).iter().map(|p| [p[0] as f32, p[1] as f32]).collect();
    Ok(FeatureRecord { path: stored.to_path_buf(), camera: k, pose: Some(pose), features })
}

/// The dataset root that stored paths are relative to: the folder itself,
/// or the folder of a dataset file (COLMAP `images.txt`, a CSV).
pub fn dataset_root(dataset: &Path) -> PathBuf {
    if dataset.is_dir() { dataset.to_path_buf() } else { dataset.parent().map(Path::to_path_buf).unwrap_or_default() }
}

/// Writes `map` to `path` as a new map (atomically), replacing any map
/// there and the local features beside it: that feature file describes the
/// images of the map replaced, which may have had the same paths and other
/// pixels (every 7-Scenes-like capture has a `seq-01/frame-000000`), and a
/// localizer would take it up and verify against them. Returns the feature
/// file removed, if there was one, so that the caller can say so; the
/// new map's features, where it has any, are written after.
pub fn write_new_map(map: &Map, path: &Path) -> Result<Option<PathBuf>> {
    map.write(path)?;
    let features = feature_file::path_for_map(path);
    match std::fs::remove_file(&features) {
        Ok(()) => Ok(Some(features)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(Error::io(&features, e)),
    }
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
    if !has_intrinsics(camera, images) {
        return Ok(MapFeatures::NoIntrinsics);
    }
    let path = feature_file::path_for_map(map_path);
    let mut existing = if keep && path.is_file() { Some(FeatureFile::open(&path)?) } else { None };
    if let Some(file) = &mut existing {
        // Appending to another map's file would make it half theirs.
        file.check_made_for(map.entries.iter().map(|e| (e.path.as_path(), &e.pose)))?;
    }
    let have = |p: &Path| existing.as_ref().is_some_and(|f| f.contains(p));
    let fresh = extract_features(gpu, map, images, &dataset_root(dataset), camera, options, &have, progress)?;
    write_features(&path, existing.as_ref().map(|_| path.as_path()), &fresh)
}

/// Whether local features can be computed: `camera` is given or some
/// image has the dataset's intrinsics (an image without any is then an
/// error naming it).
pub fn has_intrinsics(camera: Option<Camera>, images: &[PosedImage]) -> bool {
    camera.is_some() || images.iter().any(|i| i.camera.is_some())
}

/// Writes `fresh` (after the records of `keep`, a feature file) to `path`
/// atomically.
pub fn write_features(path: &Path, keep: Option<&Path>, fresh: &[FeatureRecord]) -> Result<MapFeatures> {
    feature_file::write(path, keep, fresh)?;
    let keypoints = fresh.iter().map(|r| r.features.len()).sum();
    Ok(MapFeatures::Written { path: path.to_path_buf(), images: fresh.len(), keypoints })
}
