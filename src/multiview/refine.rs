//! Rotation and centre together: Levenberg-Marquardt on the Huber-weighted
//! Sampson errors (query pixels) of the inlier matches, the map poses
//! fixed; and the covariance of the result.
//!
//! Parameters: a rotation vector `w` applied on the left (`R <- exp(w) R`,
//! world axes) and the centre step `dC`, six in all. The Jacobian is taken
//! by central differences: six parameters, and a residual costs a dot
//! product once each view's `E` is made, so it is cheap and leaves no
//! hand-derived derivative to get wrong.

use super::{Problem, Unsolved};
use crate::geometry::{Pose, Rot, Vec3};
use nalgebra::{Matrix3, Matrix6, SymmetricEigen, Vector6};

/// Central-difference steps: radians, and metres per metre of the scene's
/// extent (the largest map-centre distance from the query).
const ROTATION_STEP: f64 = 1e-7;
const CENTER_STEP: f64 = 1e-7;
/// Stop when a step moves less than this (radians, and metres per metre of extent).
const STEP_TOLERANCE: f64 = 1e-12;
const INITIAL_DAMPING: f64 = 1e-4;

/// The refined pose from `pose` over the matches flagged in `inliers`.
/// `huber`: the loss's knee, pixels (the inlier threshold).
pub fn refine(problem: &Problem, pose: &Pose, inliers: &[bool], huber: f64, max_iterations: usize) -> Result<Pose, Unsolved> {
    let system = Inliers::new(problem, inliers);
    let scale = extent(problem, pose);
    let mut pose = *pose;
    let mut cost = system.cost(&pose, huber).ok_or(Unsolved::Numerical)?;
    let mut damping = INITIAL_DAMPING;
    for _ in 0..max_iterations {
        let (h, g) = system.normal_equations(&pose, huber, scale).ok_or(Unsolved::Numerical)?;
        let mut improved = false;
        // Raise the damping until a step lowers the cost (a few tries).
        for _ in 0..10 {
            let damped = h + Matrix6::from_diagonal(&h.diagonal().map(|d| d.max(1e-12) * damping));
            let Some(step) = damped.cholesky().map(|c| c.solve(&(-g))) else {
                damping *= 10.0;
                continue;
            };
            let trial = apply(&pose, &step);
            match system.cost(&trial, huber) {
                Some(c) if c <= cost => {
                    let small = step.fixed_rows::<3>(0).norm() < STEP_TOLERANCE && step.fixed_rows::<3>(3).norm() < STEP_TOLERANCE * scale;
                    pose = trial;
                    cost = c;
                    damping = (damping / 10.0).max(1e-12);
                    improved = !small;
                    break;
                }
                _ => damping *= 10.0,
            }
        }
        if !improved {
            break;
        }
    }
    Ok(pose)
}

/// Spread of a solved pose.
pub struct Spread {
    pub rms_px: f64,
    pub center: Matrix3<f64>,
    pub sigma_m: f64,
    pub sigma_deg: f64,
}

/// `sigma^2 (J^T W J)^-1` at `pose`, `sigma^2` the weighted residual
/// variance over `n - 6` degrees of freedom; `None` with 6 inliers or fewer.
pub fn covariance(problem: &Problem, pose: &Pose, inliers: &[bool], huber: f64) -> Option<Spread> {
    let system = Inliers::new(problem, inliers);
    let n = system.matches.len();
    if n <= 6 {
        return None;
    }
    let scale = extent(problem, pose);
    let (h, _) = system.normal_equations(pose, huber, scale)?;
    let r = system.residuals(pose)?;
    let weighted: f64 = r.iter().map(|e| huber_weight(*e, huber) * e * e).sum();
    let rms_px = (r.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt();
    let sigma2 = weighted / (n - 6) as f64;
    let covariance = h.try_inverse()? * sigma2;
    let block = |at: usize| -> Matrix3<f64> { covariance.fixed_view::<3, 3>(at, at).into_owned() };
    let largest = |m: Matrix3<f64>| SymmetricEigen::new(m).eigenvalues.max().max(0.0).sqrt();
    let center = block(3);
    Some(Spread { rms_px, center, sigma_m: largest(center), sigma_deg: largest(block(0)).to_degrees() })
}

/// The inlier matches alone, as a sub-problem.
struct Inliers<'p, 'a> {
    problem: &'p Problem<'a>,
    matches: Vec<usize>,
}

impl<'p, 'a> Inliers<'p, 'a> {
    fn new(problem: &'p Problem<'a>, inliers: &[bool]) -> Self {
        Inliers { problem, matches: (0..problem.matches.len()).filter(|&i| inliers[i]).collect() }
    }

    /// The inliers' residuals, `None` where one is not finite (the query on a map centre).
    fn residuals(&self, pose: &Pose) -> Option<Vec<f64>> {
        let mut all = Vec::new();
        self.problem.residuals(pose, &mut all);
        let r: Vec<f64> = self.matches.iter().map(|&i| all[i]).collect();
        r.iter().all(|e| e.is_finite()).then_some(r)
    }

    fn cost(&self, pose: &Pose, huber: f64) -> Option<f64> {
        Some(self.residuals(pose)?.iter().map(|e| huber_cost(*e, huber)).sum())
    }

    /// `J^T W J` and `J^T W r` (IRLS weights of Huber's loss), `J` by
    /// central differences in the parameters (rotation vector in radians,
    /// centre step in metres; the difference step scaled by `scale`).
    fn normal_equations(&self, pose: &Pose, huber: f64, scale: f64) -> Option<(Matrix6<f64>, Vector6<f64>)> {
        let r = self.residuals(pose)?;
        let mut columns = Vec::with_capacity(6);
        for k in 0..6 {
            let h = if k < 3 { ROTATION_STEP } else { CENTER_STEP * scale };
            let mut step = Vector6::zeros();
            step[k] = h;
            let plus = self.residuals(&apply(pose, &step))?;
            step[k] = -h;
            let minus = self.residuals(&apply(pose, &step))?;
            columns.push(plus.iter().zip(&minus).map(|(p, m)| (p - m) / (2.0 * h)).collect::<Vec<f64>>());
        }
        let (mut jtj, mut jtr) = (Matrix6::zeros(), Vector6::zeros());
        for (i, e) in r.iter().enumerate() {
            let w = huber_weight(*e, huber);
            let row = Vector6::from_fn(|k, _| columns[k][i]);
            jtj += row * row.transpose() * w;
            jtr += row * (w * e);
        }
        Some((jtj, jtr))
    }
}

/// The pose moved by `step` (rotation vector on the left, then the centre).
fn apply(pose: &Pose, step: &Vector6<f64>) -> Pose {
    let w = Vec3::new(step[0], step[1], step[2]);
    let dc = Vec3::new(step[3], step[4], step[5]);
    Pose::new(Rot::from_scaled_axis(w) * pose.rotation, pose.center + dc)
}

/// The largest distance of a map centre from the query's, at least 1 mm:
/// the centre's difference step and tolerance scale with it.
fn extent(problem: &Problem, pose: &Pose) -> f64 {
    problem.views.iter().map(|v| (v.pose.center - pose.center).norm()).fold(1e-3, f64::max)
}

fn huber_cost(e: f64, k: f64) -> f64 {
    let a = e.abs();
    if a <= k {
        0.5 * e * e
    } else {
        k * a - 0.5 * k * k
    }
}

fn huber_weight(e: f64, k: f64) -> f64 {
    let a = e.abs();
    if a <= k {
        1.0
    } else {
        k / a
    }
}
