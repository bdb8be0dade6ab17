//! Translation: triangulate pairs of rays, vote, average the tied winners.

use super::{Compat, Fallback, FusionOptions, Neighbour};
use crate::geometry::Vec3;
use nalgebra::Matrix3;

/// Pairs whose rays are closer to parallel than this (sine of the angle) are
/// not triangulated: their intersection is ill-conditioned.
const MIN_RAY_SINE: f64 = 1e-3;

pub struct TranslationEstimate {
    pub center: Vec3,
    pub inliers: usize,
    pub spread: f64,
    pub fallback: Option<Fallback>,
}

struct Ray {
    origin: Vec3,
    direction: Vec3,
}

/// Least-squares point of lines `origin + s * direction`:
/// `X = (sum (I - u u^T))^-1 sum (I - u u^T) C`.
pub fn least_squares_point(rays: &[(Vec3, Vec3)]) -> Option<Vec3> {
    let mut a = Matrix3::zeros();
    let mut b = Vec3::zeros();
    for (c, u) in rays {
        let u = u.normalize();
        let p = Matrix3::identity() - u * u.transpose();
        a += p;
        b += p * c;
    }
    a.try_inverse().map(|inv| inv * b).filter(|x| x.iter().all(|v| v.is_finite()))
}

/// Does `ray` vote for `x`?
fn votes(ray: &Ray, x: &Vec3, options: &FusionOptions) -> bool {
    let to_x = x - ray.origin;
    let norm = to_x.norm();
    if norm < 1e-12 {
        return false;
    }
    let cos = (to_x.dot(&ray.direction) / norm).clamp(-1.0, 1.0);
    match options.compat {
        Compat::Paper => cos.acos().to_degrees() < options.translation_threshold_deg,
        // MATLAB: lines, and 2 acos(|cos|) compared with the threshold.
        Compat::Matlab => 2.0 * cos.abs().acos().to_degrees() < options.translation_threshold_deg,
    }
}

pub fn fuse(neighbours: &[&Neighbour], options: &FusionOptions) -> TranslationEstimate {
    let rays: Vec<Ray> = neighbours
        .iter()
        .filter(|n| n.has_direction())
        .map(|n| Ray { origin: n.pose.center, direction: n.relative_translation.normalize() })
        .collect();
    // The best-ranked usable neighbour, with a direction or not.
    let fallback = |why| TranslationEstimate { center: neighbours[0].pose.center, inliers: 0, spread: 0.0, fallback: Some(why) };
    if rays.len() < 2 {
        return fallback(Fallback::TooFewNeighbours);
    }
    let mut hypotheses: Vec<(Vec3, usize)> = Vec::new();
    for i in 0..rays.len() {
        for j in i + 1..rays.len() {
            let (a, b) = (&rays[i], &rays[j]);
            if a.direction.cross(&b.direction).norm() < MIN_RAY_SINE {
                continue;
            }
            let Some(x) = least_squares_point(&[(a.origin, a.direction), (b.origin, b.direction)]) else { continue };
            let count = rays
                .iter()
                .enumerate()
                .filter(|(k, _)| options.compat == Compat::Paper || (*k != i && *k != j))
                .filter(|(_, r)| votes(r, &x, options))
                .count();
            hypotheses.push((x, count));
        }
    }
    if hypotheses.is_empty() {
        return fallback(Fallback::ParallelRays);
    }
    let best = hypotheses.iter().map(|h| h.1).max().unwrap_or(0);
    // MATLAB counts only the other rays, so 0 votes is a valid (weak) win there.
    if best == 0 && options.compat == Compat::Paper {
        return fallback(Fallback::NoVotes);
    }
    let winners: Vec<Vec3> = hypotheses.iter().filter(|h| h.1 == best).map(|h| h.0).collect();
    let center = winners.iter().sum::<Vec3>() / winners.len() as f64;
    let spread = (winners.iter().map(|w| (w - center).norm_squared()).sum::<f64>() / winners.len() as f64).sqrt();
    TranslationEstimate { center, inliers: best, spread, fallback: None }
}
