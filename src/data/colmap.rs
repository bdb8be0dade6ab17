//! COLMAP text model `images.txt`: comment lines `#`, then per image a line
//! `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` (world-to-camera,
//! `x_cam = R x_world + t`) followed by a line of 2D points.

use super::poses::{floats, from_world_to_camera, quat_text, quaternion, read_text, to_world_to_camera, vec_text, PosedImage};
use crate::error::{Error, Result};
use crate::geometry::{Pose, Vec3};
use std::path::Path;

/// Reads `images.txt`; image paths are joined to `image_dir`.
pub fn read(path: &Path, image_dir: &Path, scene: &str) -> Result<Vec<PosedImage>> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    let mut expect_points = false;
    for (i, line) in text.lines().enumerate() {
        if line.starts_with('#') {
            continue;
        }
        if expect_points {
            expect_points = false; // the 2D points of the image above; may be empty
            continue;
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        if fields.len() < 10 {
            return Err(Error::parse(path, i + 1, format!("{} fields, expected `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`", fields.len())));
        }
        let v = floats(&fields[1..8], path, i + 1)?;
        let q = quaternion(&v[..4], path, i + 1)?;
        let pose = from_world_to_camera(q, Vec3::new(v[4], v[5], v[6]));
        // Names may hold spaces: everything after CAMERA_ID.
        let name = fields[9..].join(" ");
        out.push(PosedImage { path: image_dir.join(name), pose, scene: scene.to_string() });
        expect_points = true;
    }
    Ok(out)
}

/// One image's two lines (the points line empty).
pub fn lines(image_id: usize, camera_id: usize, name: &str, pose: &Pose) -> String {
    let (q, t) = to_world_to_camera(pose);
    format!("{image_id} {} {} {camera_id} {name}\n\n", quat_text(&q, " "), vec_text(&t, " "))
}

pub fn write(path: &Path, images: &[(String, Pose)]) -> Result<()> {
    let mut text = String::from("# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    for (i, (name, pose)) in images.iter().enumerate() {
        text.push_str(&lines(i + 1, 1, name, pose));
    }
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}
