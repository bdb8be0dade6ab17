//! Poses and the conventions of pairloc (see the README, "Conventions"):
//! - a pose is camera-to-world: rotation `R` (camera axes in world
//!   coordinates) and centre `C` in world coordinates; camera axes follow
//!   OpenCV (x right, y down, z forward);
//! - quaternions are scalar first `(w, x, y, z)`, unit, written with `w >= 0`;
//! - the relative pose of a (map, query) pair is `dR = R_map^T R_query` and
//!   `dt = C_query - C_map` in the WORLD frame (used as a direction only).

pub mod camera;
pub mod epipolar;
pub mod twoview;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

pub type Vec3 = Vector3<f64>;
pub type Rot = UnitQuaternion<f64>;

/// Camera-to-world pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub rotation: Rot,
    pub center: Vec3,
}

impl Pose {
    pub fn new(rotation: Rot, center: Vec3) -> Self {
        Pose { rotation, center }
    }

    /// The relative pose `(dR, dt)` of `query` seen from `self` (a map image).
    pub fn relative_to(&self, query: &Pose) -> (Rot, Vec3) {
        (self.rotation.inverse() * query.rotation, query.center - self.center)
    }

    /// Whether `other` is this pose as stored elsewhere (a map file, a
    /// feature record, the dataset it was read from): apart by rounding at
    /// most, the quaternion's renormalisation on reading (~1e-16), not by
    /// [`STORED_POSE_M`] or [`STORED_POSE_RAD`]. A pose is the identity the
    /// map files give an image beside its path, which two datasets of one
    /// layout share.
    pub fn is_stored_copy_of(&self, other: &Pose) -> bool {
        (self.center - other.center).norm() <= STORED_POSE_M && self.rotation.angle_to(&other.rotation) <= STORED_POSE_RAD
    }

    /// `at (x, y, z), and <other> at (x, y, z), d m and a deg away`: how a
    /// message says two poses differ (to the millimetre and 0.01 degree).
    pub fn apart_text(&self, other: &Pose, other_name: &str) -> String {
        let at = |p: &Pose| format!("({:.3}, {:.3}, {:.3})", p.center.x, p.center.y, p.center.z);
        let (moved, turned) = ((self.center - other.center).norm(), self.rotation.angle_to(&other.rotation).to_degrees());
        format!("at {}, and {other_name} at {}, {moved:.3} m and {turned:.2} deg away", at(self), at(other))
    }
}

/// How far one pose stored twice may be apart ([`Pose::is_stored_copy_of`]):
/// ten orders of magnitude above the rounding, and far below any two
/// images' poses that a dataset gives.
pub const STORED_POSE_M: f64 = 1e-6;
pub const STORED_POSE_RAD: f64 = 1e-6;

/// `(w, x, y, z)` to a unit quaternion; `None` unless finite with a norm
/// that can be normalised.
pub fn quat_from_wxyz(q: [f64; 4]) -> Option<Rot> {
    if q.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let raw = Quaternion::new(q[0], q[1], q[2], q[3]);
    (raw.norm() > 1e-12).then(|| UnitQuaternion::from_quaternion(raw))
}

/// `(w, x, y, z)` with `w >= 0`.
pub fn quat_to_wxyz(r: &Rot) -> [f64; 4] {
    let q = r.quaternion();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

/// Angle between two rotations, in degrees.
pub fn rotation_angle_deg(a: &Rot, b: &Rot) -> f64 {
    a.angle_to(b).to_degrees()
}

/// Angle between two vectors, in degrees (`None` if either is ~zero).
pub fn vector_angle_deg(a: &Vec3, b: &Vec3) -> Option<f64> {
    let (na, nb) = (a.norm(), b.norm());
    if na < 1e-12 || nb < 1e-12 {
        return None;
    }
    Some((a.dot(b) / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_pose_recovers_query() {
        let map = Pose::new(Rot::from_euler_angles(0.1, -0.4, 1.2), Vec3::new(1.0, 2.0, 3.0));
        let query = Pose::new(Rot::from_euler_angles(-0.3, 0.2, 0.5), Vec3::new(-1.0, 0.5, 2.0));
        let (dr, dt) = map.relative_to(&query);
        assert!(rotation_angle_deg(&(map.rotation * dr), &query.rotation) < 1e-12);
        assert!((map.center + dt - query.center).norm() < 1e-12);
    }

    #[test]
    fn quaternion_sign_is_canonical() {
        let r = quat_from_wxyz([-0.5, 0.5, 0.5, 0.5]).unwrap();
        assert_eq!(quat_to_wxyz(&r), [0.5, -0.5, -0.5, -0.5]);
        assert!(quat_from_wxyz([0.0; 4]).is_none());
        assert!(quat_from_wxyz([f64::NAN, 0.0, 0.0, 1.0]).is_none());
    }
}
