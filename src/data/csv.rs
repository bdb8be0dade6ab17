//! A plain CSV of posed images, one header line naming the columns:
//! `path,qw,qx,qy,qz,x,y,z` is camera-to-world (x, y, z the camera centre);
//! `path,qw,qx,qy,qz,tx,ty,tz` is world-to-camera (`x_cam = R x_world + t`).
//! An optional `scene` column labels scenes; optional `fx,fy,cx,cy` columns
//! give each image's intrinsics (in its own pixels). Relative paths are relative to
//! the CSV's folder.

use super::poses::{floats, from_world_to_camera, quat_text, quaternion, read_text, to_world_to_camera, vec_text, PosedImage};
use crate::error::{Error, Result};
use crate::geometry::camera::{Camera, Intrinsics};
use crate::geometry::{Pose, Vec3};
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Convention {
    CameraToWorld,
    WorldToCamera,
}

fn column(header: &[&str], name: &str) -> Option<usize> {
    header.iter().position(|h| h.trim().eq_ignore_ascii_case(name))
}

pub fn read(path: &Path, default_scene: &str) -> Result<Vec<PosedImage>> {
    let text = read_text(path)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, header_line) = lines.next().ok_or_else(|| Error::parse(path, 1, "empty file: expected a header line"))?;
    let header: Vec<&str> = header_line.split(',').collect();
    let need = |name: &str| column(&header, name).ok_or_else(|| Error::parse(path, 1, format!("no `{name}` column in the header")));
    let convention = if column(&header, "tx").is_some() { Convention::WorldToCamera } else { Convention::CameraToWorld };
    let (xyz_names, quat_names) = match convention {
        Convention::CameraToWorld => (["x", "y", "z"], ["qw", "qx", "qy", "qz"]),
        Convention::WorldToCamera => (["tx", "ty", "tz"], ["qw", "qx", "qy", "qz"]),
    };
    let path_col = need("path")?;
    let quat_cols = quat_names.iter().map(|n| need(n)).collect::<Result<Vec<_>>>()?;
    let xyz_cols = xyz_names.iter().map(|n| need(n)).collect::<Result<Vec<_>>>()?;
    let scene_col = column(&header, "scene");
    let camera_cols: Option<Vec<usize>> = ["fx", "fy", "cx", "cy"].iter().map(|n| column(&header, n)).collect();
    let mut out = Vec::new();
    for (i, line) in lines {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != header.len() {
            return Err(Error::parse(path, i + 1, format!("{} fields, the header has {}", fields.len(), header.len())));
        }
        let pick = |cols: &[usize]| cols.iter().map(|&c| fields[c]).collect::<Vec<_>>();
        let q = quaternion(&floats(&pick(&quat_cols), path, i + 1)?, path, i + 1)?;
        let v = floats(&pick(&xyz_cols), path, i + 1)?;
        let xyz = Vec3::new(v[0], v[1], v[2]);
        let pose = match convention {
            Convention::CameraToWorld => Pose::new(q, xyz),
            Convention::WorldToCamera => from_world_to_camera(q, xyz),
        };
        let scene = scene_col.map_or(default_scene, |c| fields[c].trim()).to_string();
        let camera = match &camera_cols {
            Some(cols) => Some(camera_of(&floats(&pick(cols), path, i + 1)?).ok_or_else(|| Error::parse(path, i + 1, "focal lengths must be positive"))?),
            None => None,
        };
        out.push(PosedImage { path: dir.join(fields[path_col].trim()), pose, scene, camera });
    }
    Ok(out)
}

/// Intrinsics of `fx,fy,cx,cy` columns, in the pixels of the image as it is.
fn camera_of(v: &[f64]) -> Option<Camera> {
    let k = Intrinsics { fx: v[0], fy: v[1], cx: v[2], cy: v[3] };
    k.is_valid().then(|| Camera::pinhole(k, None))
}

pub fn write(path: &Path, images: &[(String, Pose)], convention: Convention) -> Result<()> {
    let mut text = match convention {
        Convention::CameraToWorld => String::from("path,qw,qx,qy,qz,x,y,z\n"),
        Convention::WorldToCamera => String::from("path,qw,qx,qy,qz,tx,ty,tz\n"),
    };
    for (name, pose) in images {
        if name.contains(',') {
            return Err(Error::Invalid(format!("{name}: a path with a comma cannot be written to CSV")));
        }
        let (q, xyz) = match convention {
            Convention::CameraToWorld => (pose.rotation, pose.center),
            Convention::WorldToCamera => to_world_to_camera(pose),
        };
        text.push_str(&format!("{name},{},{}\n", quat_text(&q, ","), vec_text(&xyz, ",")));
    }
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}
