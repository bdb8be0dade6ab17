//! COLMAP text model `images.txt`: comment lines `#`, then per image a line
//! `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` (world-to-camera,
//! `x_cam = R x_world + t`) followed by a line of 2D points; and
//! `cameras.txt` beside it, `CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`, for
//! the models SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL and OPENCV.
//! COLMAP puts the centre of the top-left pixel at (0.5, 0.5); pairloc
//! (OpenCV) at (0, 0), so principal points move by half a pixel.

use super::poses::{floats, from_world_to_camera, quat_text, quaternion, read_text, to_world_to_camera, vec_text, PosedImage};
use crate::error::{Error, Result};
use crate::geometry::{Pose, Vec3};
use crate::geometry::camera::{Camera, Distortion, Intrinsics};
use std::collections::HashMap;
use std::path::Path;

/// Reads `images.txt`; image paths are joined to `image_dir`.
pub fn read(path: &Path, image_dir: &Path, scene: &str) -> Result<Vec<PosedImage>> {
    let text = read_text(path)?;
    let cameras_path = path.with_file_name("cameras.txt");
    let cameras = if cameras_path.is_file() { read_cameras(&cameras_path)? } else { HashMap::new() };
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
        let camera_id = fields[8];
        let camera = match cameras.get(camera_id) {
            Some(c) => Some(*c),
            None if cameras.is_empty() => None,
            None => return Err(Error::parse(path, i + 1, format!("camera {camera_id} is not in {}", cameras_path.display()))),
        };
        out.push(PosedImage { path: image_dir.join(name), pose, scene: scene.to_string(), camera });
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

/// Reads `cameras.txt`: camera id -> camera.
pub fn read_cameras(path: &Path) -> Result<HashMap<String, Camera>> {
    let text = read_text(path)?;
    let mut out = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() || line.starts_with('#') {
            continue;
        }
        if fields.len() < 5 {
            return Err(Error::parse(path, i + 1, "expected `CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`"));
        }
        let size = floats(&fields[2..4], path, i + 1)?;
        if size.iter().any(|v| *v < 1.0 || v.fract() != 0.0 || *v > 1e6) {
            return Err(Error::parse(path, i + 1, "width and height must be positive whole numbers"));
        }
        let params = floats(&fields[4..], path, i + 1)?;
        let camera = camera_model(fields[1], &params, (size[0] as u32, size[1] as u32)).map_err(|why| Error::parse(path, i + 1, why))?;
        out.insert(fields[0].to_string(), camera);
    }
    Ok(out)
}

fn camera_model(model: &str, p: &[f64], size: (u32, u32)) -> std::result::Result<Camera, String> {
    let want = |n: usize| if p.len() == n { Ok(()) } else { Err(format!("{model} takes {n} parameters, the line has {}", p.len())) };
    let (k, distortion) = match model {
        "SIMPLE_PINHOLE" => {
            want(3)?;
            ([p[0], p[0], p[1], p[2]], Distortion::default())
        }
        "PINHOLE" => {
            want(4)?;
            ([p[0], p[1], p[2], p[3]], Distortion::default())
        }
        "SIMPLE_RADIAL" => {
            want(4)?;
            ([p[0], p[0], p[1], p[2]], Distortion { k1: p[3], ..Default::default() })
        }
        "RADIAL" => {
            want(5)?;
            ([p[0], p[0], p[1], p[2]], Distortion { k1: p[3], k2: p[4], ..Default::default() })
        }
        "OPENCV" => {
            want(8)?;
            ([p[0], p[1], p[2], p[3]], Distortion { k1: p[4], k2: p[5], p1: p[6], p2: p[7] })
        }
        other => return Err(format!("camera model {other} is not supported (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV)")),
    };
    let intrinsics = Intrinsics { fx: k[0], fy: k[1], cx: k[2] - 0.5, cy: k[3] - 0.5 };
    if !intrinsics.is_valid() {
        return Err("focal lengths must be positive".into());
    }
    Ok(Camera { intrinsics, size: Some(size), distortion })
}
