//! Pose file helpers shared by the dataset formats: number parsing with
//! line numbers, rotation matrices and world-to-camera conversions.

use crate::error::{Error, Result};
use crate::geometry::{quat_from_wxyz, quat_to_wxyz, Pose, Rot, Vec3};
use nalgebra::{Matrix3, Matrix4, Rotation3};
use std::path::{Path, PathBuf};

/// An image of a dataset with its camera-to-world pose and scene.
#[derive(Clone, Debug, PartialEq)]
pub struct PosedImage {
    pub path: PathBuf,
    pub pose: Pose,
    pub scene: String,
    /// The camera that took it, where the dataset says (7-Scenes layout's
    /// `intrinsics.txt`, COLMAP's `cameras.txt`, CSV `fx,fy,cx,cy` columns).
    pub camera: Option<crate::geometry::camera::Camera>,
}

/// Parses `count` floats from whitespace- or comma-separated fields.
pub fn floats(fields: &[&str], path: &Path, line: usize) -> Result<Vec<f64>> {
    fields
        .iter()
        .map(|f| {
            let v: f64 = f.trim().parse().map_err(|_| Error::parse(path, line, format!("{f:?} is not a number")))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(Error::parse(path, line, format!("{f} is not finite")))
            }
        })
        .collect()
}

/// A unit quaternion from `(w, x, y, z)` fields, or an error naming the line.
pub fn quaternion(wxyz: &[f64], path: &Path, line: usize) -> Result<Rot> {
    let q = [wxyz[0], wxyz[1], wxyz[2], wxyz[3]];
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(0.5..=2.0).contains(&norm) {
        return Err(Error::parse(path, line, format!("quaternion norm {norm:.3} is not close to 1")));
    }
    quat_from_wxyz(q).ok_or_else(|| Error::parse(path, line, "invalid quaternion"))
}

/// A camera-to-world pose from the world-to-camera rotation `q_w2c` and
/// translation `t` (`x_cam = R x_world + t`): `R_c2w = R^T`, `C = -R^T t`.
pub fn from_world_to_camera(q_w2c: Rot, t: Vec3) -> Pose {
    let r = q_w2c.inverse();
    Pose::new(r, -(r * t))
}

/// The world-to-camera rotation and translation of a camera-to-world pose.
pub fn to_world_to_camera(pose: &Pose) -> (Rot, Vec3) {
    let r = pose.rotation.inverse();
    (r, -(r * pose.center))
}

/// A camera-to-world pose from a 4x4 matrix `[R C; 0 1]`. The rotation is
/// re-orthonormalised (dataset matrices carry a little numerical drift); one
/// that is far from a rotation is an error.
pub fn from_matrix(m: &Matrix4<f64>, path: &Path, line: usize) -> Result<Pose> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let det = r.determinant();
    let orthogonality = (r.transpose() * r - Matrix3::identity()).abs().max();
    if (det - 1.0).abs() > 1e-2 || orthogonality > 1e-2 {
        return Err(Error::parse(path, line, format!("not a rotation (det {det:.4}, |R^T R - I| {orthogonality:.2e})")));
    }
    let bottom = m.fixed_view::<1, 4>(3, 0);
    if (bottom - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0)).abs().max() > 1e-6 {
        return Err(Error::parse(path, line, "last row is not 0 0 0 1"));
    }
    let rotation = Rot::from_rotation_matrix(&Rotation3::from_matrix(&r));
    Ok(Pose::new(rotation, Vec3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])))
}

pub fn to_matrix(pose: &Pose) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(pose.rotation.to_rotation_matrix().matrix());
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&pose.center);
    m
}

/// `w x y z` of a rotation as text (shortest round-trip floats).
pub fn quat_text(r: &Rot, sep: &str) -> String {
    quat_to_wxyz(r).map(|v| v.to_string()).join(sep)
}

pub fn vec_text(v: &Vec3, sep: &str) -> String {
    [v.x, v.y, v.z].map(|x| x.to_string()).join(sep)
}

pub fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}
