//! Cambridge Landmarks: `dataset_train.txt` / `dataset_test.txt`, three
//! header lines, then `seqN/frameXXXXX.png X Y Z W P Q R`: XYZ the camera
//! centre, WPQR the world-to-camera rotation quaternion (scalar first).

use super::poses::{floats, quat_text, quaternion, read_text, vec_text, PosedImage};
use crate::error::{Error, Result};
use crate::geometry::{Pose, Vec3};
use std::path::Path;

const HEADER_LINES: usize = 3;

/// Reads a split file; image paths are relative to the file's folder, the
/// scene label is that folder's name.
pub fn read(path: &Path) -> Result<Vec<PosedImage>> {
    let text = read_text(path)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let scene = dir.file_name().map_or_else(|| "scene".into(), |n| n.to_string_lossy().into_owned());
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(HEADER_LINES) {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        if fields.len() != 8 {
            return Err(Error::parse(path, i + 1, format!("{} fields, expected `image X Y Z W P Q R`", fields.len())));
        }
        let v = floats(&fields[1..], path, i + 1)?;
        let q_w2c = quaternion(&v[3..7], path, i + 1)?;
        let pose = Pose::new(q_w2c.inverse(), Vec3::new(v[0], v[1], v[2]));
        out.push(PosedImage { path: dir.join(fields[0]), pose, scene: scene.clone(), camera: None });
    }
    Ok(out)
}

/// One line of the format for `name` (relative path) and a camera-to-world pose.
pub fn line(name: &str, pose: &Pose) -> String {
    format!("{name} {} {}", vec_text(&pose.center, " "), quat_text(&pose.rotation.inverse(), " "))
}

/// Writes a split file with the usual header.
pub fn write(path: &Path, images: &[(String, Pose)]) -> Result<()> {
    let mut text = String::from("Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n");
    for (name, pose) in images {
        text.push_str(&line(name, pose));
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}
