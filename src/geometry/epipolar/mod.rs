//! The two-view solver in pure Rust (nalgebra only), so that it builds for
//! every target, the browser's wasm32 among them; kornia-3d's (the native
//! build's, see `twoview.rs`) takes faer and rayon, which do not. The same
//! pipeline as kornia's `TwoViewEstimator` with the 5-point solver, and
//! tested beside it on exact geometry (tests/twoview.rs) and on the same
//! SIFT matches of rendered pairs (tests/geometric_pairs.rs).
//!
//! ```text
//! matches (pixels) ─┬─ RANSAC, 5-point essential matrix (five_point.rs),
//!                   │  Sampson error in pixels, adaptive to p = 0.9999
//!                   └─ RANSAC, 4-point homography (homography.rs), transfer
//!                      error, adaptive to p = 0.99, stops after 200 draws
//!                      without gain, refit on its inliers (which stay)
//!   ─→ H wins iff its inliers > 0.8 x E's (a plane, or no baseline)
//!   ─→ the model's motions (E: 4, H: up to 8), cheirality vote over the
//!      inliers by midpoint depths; runner-up > 0.7 x winner: ambiguous
//!   ─→ LM on the inliers' Sampson errors (refine.rs), then at 0.5 and
//!      0.25 of the threshold while 30 inliers remain (E only)
//!   ─→ x_2 = R x_1 + t, |t| = 1
//! ```

pub mod five_point;
pub mod homography;
pub mod refine;
pub mod sturm;

use crate::rng::SplitMix64;
use nalgebra::{Matrix3, Vector3};
use refine::{fundamental, refine_pose, sampson};

/// Settings; every default is kornia's, so that both solvers answer the
/// same question.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolverOptions {
    /// Inlier threshold on the Sampson error (E) and the transfer error
    /// (H), pixels.
    pub threshold_px: f64,
    /// RANSAC draws at most, for each model.
    pub max_iterations: usize,
    /// Inliers the essential matrix needs.
    pub min_inliers: usize,
    /// H wins model selection when its inliers exceed this share of E's.
    pub homography_ratio: f64,
    /// Points whose rays meet at less than this angle do not vote on
    /// cheirality, degrees.
    pub min_parallax_deg: f64,
    /// Runner-up votes over winner's above which the motion is ambiguous.
    pub ambiguity_max: f64,
    /// LM iterations of the first polish (the annealed ones take half).
    pub lm_iterations: usize,
    pub seed: u64,
}

