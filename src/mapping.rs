//! Building and extending maps: encode a dataset's images once and keep
//! their descriptors with their poses.

use crate::batch::{embed_files, OnBadImage};
use crate::data::map_file::{Map, MapEntry};
use crate::data::poses::PosedImage;
use crate::error::Result;
use crate::nn::resnet::Engine;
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
) -> Result<usize> {
    let known: HashSet<PathBuf> = map.entries.iter().map(|e| e.path.clone()).collect();
    let fresh: Vec<&PosedImage> = images.iter().filter(|i| !known.contains(&stored_path(&i.path, root))).collect();
    let paths: Vec<PathBuf> = fresh.iter().map(|i| i.path.clone()).collect();
    let (rows, kept) = embed_files(engine, &paths, map.preprocess, batch, on_bad)?;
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

/// Per scene: (name, images), in order of first appearance.
pub fn scene_counts(map: &Map) -> Vec<(String, usize)> {
    map.scenes().into_iter().map(|s| {
        let n = map.entries.iter().filter(|e| e.scene == s).count();
        (s, n)
    }).collect()
}
