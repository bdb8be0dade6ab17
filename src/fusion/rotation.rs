//! Rotation: hypotheses `R_map dR`, consensus, L1 averaging of tied winners.

use super::{Compat, Fallback, FusionOptions, Neighbour};
use crate::geometry::{rotation_angle_deg, Rot, Vec3};
use nalgebra::{Quaternion, UnitQuaternion};

/// Weiszfeld stops when the update is below this angle (radians).
const L1_TOLERANCE: f64 = 1e-12;
const L1_MAX_ITERATIONS: usize = 1000;
/// Samples closer than this to the estimate (radians) are skipped in a step:
/// the L1 gradient is undefined there.
const L1_SKIP_RADIUS: f64 = 1e-12;

pub struct RotationEstimate {
    pub rotation: Rot,
    pub inliers: usize,
    pub spread_deg: f64,
    pub fallback: Option<Fallback>,
}

/// Sign-aligned quaternion mean, normalised (the chordal L2 mean's usual
/// approximation); the start of L1 averaging.
pub fn quaternion_mean(rotations: &[Rot]) -> Rot {
    let reference = rotations[0].quaternion().coords;
    let sum = rotations.iter().fold(nalgebra::Vector4::zeros(), |acc, r| {
        let q = r.quaternion().coords;
        if q.dot(&reference) < 0.0 {
            acc - q
        } else {
            acc + q
        }
    });
    UnitQuaternion::from_quaternion(Quaternion::from(sum))
}

/// L1 rotation averaging (Hartley, Aftab, Trumpf, CVPR 2011): the rotation
/// minimising the sum of angles to `rotations`, by Weiszfeld iterations on
/// SO(3) from the quaternion mean: `v_i = log(R_i S^T)`,
/// `delta = sum(v_i / |v_i|) / sum(1 / |v_i|)`, `S = exp(delta) S`.
pub fn l1_average(rotations: &[Rot]) -> Rot {
    let mut s = quaternion_mean(rotations);
    for _ in 0..L1_MAX_ITERATIONS {
        let mut num = Vec3::zeros();
        let mut den = 0.0;
        for r in rotations {
            let v = (r * s.inverse()).scaled_axis();
            let n = v.norm();
            if n > L1_SKIP_RADIUS {
                num += v / n;
                den += 1.0 / n;
            }
        }
        if den == 0.0 {
            break;
        }
        let delta = num / den;
        s = UnitQuaternion::from_scaled_axis(delta) * s;
        if delta.norm() < L1_TOLERANCE {
            break;
        }
    }
    s
}

pub fn fuse(neighbours: &[&Neighbour], options: &FusionOptions) -> RotationEstimate {
    let hypotheses: Vec<Rot> = neighbours.iter().map(|n| n.pose.rotation * n.relative_rotation).collect();
    if hypotheses.len() < 2 {
        return RotationEstimate { rotation: hypotheses[0], inliers: 0, spread_deg: 0.0, fallback: Some(Fallback::TooFewNeighbours) };
    }
    let consensus: Vec<usize> = hypotheses
        .iter()
        .enumerate()
        .map(|(j, rj)| {
            hypotheses
                .iter()
                .enumerate()
                .filter(|(k, rk)| *k != j && rotation_angle_deg(rj, rk) < options.rotation_threshold_deg)
                .count()
        })
        .collect();
    let best = consensus.iter().copied().max().unwrap_or(0);
    // No two hypotheses agree: all tie at 0 and their L1 average (the
    // geometric median on SO(3)) stands in, flagged.
    let fallback = (best == 0).then_some(Fallback::NoVotes);
    let winners: Vec<Rot> = hypotheses.iter().zip(&consensus).filter(|(_, c)| **c == best).map(|(r, _)| *r).collect();
    let rotation = match (winners.len(), options.compat) {
        (1, _) => winners[0],
        (_, Compat::Paper) => l1_average(&winners),
        (_, Compat::Matlab) => quaternion_mean(&winners),
    };
    let spread_deg = (winners.iter().map(|w| rotation_angle_deg(w, &rotation).powi(2)).sum::<f64>() / winners.len() as f64).sqrt();
    RotationEstimate { rotation, inliers: best, spread_deg, fallback }
}
