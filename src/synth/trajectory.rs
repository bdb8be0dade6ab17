//! Hand-held camera trajectories: a smooth random walk of position at
//! walking speed, a drifting look direction, small roll, inside a room.

use super::scene::Room;
use crate::geometry::{Pose, Rot, Vec3};
use crate::nn::synthetic::SplitMix64;
use nalgebra::Matrix3;

/// Seconds between frames (10 fps).
pub const FRAME_DT: f64 = 0.1;
/// Distance kept from the walls, metres.
const MARGIN: f64 = 0.7;

struct Rng(SplitMix64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// Camera-to-world pose looking along `forward` with world `up` (z), rolled
/// by `roll` radians about the optical axis. OpenCV axes.
pub fn look(center: Vec3, forward: Vec3, roll: f64) -> Pose {
    let z = forward.normalize();
    let y0 = (Vec3::z().cross(&z)).cross(&z).normalize(); // "down" in the image
    let x0 = y0.cross(&z);
    let (c, s) = (roll.cos(), roll.sin());
    let (x, y) = (x0 * c + y0 * s, -x0 * s + y0 * c);
    let m = Matrix3::from_columns(&[x, y, z]);
    Pose::new(Rot::from_matrix(&m), center)
}

/// `frames` poses of one hand-held sequence in `room`.
pub fn walk(room: &Room, frames: usize, seed: u64) -> Vec<Pose> {
    let mut rng = Rng(SplitMix64(seed));
    let lo = room.min + Vec3::new(MARGIN, MARGIN, 0.0);
    let hi = room.max - Vec3::new(MARGIN, MARGIN, 0.0);
    let mut p = Vec3::new(lo.x + (hi.x - lo.x) * rng.uniform(), lo.y + (hi.y - lo.y) * rng.uniform(), 1.3 + 0.3 * rng.uniform());
    let mut v = Vec3::zeros();
    let mut yaw = rng.uniform() * std::f64::consts::TAU;
    let (mut yaw_rate, mut pitch, mut roll) = (0.0, -0.1, 0.0);
    let mut out = Vec::with_capacity(frames);
    for _ in 0..frames {
        // Velocity: damped random walk, about 0.3-0.6 m/s.
        v += Vec3::new(rng.normal(), rng.normal(), 0.2 * rng.normal()) * 0.35 * FRAME_DT;
        v *= 0.97;
        let speed = v.norm();
        if speed > 0.6 {
            v *= 0.6 / speed;
        }
        p += v * FRAME_DT;
        for k in 0..3 {
            let (l, h) = if k == 2 { (1.1, 1.8) } else { (lo[k], hi[k]) };
            if p[k] < l || p[k] > h {
                p[k] = p[k].clamp(l, h);
                v[k] = -v[k];
            }
        }
        yaw_rate = 0.9 * yaw_rate + 0.25 * rng.normal() * FRAME_DT * 10.0 * 0.1;
        yaw += yaw_rate;
        pitch = (pitch + 0.02 * rng.normal()).clamp(-0.45, 0.25);
        roll = (0.95 * roll + 0.01 * rng.normal()).clamp(-0.08, 0.08);
        let forward = Vec3::new(yaw.cos() * pitch.cos(), yaw.sin() * pitch.cos(), pitch.sin());
        out.push(look(p, forward, roll));
    }
    out
}
