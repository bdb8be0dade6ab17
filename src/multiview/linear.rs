//! The start: the query centre with the rotation held, linear in RANSAC.
//!
//! A match's map ray `C_i + s b_i` and query ray `C + u R q` meet, so
//! `C - C_i` lies in the plane of `b_i` and `R q`: with `n` their unit
//! normal, `n · C = n · C_i`, one linear equation in `C` per match. Three
//! matches of at least two map images fix `C`; one image's planes all hold
//! its baseline, so alone they leave its length free.

use super::{Match, Problem, SolveOptions, Unsolved};
use crate::geometry::{Pose, Rot, Vec3};
use crate::rng::SplitMix64;
use nalgebra::{Matrix3, SymmetricEigen};

/// Matches whose bearings are closer than this (sine of the angle) give no
/// plane: no parallax, the normal is noise.
const MIN_BEARING_SINE: f64 = 1e-6;
/// RANSAC's confidence that a clean sample was drawn (adaptive stop).
const CONFIDENCE: f64 = 0.999;
/// Draws per sample before giving up on finding three matches of two images.
const MAX_DRAWS_PER_SAMPLE: usize = 32;
/// The start scores and takes inliers at this multiple of the threshold:
/// the rotation is held at fusion's here, whose 0.1-0.3 deg are 1-3 px at
/// a 525 px focal length; the refinement frees it and uses the threshold.
const START_SLACK: f64 = 2.0;

pub struct Start {
    pub center: Vec3,
    pub inliers: Vec<bool>,
}

/// The best centre over RANSAC samples and `hint`, by MSAC score, then
/// least squares over its inliers.
pub fn ransac_center(problem: &Problem, rotation: &Rot, hint: Option<Vec3>, options: &SolveOptions) -> Result<Start, Unsolved> {
    let planes: Vec<Option<Plane>> = problem.matches.iter().map(|m| plane(problem, m, rotation)).collect();
    let usable: Vec<usize> = (0..planes.len()).filter(|&i| planes[i].is_some()).collect();
    if usable.len() < 3 {
        return Err(Unsolved::TooFewViews);
    }
    let threshold = options.threshold_px * START_SLACK;
    let score = |c: &Vec3| msac(problem, &Pose::new(*rotation, *c), threshold);
    let mut best: Option<((f64, usize), Vec3)> = hint.filter(|c| c.iter().all(|v| v.is_finite())).map(|c| (score(&c), c));
    let mut rng = SplitMix64(options.seed ^ 0x6d75_6c74_6976_6965);
    let mut needed = options.max_iterations;
    let mut iteration = 0;
    while iteration < needed.min(options.max_iterations) {
        iteration += 1;
        let Some(sample) = draw(problem, &usable, &mut rng) else { continue };
        let Some(center) = least_squares(sample.iter().map(|&i| planes[i].as_ref().expect("usable"))) else { continue };
        let s = score(&center);
        if best.is_none_or(|b| s.0 < b.0 .0) {
            let share = s.1 as f64 / problem.matches.len() as f64;
            needed = iterations_for(share);
            best = Some((s, center));
        }
    }
    // Usable planes, and no sample fixed a point: they all leave one axis free.
    let Some((_, center)) = best else { return Err(Unsolved::Degenerate) };
    let inliers = problem.inliers(&Pose::new(*rotation, center), threshold);
    let center = least_squares(planes.iter().zip(&inliers).filter(|(_, &b)| b).filter_map(|(p, _)| p.as_ref())).unwrap_or(center);
    let inliers = problem.inliers(&Pose::new(*rotation, center), threshold);
    Ok(Start { center, inliers })
}

/// Smallest eigenvalue over the trace of `sum n n^T` over the inliers'
/// planes: near 0 where their normals leave an axis of `C` free.
pub fn conditioning(problem: &Problem, rotation: &Rot, inliers: &[bool]) -> f64 {
    let mut scatter = Matrix3::zeros();
    for (m, _) in problem.matches.iter().zip(inliers).filter(|(_, &b)| b) {
        if let Some(p) = plane(problem, m, rotation) {
            scatter += p.normal * p.normal.transpose();
        }
    }
    let trace = scatter.trace();
    if !(trace > 0.0) {
        return 0.0;
    }
    SymmetricEigen::new(scatter).eigenvalues.min() / trace
}

/// `normal · C = offset`.
struct Plane {
    normal: Vec3,
    offset: f64,
}

fn plane(problem: &Problem, m: &Match, rotation: &Rot) -> Option<Plane> {
    let (b, d) = (m.map_world.normalize(), (rotation * m.query_cam).normalize());
    let n = b.cross(&d);
    let sine = n.norm();
    (sine > MIN_BEARING_SINE).then(|| {
        let normal = n / sine;
        Plane { normal, offset: normal.dot(&problem.views[m.view].pose.center) }
    })
}

/// Least-squares point of planes; `None` where they leave an axis free.
fn least_squares<'p>(planes: impl Iterator<Item = &'p Plane>) -> Option<Vec3> {
    let (mut a, mut rhs) = (Matrix3::zeros(), Vec3::zeros());
    for p in planes {
        a += p.normal * p.normal.transpose();
        rhs += p.normal * p.offset;
    }
    // A relative pivot test: three planes at grazing angles are noise.
    let eig = SymmetricEigen::new(a).eigenvalues;
    if !(eig.min() > 1e-9 * eig.max()) {
        return None;
    }
    a.try_inverse().map(|inv| inv * rhs).filter(|c| c.iter().all(|v| v.is_finite()))
}

/// Three distinct usable matches, not all of one map image.
fn draw(problem: &Problem, usable: &[usize], rng: &mut SplitMix64) -> Option<[usize; 3]> {
    let pick = |rng: &mut SplitMix64| usable[(rng.next_u64() % usable.len() as u64) as usize];
    for _ in 0..MAX_DRAWS_PER_SAMPLE {
        let s = [pick(rng), pick(rng), pick(rng)];
        let distinct = s[0] != s[1] && s[1] != s[2] && s[0] != s[2];
        let view = |i: usize| problem.matches[s[i]].view;
        if distinct && !(view(0) == view(1) && view(1) == view(2)) {
            return Some(s);
        }
    }
    None
}

/// MSAC's cost (sum of squared errors truncated at the threshold) and the inlier count.
fn msac(problem: &Problem, pose: &Pose, threshold_px: f64) -> (f64, usize) {
    let mut r = Vec::new();
    problem.residuals(pose, &mut r);
    let t2 = threshold_px * threshold_px;
    let mut cost = 0.0;
    let mut inliers = 0;
    for (m, e) in problem.matches.iter().zip(&r) {
        let e2 = e * e;
        if e2 < t2 && problem.in_front(m, pose) {
            cost += e2;
            inliers += 1;
        } else {
            cost += t2;
        }
    }
    (cost, inliers)
}

/// Samples of 3 needed to draw one clean sample at `CONFIDENCE` when a
/// share `inliers` of matches is right.
fn iterations_for(inliers: f64) -> usize {
    let clean = inliers.powi(3);
    if clean >= 1.0 - 1e-12 {
        return 1;
    }
    if clean <= 1e-12 {
        return usize::MAX;
    }
    ((1.0 - CONFIDENCE).ln() / (1.0 - clean).ln()).ceil() as usize
}
