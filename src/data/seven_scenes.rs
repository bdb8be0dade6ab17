//! Microsoft 7-Scenes layout: `<scene>/TrainSplit.txt`, `TestSplit.txt`
//! (lines `sequence1`, ... meaning `seq-01`, ...), and
//! `<scene>/seq-XX/frame-XXXXXX.color.png` with `frame-XXXXXX.pose.txt`, a
//! 4x4 camera-to-world matrix. A root holding several scene folders is one
//! dataset with scene labels (the folder names); a scene folder alone is a
//! dataset of one scene.

use super::poses::{from_matrix, read_text, to_matrix, PosedImage};
use crate::geometry::camera::{read_intrinsics_txt, Camera};
use crate::error::{Error, Result};
use crate::geometry::Pose;
use nalgebra::Matrix4;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    Train,
    Test,
}

impl Split {
    pub fn file_name(&self) -> &'static str {
        match self {
            Split::Train => "TrainSplit.txt",
            Split::Test => "TestSplit.txt",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "train" => Some(Split::Train),
            "test" => Some(Split::Test),
            _ => None,
        }
    }
}

/// Scene folders under `root`: `root` itself if it has split files, else
/// its subfolders that do, sorted by name.
pub fn scenes(root: &Path) -> Result<Vec<PathBuf>> {
    let has_splits = |p: &Path| p.join(Split::Train.file_name()).is_file() || p.join(Split::Test.file_name()).is_file();
    if has_splits(root) {
        return Ok(vec![root.to_path_buf()]);
    }
    let entries = std::fs::read_dir(root).map_err(|e| Error::io(root, e))?;
    let mut found: Vec<PathBuf> = entries.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.is_dir() && has_splits(p)).collect();
    found.sort();
    if found.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no 7-Scenes scene here (a folder with TrainSplit.txt / TestSplit.txt, or folders of them)",
            root.display()
        )));
    }
    Ok(found)
}

/// Sequence numbers listed in a split file (`sequence1` -> 1).
pub fn read_split(path: &Path) -> Result<Vec<u32>> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let digits: String = line.chars().rev().take_while(|c| c.is_ascii_digit()).collect::<Vec<_>>().into_iter().rev().collect();
        let n = digits.parse::<u32>().map_err(|_| Error::parse(path, i + 1, format!("{line:?} is not `sequenceN`")))?;
        out.push(n);
    }
    Ok(out)
}

pub fn read_pose(path: &Path) -> Result<Pose> {
    let text = read_text(path)?;
    let values: Vec<f64> = text
        .split_whitespace()
        .map(|f| f.parse::<f64>().map_err(|_| Error::parse(path, 1, format!("{f:?} is not a number"))))
        .collect::<Result<_>>()?;
    if values.len() != 16 {
        return Err(Error::parse(path, 1, format!("{} numbers, a 4x4 pose needs 16", values.len())));
    }
    if values.iter().any(|v| !v.is_finite()) {
        return Err(Error::parse(path, 1, "the pose holds a non-finite value"));
    }
    from_matrix(&Matrix4::from_row_slice(&values), path, 1)
}

pub fn write_pose(path: &Path, pose: &Pose) -> Result<()> {
    let m = to_matrix(pose);
    let text: String = (0..4).map(|r| format!("{} {} {} {}\n", m[(r, 0)], m[(r, 1)], m[(r, 2)], m[(r, 3)])).collect();
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// Every posed colour image of a split, scene by scene, sequence by
/// sequence, frame by frame. A frame without its pose file is an error
/// naming it.
pub fn read(root: &Path, split: Split) -> Result<Vec<PosedImage>> {
    let mut out = Vec::new();
    let root_camera = read_camera(root)?;
    for scene_dir in scenes(root)? {
        let scene = scene_dir.file_name().map_or_else(|| "scene".to_string(), |n| n.to_string_lossy().into_owned());
        let camera = read_camera(&scene_dir)?.or(root_camera);
        let split_file = scene_dir.join(split.file_name());
        if !split_file.is_file() {
            continue;
        }
        for seq in read_split(&split_file)? {
            let seq_dir = scene_dir.join(format!("seq-{seq:02}"));
            let entries = std::fs::read_dir(&seq_dir).map_err(|e| Error::io(&seq_dir, e))?;
            let mut frames: Vec<PathBuf> = entries
                .filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().ends_with(".color.png")))
                .collect();
            frames.sort();
            for color in frames {
                let name = color.file_name().map(|n| n.to_string_lossy().replace(".color.png", ".pose.txt")).unwrap_or_default();
                let pose_path = color.with_file_name(name);
                if !pose_path.is_file() {
                    return Err(Error::Invalid(format!("{}: pose file {} is missing", color.display(), pose_path.display())));
                }
                out.push(PosedImage { path: color, pose: read_pose(&pose_path)?, scene: scene.clone(), camera });
            }
        }
    }
    Ok(out)
}

/// `intrinsics.txt` of a scene folder or the dataset root, where there is one
/// (the original 7-Scenes has none: pass `--intrinsics 7scenes`).
fn read_camera(dir: &Path) -> Result<Option<Camera>> {
    let path = dir.join("intrinsics.txt");
    if path.is_file() {
        read_intrinsics_txt(&path).map(Some)
    } else {
        Ok(None)
    }
}
