//! Hand-held camera trajectories: a smooth random walk of position at
//! walking speed, a drifting look direction, small roll, inside a room.

use super::scene::Room;
use crate::geometry::{Pose, Rot, Vec3};
use crate::rng::SplitMix64;
use nalgebra::Matrix3;

/// Seconds between frames (10 fps).
pub const FRAME_DT: f64 = 0.1;
/// Distance kept from the walls, metres.
const MARGIN: f64 = 1.0;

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

/// The point at distance `s` along the room's walls (counter-clockwise from
/// its minimum corner), on the floor.
fn wall_point(room: &Room, s: f64) -> Vec3 {
    let (w, d) = (room.max.x - room.min.x, room.max.y - room.min.y);
    let o = room.min;
    if s < w {
        o + Vec3::new(s, 0.0, 0.0)
    } else if s < w + d {
        o + Vec3::new(w, s - w, 0.0)
    } else if s < 2.0 * w + d {
        o + Vec3::new(w - (s - w - d), d, 0.0)
    } else {
        o + Vec3::new(0.0, d - (s - 2.0 * w - d), 0.0)
    }
}

/// `frames` poses of one hand-held sequence in `room`.
pub fn walk(room: &Room, frames: usize, seed: u64) -> Vec<Pose> {
    let mut rng = SplitMix64(seed);
    let lo = room.min + Vec3::new(MARGIN, MARGIN, 0.0);
    let hi = room.max - Vec3::new(MARGIN, MARGIN, 0.0);
    let mut p = Vec3::new(lo.x + (hi.x - lo.x) * rng.uniform(), lo.y + (hi.y - lo.y) * rng.uniform(), 1.3 + 0.3 * rng.uniform());
    let mut v = Vec3::zeros();
    // The camera looks at a point that drifts along the walls (at 0.6-1.8 m
    // height), as a person pans across a room; plus a little jitter and roll.
    let (w, d) = (room.max.x - room.min.x, room.max.y - room.min.y);
    let perimeter = 2.0 * (w + d);
    let mut along = rng.uniform() * perimeter;
    let mut along_rate = 0.0;
    let mut height = 1.1 + 0.3 * rng.uniform();
    let mut roll = 0.0;
    let mut out = Vec::with_capacity(frames);
    for _ in 0..frames {
        // Velocity: damped random walk, up to 0.6 m/s.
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
        along_rate = (0.92 * along_rate + 0.08 * rng.normal()).clamp(-0.35, 0.35);
        along = (along + along_rate).rem_euclid(perimeter);
        height = (height + 0.03 * rng.normal()).clamp(0.6, 1.8);
        roll = (0.95 * roll + 0.01 * rng.normal()).clamp(-0.08, 0.08);
        let target = wall_point(room, along) + Vec3::new(0.0, 0.0, height);
        let forward = target - p;
        if forward.norm() < 0.3 {
            continue;
        }
        out.push(look(p, forward, roll));
    }
    // A target passing right by the camera skips a frame: top up.
    while out.len() < frames {
        let last = *out.last().unwrap_or(&look(p, Vec3::x(), 0.0));
        out.push(last);
    }
    out
}
