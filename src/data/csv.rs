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
    // Quoted fields (a path with a comma) as RFC 4180 has them; blank lines skipped.
    let mut reader = csv::ReaderBuilder::new().has_headers(false).trim(csv::Trim::All).from_reader(text.as_bytes());
    let mut records = reader.records().filter(|r| !matches!(r, Ok(rec) if rec.iter().all(str::is_empty)));
    let line_of = |rec: &csv::StringRecord| rec.position().map_or(0, |p| p.line() as usize);
    let csv_error = |e: csv::Error| {
        let line = e.position().map_or(0, |p| p.line() as usize);
        Error::parse(path, line, e.to_string())
    };
    let header = records.next().ok_or_else(|| Error::parse(path, 1, "empty file: expected a header line"))?.map_err(csv_error)?;
    let header: Vec<&str> = header.iter().collect();
    let header_line = 1;
    let need = |name: &str| column(&header, name).ok_or_else(|| Error::parse(path, header_line, format!("no `{name}` column in the header")));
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
    for record in records {
        let record = record.map_err(csv_error)?;
        let line = line_of(&record);
        let fields: Vec<&str> = record.iter().collect();
        if fields.len() != header.len() {
            return Err(Error::parse(path, line, format!("{} fields, the header has {}", fields.len(), header.len())));
        }
        let pick = |cols: &[usize]| cols.iter().map(|&c| fields[c]).collect::<Vec<_>>();
        let q = quaternion(&floats(&pick(&quat_cols), path, line)?, path, line)?;
        let v = floats(&pick(&xyz_cols), path, line)?;
        let xyz = Vec3::new(v[0], v[1], v[2]);
        let pose = match convention {
            Convention::CameraToWorld => Pose::new(q, xyz),
            Convention::WorldToCamera => from_world_to_camera(q, xyz),
        };
        let scene = scene_col.map_or(default_scene, |c| fields[c]).to_string();
        let camera = match &camera_cols {
            Some(cols) => Some(camera_of(&floats(&pick(cols), path, line)?).ok_or_else(|| Error::parse(path, line, "focal lengths must be positive"))?),
            None => None,
        };
        out.push(PosedImage { path: dir.join(fields[path_col]), pose, scene, camera });
    }
    Ok(out)
}

/// Intrinsics of `fx,fy,cx,cy` columns, in the pixels of the image as it is.
fn camera_of(v: &[f64]) -> Option<Camera> {
    let k = Intrinsics { fx: v[0], fy: v[1], cx: v[2], cy: v[3] };
    k.is_valid().then(|| Camera::pinhole(k, None))
}

pub fn write(path: &Path, images: &[(String, Pose)], convention: Convention) -> Result<()> {
    let columns = match convention {
        Convention::CameraToWorld => ["path", "qw", "qx", "qy", "qz", "x", "y", "z"],
        Convention::WorldToCamera => ["path", "qw", "qx", "qy", "qz", "tx", "ty", "tz"],
    };
    let rows = images.iter().map(|(name, pose)| {
        let (q, xyz) = match convention {
            Convention::CameraToWorld => (pose.rotation, pose.center),
            Convention::WorldToCamera => to_world_to_camera(pose),
        };
        let mut row = vec![name.clone()];
        row.extend(quat_text(&q, ",").split(',').chain(vec_text(&xyz, ",").split(',')).map(String::from));
        row
    });
    let text = csv_text(std::iter::once(columns.map(String::from).to_vec()).chain(rows)).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// Rows as CSV text, fields quoted where they need it (commas, quotes).
pub fn csv_text(rows: impl IntoIterator<Item = Vec<String>>) -> std::result::Result<String, csv::Error> {
    let mut writer = csv::WriterBuilder::new().terminator(csv::Terminator::Any(b'\n')).from_writer(Vec::new());
    for row in rows {
        writer.write_record(&row)?;
    }
    let bytes = writer.into_inner().map_err(|e| csv::Error::from(e.into_error()))?;
    Ok(String::from_utf8(bytes).expect("CSV of UTF-8 fields is UTF-8"))
}

/// The first field of one CSV line, unquoted.
pub fn first_field(line: &str) -> Option<String> {
    let mut reader = csv::ReaderBuilder::new().has_headers(false).from_reader(line.as_bytes());
    let record = reader.records().next()?.ok()?;
    record.get(0).map(String::from)
}
