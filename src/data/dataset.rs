//! One entry point for every posed-image format, with detection by layout.

use super::poses::PosedImage;
use super::seven_scenes::Split;
use super::{cambridge, colmap, csv, seven_scenes};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    SevenScenes,
    Cambridge,
    Colmap,
    Csv,
}

impl Format {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "7scenes" | "seven-scenes" => Some(Format::SevenScenes),
            "cambridge" => Some(Format::Cambridge),
            "colmap" => Some(Format::Colmap),
            "csv" => Some(Format::Csv),
            _ => None,
        }
    }

    /// A folder of scenes is 7-Scenes, `*.csv` is CSV, `images.txt` is
    /// COLMAP, `dataset_*.txt` (or a folder holding them) is Cambridge.
    pub fn detect(path: &Path) -> Option<Self> {
        let name = path.file_name().map(|n| n.to_string_lossy().to_lowercase()).unwrap_or_default();
        if path.is_dir() {
            if path.join("dataset_train.txt").is_file() || path.join("dataset_test.txt").is_file() {
                return Some(Format::Cambridge);
            }
            return seven_scenes::scenes(path).ok().map(|_| Format::SevenScenes);
        }
        if name.ends_with(".csv") {
            Some(Format::Csv)
        } else if name == "images.txt" {
            Some(Format::Colmap)
        } else if name.starts_with("dataset_") && name.ends_with(".txt") {
            Some(Format::Cambridge)
        } else {
            None
        }
    }
}

/// The posed images of a dataset split. `split` selects 7-Scenes split
/// files and Cambridge's `dataset_{train,test}.txt` in a folder; single-file
/// formats (CSV, COLMAP, one Cambridge file) are read whole. COLMAP image
/// names are joined to `image_dir` (default: the file's folder).
pub fn load(path: &Path, split: Split, format: Option<Format>, image_dir: Option<&Path>) -> Result<Vec<PosedImage>> {
    let format = format
        .or_else(|| Format::detect(path))
        .ok_or_else(|| Error::Invalid(format!("{}: cannot tell the dataset format; pass --format", path.display())))?;
    let parent = path.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
    let scene = |p: &Path| p.file_stem().map_or_else(|| "scene".to_string(), |s| s.to_string_lossy().into_owned());
    match format {
        Format::SevenScenes => seven_scenes::read(path, split),
        Format::Cambridge if path.is_dir() => {
            let name = match split {
                Split::Train => "dataset_train.txt",
                Split::Test => "dataset_test.txt",
            };
            cambridge::read(&path.join(name))
        }
        Format::Cambridge => cambridge::read(path),
        Format::Colmap => colmap::read(path, image_dir.unwrap_or(&parent), &scene(&parent)),
        Format::Csv => csv::read(path, &scene(path)),
    }
}