impl Default for SolverOptions {
    fn default() -> Self {
        SolverOptions {
            threshold_px: 1.0,
            max_iterations: 2000,
            min_inliers: 15,
            homography_ratio: 0.8,
            min_parallax_deg: 1.0,
            ambiguity_max: 0.7,
            lm_iterations: 20,
            seed: 0,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Winner {
    Essential,
    Homography,
}

/// A verified motion `x_2 = R x_1 + t`.
#[derive(Clone, Debug)]
pub struct Motion {
    pub rotation: Matrix3<f64>,
    /// Unit.
    pub translation: Vector3<f64>,
    /// The selected model's RANSAC inliers, one flag per match.
    pub inliers: Vec<bool>,
    pub model: Winner,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolveError {
    /// Fewer than five matches, or mismatched lengths.
    TooFewMatches,
    /// No essential matrix with `min_inliers`, or no motion in front.
    NoModel,
    /// The runner-up motion is almost as well supported.
    Ambiguous,
    /// Singular intrinsics.
    Numerical,
}

/// Estimates the motion of view 2 relative to view 1 from matched pixels
/// (undistorted) and each view's intrinsic matrix.
pub fn solve(x1: &[[f64; 2]], x2: &[[f64; 2]], k1: &Matrix3<f64>, k2: &Matrix3<f64>, o: &SolverOptions) -> Result<Motion, SolveError> {
    if x1.len() != x2.len() || x1.len() < 5 {
        return Err(SolveError::TooFewMatches);
    }
    let (k1_inv, k2_inv) = (k1.try_inverse().ok_or(SolveError::Numerical)?, k2.try_inverse().ok_or(SolveError::Numerical)?);
    let k2_inv_t = k2_inv.transpose();
    let mut rng = SplitMix64(o.seed);
    let essential = ransac_essential(x1, x2, &k1_inv, &k2_inv, o, &mut rng).ok_or(SolveError::NoModel)?;
    // The homography only competes: without one of 4 inliers it loses.
    let homography = ransac_homography(x1, x2, o, &mut rng);
    let use_h = homography.as_ref().is_some_and(|h| h.count as f64 > o.homography_ratio * essential.count as f64);
    let (motions, inliers, model) = match (use_h, homography) {
        (true, Some(h)) => (homography::decompose(&h.model, k1, &k2_inv), h.inliers, Winner::Homography),
        _ => (decompose_essential(&essential.model), essential.inliers, Winner::Essential),
    };
    let bearings = |x: &[[f64; 2]], k_inv: &Matrix3<f64>| x.iter().map(|p| (k_inv * Vector3::new(p[0], p[1], 1.0)).normalize()).collect::<Vec<_>>();
    let (b1, b2) = (bearings(x1, &k1_inv), bearings(x2, &k2_inv));
    let min_sin2 = o.min_parallax_deg.to_radians().sin().powi(2);
    let votes: Vec<usize> = motions.iter().map(|(r, t)| cheirality_votes(&b1, &b2, &inliers, r, t, min_sin2)).collect();
    let (best, second) = best_two(&votes);
    let Some(best) = best.filter(|&i| votes[i] >= 1) else { return Err(SolveError::NoModel) };
    if votes[best] > 0 && second as f64 / votes[best] as f64 > o.ambiguity_max {
        return Err(SolveError::Ambiguous);
    }
    let (r, t) = motions[best];
    let (r, t) = polish(r, t, x1, x2, &inliers, &k1_inv, &k2_inv_t, model, o);
    Ok(Motion { rotation: r, translation: t, inliers, model })
}

/// The best-supported model of a RANSAC.
struct Consensus {
    model: Matrix3<f64>,
    inliers: Vec<bool>,
    count: usize,
    /// The inliers' summed squared error: the tie-break.
    error_sq: f64,
}

/// Whether a model with `count` inliers of summed squared error `error_sq`
/// beats `best`: more inliers, or as many with less error.
fn beats(count: usize, error_sq: f64, best: Option<&Consensus>) -> bool {
    best.is_none_or(|b| count > b.count || (count == b.count && error_sq < b.error_sq))
}

/// The matches flagged in `flags`, as two lists.
fn flagged(x1: &[[f64; 2]], x2: &[[f64; 2]], flags: &[bool]) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    x1.iter().zip(x2).zip(flags).filter(|(_, &f)| f).map(|((a, b), _)| (*a, *b)).unzip()
}

/// `k` distinct indices below `n`.
fn draw<const K: usize>(rng: &mut SplitMix64, n: usize) -> [usize; K] {
    let mut out = [0usize; K];
    let mut filled = 0;
    while filled < K {
        let i = (rng.uniform() * n as f64) as usize % n;
        if !out[..filled].contains(&i) {
            out[filled] = i;
            filled += 1;
        }
    }
    out
}

/// Draws that give an all-inlier sample of size `s` with confidence `p`
/// at inlier ratio `w`, capped by `cap` and never below `done`.
fn adaptive_cap(w: f64, s: i32, p: f64, cap: usize, done: usize) -> usize {
    let denominator = (1.0 - w.powi(s)).ln();
    if denominator >= -1e-12 {
        return cap;
    }
    let need = ((1.0 - p).ln() / denominator).ceil();
    if need.is_finite() && need >= 0.0 {
        (need as usize).min(cap).max(done)
    } else {
        cap
    }
}

/// RANSAC's confidence for the essential matrix (kornia's: E is fragile
/// at low parallax).
pub const ESSENTIAL_CONFIDENCE: f64 = 0.9999;

/// The draws of the essential RANSAC over `n` matches: the adaptive
/// bound at the lowest inlier ratio an accepted model may have
/// (`min_inliers / n`), at most `max_iterations`.
///
/// Why: a model with at least `min_inliers` inliers, if there is one, gives
/// an all-inlier sample within this many draws with the confidence the
/// adaptive stop already trusts; and once one is found the adaptive bound
/// (its own ratio, at least `min_inliers / n`) is at most this, so the
/// draws, the model and the inliers are those of the uncapped run. What
/// changes is the pair with no such model: a wrong candidate with 15-40
/// matches used to draw `max_iterations` (2000) times, and those were most
/// of a hybrid frame's RANSAC time (on `pairloc bench`'s room, 525 of 690
/// pairs, 76 % of it); 20 matches now stop after 34 draws, 40 after 1238.
pub fn essential_draws(n: usize, min_inliers: usize, max_iterations: usize) -> usize {
    if n == 0 {
        return max_iterations;
    }
    adaptive_cap((min_inliers.max(5) as f64 / n as f64).min(1.0), 5, ESSENTIAL_CONFIDENCE, max_iterations, 0).max(1)
}

/// Inlier flags, their count and summed squared error of one model.
fn score(errors_sq: impl Iterator<Item = f64>, threshold_sq: f64, inliers: &mut [bool]) -> (usize, f64) {
    let (mut count, mut sum) = (0, 0.0);
    for (flag, e) in inliers.iter_mut().zip(errors_sq) {
        *flag = e < threshold_sq;
        if *flag {
            count += 1;
            sum += e;
        }
    }
    (count, sum)
}

fn ransac_essential(x1: &[[f64; 2]], x2: &[[f64; 2]], k1_inv: &Matrix3<f64>, k2_inv: &Matrix3<f64>, o: &SolverOptions, rng: &mut SplitMix64) -> Option<Consensus> {
    let n = x1.len();
    let normalise = |x: &[f64; 2], k_inv: &Matrix3<f64>| {
        let h = k_inv * Vector3::new(x[0], x[1], 1.0);
        [h.x / h.z, h.y / h.z]
    };
    let q1: Vec<[f64; 2]> = x1.iter().map(|p| normalise(p, k1_inv)).collect();
    let q2: Vec<[f64; 2]> = x2.iter().map(|p| normalise(p, k2_inv)).collect();
    let (k1_inv_m, k2_inv_t) = (*k1_inv, k2_inv.transpose());
    let threshold_sq = o.threshold_px * o.threshold_px;
    let mut best: Option<Consensus> = None;
    let mut flags = vec![false; n];
    let draws = essential_draws(n, o.min_inliers, o.max_iterations);
    let (mut cap, mut iteration) = (draws, 0);
    while iteration < cap {
        iteration += 1;
        let sample = draw::<5>(rng, n);
        let (s1, s2) = (sample.map(|i| q1[i]), sample.map(|i| q2[i]));
        let mut improved = false;
        for e in five_point::essential_matrices(&s1, &s2) {
            let f = k2_inv_t * e * k1_inv_m;
            let (count, sum) = score(x1.iter().zip(x2).map(|(a, b)| sampson(&f, a, b).powi(2)), threshold_sq, &mut flags);
            if beats(count, sum, best.as_ref()) {
                best = Some(Consensus { model: e, inliers: flags.clone(), count, error_sq: sum });
                improved = true;
            }
        }
        if improved {
            let count = best.as_ref().map_or(0, |b| b.count);
            if count == n {
                break;
            }
            cap = adaptive_cap(count as f64 / n as f64, 5, ESSENTIAL_CONFIDENCE, draws, iteration);
        }
    }
    best.filter(|c| c.count >= o.min_inliers)
}

fn ransac_homography(x1: &[[f64; 2]], x2: &[[f64; 2]], o: &SolverOptions, rng: &mut SplitMix64) -> Option<Consensus> {
    const STAGNATION: usize = 200;
    let n = x1.len();
    if n < 4 {
        return None;
    }
    let threshold_sq = o.threshold_px * o.threshold_px;
    let errors = |h: Matrix3<f64>| x1.iter().zip(x2).map(move |(a, b)| homography::transfer_error_sq(&h, a, b));
    let mut best: Option<Consensus> = None;
    let mut flags = vec![false; n];
    let (mut cap, mut iteration, mut last_gain) = (o.max_iterations, 0, 0);
    while iteration < cap && iteration - last_gain < STAGNATION {
        iteration += 1;
        let sample = draw::<4>(rng, n);
        let (s1, s2) = (sample.map(|i| x1[i]), sample.map(|i| x2[i]));
        if homography::sample_is_degenerate(&s1, &s2) {
            continue;
        }
        let Some(h) = homography::minimal(&s1, &s2) else { continue };
        let (count, sum) = score(errors(h), threshold_sq, &mut flags);
        if beats(count, sum, best.as_ref()) {
            best = Some(Consensus { model: h, inliers: flags.clone(), count, error_sq: sum });
            last_gain = iteration;
            cap = adaptive_cap(count as f64 / n as f64, 4, 0.99, o.max_iterations, iteration);
        }
    }
    let best = best?;
    // Refit by least squares on the inliers; kept where it fits them with
    // less error. The inliers stay RANSAC's (as kornia's): H only competes
    // in model selection against E's RANSAC inliers, and re-scoring the
    // refit over every match would hand it inliers E's count never had the
    // chance of (in a room, points near a wall's plane), so H would win
    // pairs with a usable baseline, whose H decompositions then tie (the
    // 200-image room: 10 of 100 queries fell back to the head).
    let (p1, p2) = flagged(x1, x2, &best.inliers);
    let inlier_error = |h: &Matrix3<f64>| p1.iter().zip(&p2).map(|(a, b)| homography::transfer_error_sq(h, a, b)).sum::<f64>();
    let refit = homography::dlt(&p1, &p2).map(|h| (inlier_error(&h), h)).filter(|(error_sq, _)| *error_sq < best.error_sq);
    let best = match refit {
        Some((error_sq, model)) => Consensus { error_sq, model, ..best },
        None => best,
    };
    (best.count >= 4).then_some(best)
}

/// E's four motions: `R = U W V^T` or `U W^T V^T`, `t = +-u_3`.
pub fn decompose_essential(e: &Matrix3<f64>) -> Vec<(Matrix3<f64>, Vector3<f64>)> {
    let svd = e.svd(true, true);
    let (Some(mut u), Some(mut v_t)) = (svd.u, svd.v_t) else { return Vec::new() };
    let smallest = (0..3).min_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j])).unwrap_or(2);
    // The null direction last, so that W's rotation is about it.
    if smallest != 2 {
        u.swap_columns(smallest, 2);
        v_t.swap_rows(smallest, 2);
    }
    if u.determinant() < 0.0 {
        u = -u;
    }
    if v_t.determinant() < 0.0 {
        v_t = -v_t;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let t: Vector3<f64> = u.column(2).into();
    let (r1, r2) = (u * w * v_t, u * w.transpose() * v_t);
    vec![(r1, t), (r1, -t), (r2, t), (r2, -t)]
}

/// Inliers whose two rays, triangulated by their closest points, lie in
/// front of both cameras; rays closer than the parallax floor abstain.
fn cheirality_votes(b1: &[Vector3<f64>], b2: &[Vector3<f64>], inliers: &[bool], r: &Matrix3<f64>, t: &Vector3<f64>, min_sin2: f64) -> usize {
    // In view 1's frame: camera 2 sits at c = -R^T t, its ray is R^T b2.
    let r_t = r.transpose();
    let c = -(r_t * t);
    let mut count = 0;
    for ((d1, b), _) in b1.iter().zip(b2).zip(inliers).filter(|(_, &f)| f) {
        let d2 = r_t * b;
        let cos = d1.dot(&d2);
        let sin2 = 1.0 - cos * cos;
        if sin2 < min_sin2 {
            continue;
        }
        // Closest points s1 d1 and c + s2 d2 of the two rays.
        let (p, q) = (d1.dot(&c), d2.dot(&c));
        let s1 = (p - cos * q) / sin2;
        let s2 = (cos * p - q) / sin2;
        if s1 > 1e-8 && s2 > 1e-8 {
            count += 1;
        }
    }
    count
}

/// Index of the highest count, and the runner-up's count.
fn best_two(votes: &[usize]) -> (Option<usize>, usize) {
    let mut best: Option<usize> = None;
    let mut second = 0;
    for (i, &v) in votes.iter().enumerate() {
        match best {
            Some(b) if v <= votes[b] => second = second.max(v),
            _ => {
                if let Some(b) = best {
                    second = second.max(votes[b]);
                }
                best = Some(i);
            }
        }
    }
    (best, second)
}

/// LM on the inliers, then annealed at tighter thresholds (E only).
#[allow(clippy::too_many_arguments)]
fn polish(r: Matrix3<f64>, t: Vector3<f64>, x1: &[[f64; 2]], x2: &[[f64; 2]], inliers: &[bool], k1_inv: &Matrix3<f64>, k2_inv_t: &Matrix3<f64>, model: Winner, o: &SolverOptions) -> (Matrix3<f64>, Vector3<f64>) {
    const ANNEAL: [f64; 2] = [0.5, 0.25];
    const ANNEAL_MIN_INLIERS: usize = 30;
    let (p1, p2) = flagged(x1, x2, inliers);
    if p1.len() < 6 {
        return (r, t);
    }
    let (mut r, mut t) = refine_pose(r, t, &p1, &p2, k1_inv, k2_inv_t, o.lm_iterations);
    if model == Winner::Homography {
        return (r, t);
    }
    for scale in ANNEAL {
        let limit = o.threshold_px * scale;
        let f = fundamental(&r, &t, k1_inv, k2_inv_t);
        let (q1, q2): (Vec<[f64; 2]>, Vec<[f64; 2]>) = p1.iter().zip(&p2).filter(|(a, b)| sampson(&f, a, b).abs() < limit).map(|(a, b)| (*a, *b)).unzip();
        if q1.len() < ANNEAL_MIN_INLIERS {
            break;
        }
        (r, t) = refine_pose(r, t, &q1, &q2, k1_inv, k2_inv_t, (o.lm_iterations / 2).max(3));
    }
    (r, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bound is the textbook count log(1 - p) / log(1 - w^5) at the
    /// lowest acceptable ratio, and never binds a run that found a model
    /// RANSAC accepts: at every ratio from min_inliers / n up, the adaptive
    /// stop is at most the bound.
    #[test]
    fn essential_draws_bound_every_acceptable_run() {
        let textbook = |w: f64| ((1.0f64 - ESSENTIAL_CONFIDENCE).ln() / (1.0 - w.powi(5)).ln()).ceil() as usize;
        assert_eq!(essential_draws(20, 15, 2000), textbook(0.75));
        assert_eq!(essential_draws(20, 15, 2000), 34);
        assert_eq!(essential_draws(40, 15, 2000), 1238);
        assert_eq!(essential_draws(40, 15, 2000), textbook(0.375));
        assert_eq!(essential_draws(300, 15, 2000), 2000, "many matches: max_iterations binds first");
        assert_eq!(essential_draws(15, 15, 2000), 1, "every match must be an inlier: one draw");
        assert_eq!(essential_draws(0, 15, 2000), 2000);
        for n in 15..400 {
            let draws = essential_draws(n, 15, 2000);
            assert!((1..=2000).contains(&draws));
            for count in 15..=n {
                let adaptive = adaptive_cap(count as f64 / n as f64, 5, ESSENTIAL_CONFIDENCE, 2000, 0);
                assert!(adaptive <= draws, "n {n}, count {count}: adaptive {adaptive} > bound {draws}");
            }
        }
    }
}
