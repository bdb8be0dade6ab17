//! The query's pose from every match of every verified map image, the map
//! poses fixed: the stage after verification, before (and in place of)
//! the paper's fusion of one direction per pair.
//!
//! ```text
//! verified pairs (rotation consensus kept) ─→ inlier matches, normalised coordinates
//!   rotation R: fusion's (L1 average of the pairs' R_map dR), held for the start
//!   ─→ linear centre in RANSAC (linear.rs): each match says C - C_i lies in
//!      the plane of its two world bearings, n · C = n · C_i; samples of
//!      3 matches from >= 2 map images, scored by Sampson error (px) with
//!      cheirality; fusion's centre competes as one more hypothesis
//!   ─→ R and C together by Levenberg-Marquardt on Huber-weighted Sampson
//!      errors of the inliers (refine.rs); inliers again, refined again
//!   ─→ pose, inliers, map images behind it, covariance of C and R
//! ```
//!
//! Why not one ray per pair: a pair of nearby views gives its baseline
//! direction to degrees (measured: 4 deg median, 28 deg at the 90th
//! percentile on true nearest neighbours) while its rotation is right to
//! 0.1 deg; hundreds of matches over several map images fix the centre
//! far better than five directions do.
//!
//! What it will not do: with matches of a single map image, or map centres
//! and query on one line, the centre is not determined (scale, or a
//! position along the line): [`Unsolved`] says which, and the caller keeps
//! fusion's answer (rotation, and the fallback's centre), never a made-up
//! position.

mod linear;
mod refine;

use crate::geometry::{Pose, Rot, Vec3};
use nalgebra::Matrix3;

/// One match between a map image and the query, in normalised camera
/// coordinates (`K^-1 [x, y, 1]`, undistorted) of each.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    pub map: [f64; 2],
    pub query: [f64; 2],
}

/// A verified map image: its camera-to-world pose and its matches with the query.
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    pub pose: Pose,
    pub matches: Vec<Correspondence>,
}

/// Settings of the solve, each default justified.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolveOptions {
    /// Sampson error (pixels of the query) under which a match is an
    /// inlier: 2 px, twice the two-view RANSAC's 1 px, because the map
    /// poses carry their own error into every constraint here.
    pub threshold_px: f64,
    /// RANSAC samples of the linear centre at most (adaptive below it, at
    /// 99.9 % confidence). 3-match samples with half the matches right
    /// need 50; 300 covers an inlier share down to 28 %.
    pub max_iterations: usize,
    /// A map image counts towards the pose with this many inlier matches
    /// at the final pose (the two-view check asked 15 of its own model).
    pub min_view_inliers: usize,
    /// Map images with `min_view_inliers` needed for a centre: one image
    /// fixes its baseline's direction, not its length.
    pub min_views: usize,
    /// A map image counts only where the median angle between its inliers'
    /// two world bearings reaches this (degrees): a view from the query's
    /// own centre (pure rotation) says nothing of the centre. 1 degree, as
    /// the two-view check's `min_parallax_deg`.
    pub min_parallax_deg: f64,
    /// Smallest eigenvalue over the trace of the inliers' plane normals'
    /// scatter (`sum n n^T`) under which the centre is undetermined along
    /// an axis: 1e-4 is the scatter of two map images whose baselines
    /// differ by about half a degree.
    pub min_conditioning: f64,
    /// Levenberg-Marquardt iterations per round at most (it converges in
    /// 5-10 from the linear start).
    pub max_refine_iterations: usize,
    /// RANSAC's seed: the same inputs give the same pose.
    pub seed: u64,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            threshold_px: 2.0,
            max_iterations: 300,
            min_view_inliers: 10,
            min_views: 2,
            min_parallax_deg: 1.0,
            min_conditioning: 1e-4,
            max_refine_iterations: 30,
            seed: 0,
        }
    }
}

/// The solved pose and what stands behind it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Solved {
    pub pose: Pose,
    /// Inlier matches at the final pose, over all map images.
    pub inliers: usize,
    /// Map images with `min_view_inliers` inliers or more and parallax.
    pub views: usize,
    /// RMS Sampson error of the inliers, pixels.
    pub rms_px: f64,
    /// Covariance of the centre (m^2): `sigma^2 (J^T W J)^-1`, its centre block.
    pub center_covariance: Matrix3<f64>,
    /// Square root of the largest eigenvalue of `center_covariance`, metres.
    pub sigma_m: f64,
    /// The same for the rotation block, degrees.
    pub sigma_deg: f64,
}

/// Why there is no solved pose; the caller keeps fusion's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unsolved {
    /// Fewer than `min_views` map images with enough inliers.
    TooFewViews,
    /// The matches leave the centre undetermined along some axis
    /// (collinear centres, one image's baseline only).
    Degenerate,
    /// Non-finite input or a singular system.
    Numerical,
}

impl Unsolved {
    pub fn name(&self) -> &'static str {
        match self {
            Unsolved::TooFewViews => "too_few_views",
            Unsolved::Degenerate => "degenerate",
            Unsolved::Numerical => "numerical",
        }
    }
}

/// The query's pose from `views`, starting at `rotation` (fusion's) and,
/// as one more RANSAC hypothesis, `center` (fusion's); `focal_px` turns
/// normalised errors into the query's pixels.
pub fn solve(views: &[View], rotation: Rot, center: Option<Vec3>, focal_px: f64, options: &SolveOptions) -> Result<Solved, Unsolved> {
    let problem = Problem::new(views, focal_px).ok_or(Unsolved::Numerical)?;
    let all = vec![true; problem.matches.len()];
    if problem.views_with_inliers(&rotation, &all, options) < options.min_views {
        return Err(Unsolved::TooFewViews);
    }
    let start = linear::ransac_center(&problem, &rotation, center, options)?;
    let mut pose = Pose::new(rotation, start.center);
    let mut inliers = start.inliers;
    let mut threshold = options.threshold_px;
    // Refine on the inliers, take the inliers of the refined pose at a
    // threshold the residuals themselves suggest, until they settle.
    for _ in 0..MAX_ROUNDS {
        pose = refine::refine(&problem, &pose, &inliers, threshold, options.max_refine_iterations)?;
        threshold = adaptive_threshold(&problem, &pose, &inliers, options.threshold_px);
        let again = problem.inliers(&pose, threshold);
        if again == inliers {
            break;
        }
        inliers = again;
    }
    let views = problem.views_with_inliers(&pose.rotation, &inliers, options);
    if views < options.min_views {
        return Err(Unsolved::TooFewViews);
    }
    if linear::conditioning(&problem, &pose.rotation, &inliers) < options.min_conditioning {
        return Err(Unsolved::Degenerate);
    }
    let spread = refine::covariance(&problem, &pose, &inliers, threshold).ok_or(Unsolved::Numerical)?;
    Ok(Solved {
        pose,
        inliers: inliers.iter().filter(|&&b| b).count(),
        views,
        rms_px: spread.rms_px,
        center_covariance: spread.center,
        sigma_m: spread.sigma_m,
        sigma_deg: spread.sigma_deg,
    })
}

/// The matches of `view` that `pose` explains (Sampson error under
/// `threshold_px`, in front of both cameras): which map images a solved
/// pose stands on, and which it leaves out.
pub fn view_inliers(view: &View, pose: &Pose, focal_px: f64, threshold_px: f64) -> usize {
    match Problem::new(std::slice::from_ref(view), focal_px) {
        Some(p) => p.inliers(pose, threshold_px).iter().filter(|&&b| b).count(),
        None => 0,
    }
}

/// Refine-and-reclassify rounds at most (two or three settle it).
const MAX_ROUNDS: usize = 4;
/// Inliers lie within this many robust standard deviations of the
/// residuals (1.4826 MAD): 3 keeps 99.7 % of Gaussian errors.
const INLIER_SIGMAS: f64 = 3.0;
/// The adaptive threshold's floor (pixels): exact data has residuals of
/// 1e-12 px, and an outlier that lands within this of its epipolar line
/// costs nothing measurable.
const MIN_THRESHOLD_PX: f64 = 1e-6;

/// `INLIER_SIGMAS` robust sigmas of the inliers' residuals at `pose`,
/// within `[MIN_THRESHOLD_PX, ceiling]`: where the matches are cleaner than
/// the ceiling assumes, the outliers that happen to land near their
/// epipolar lines leave the fit.
fn adaptive_threshold(problem: &Problem, pose: &Pose, inliers: &[bool], ceiling: f64) -> f64 {
    let mut r = Vec::new();
    problem.residuals(pose, &mut r);
    let kept: Vec<f64> = r.iter().zip(inliers).filter(|(_, &b)| b).map(|(e, _)| e.abs()).filter(|e| e.is_finite()).collect();
    if kept.is_empty() {
        return ceiling;
    }
    (INLIER_SIGMAS * 1.4826 * median(kept)).clamp(MIN_THRESHOLD_PX, ceiling)
}

/// Every match as the solver reads it: the map image it belongs to and
/// both bearings (map's in the world frame, query's in its camera's).
struct Problem<'a> {
    views: &'a [View],
    matches: Vec<Match>,
    focal_px: f64,
}

#[derive(Clone, Copy)]
struct Match {
    /// Index into `Problem::views`.
    view: usize,
    /// `R_i [x, y, 1]`: the map ray in the world frame.
    map_world: Vec3,
    /// `[x, y, 1]` in the map camera and in the query camera.
    map_cam: Vec3,
    query_cam: Vec3,
}

impl<'a> Problem<'a> {
    fn new(views: &'a [View], focal_px: f64) -> Option<Self> {
        if !(focal_px.is_finite() && focal_px > 0.0) {
            return None;
        }
        let mut matches = Vec::new();
        for (v, view) in views.iter().enumerate() {
            let finite = view.pose.center.iter().chain(view.pose.rotation.coords.iter()).all(|x| x.is_finite());
            if !finite {
                return None;
            }
            for m in &view.matches {
                if !m.map.iter().chain(&m.query).all(|x| x.is_finite()) {
                    return None;
                }
                let map_cam = Vec3::new(m.map[0], m.map[1], 1.0);
                matches.push(Match { view: v, map_world: view.pose.rotation * map_cam, map_cam, query_cam: Vec3::new(m.query[0], m.query[1], 1.0) });
            }
        }
        Some(Problem { views, matches, focal_px })
    }

    /// Map images with `min_view_inliers` of `inliers` whose median
    /// parallax at the query's `rotation` reaches `min_parallax_deg`.
    fn views_with_inliers(&self, rotation: &Rot, inliers: &[bool], options: &SolveOptions) -> usize {
        let mut parallax: Vec<Vec<f64>> = vec![Vec::new(); self.views.len()];
        for (m, _) in self.matches.iter().zip(inliers).filter(|(_, &b)| b) {
            let d = rotation * m.query_cam;
            parallax[m.view].push(m.map_world.angle(&d).to_degrees());
        }
        parallax.into_iter().filter(|p| p.len() >= options.min_view_inliers.max(1) && median(p.clone()) >= options.min_parallax_deg).count()
    }

    /// Signed Sampson error of every match at `pose`, query pixels
    /// (`f64::INFINITY` where the query centre sits on the map image's).
    fn residuals(&self, pose: &Pose, out: &mut Vec<f64>) {
        let essentials: Vec<Option<Matrix3<f64>>> = self.views.iter().map(|v| essential(&v.pose, pose)).collect();
        out.clear();
        out.extend(self.matches.iter().map(|m| match &essentials[m.view] {
            Some(e) => sampson(e, &m.map_cam, &m.query_cam) * self.focal_px,
            None => f64::INFINITY,
        }));
    }

    /// Matches under `threshold_px` whose rays meet in front of both cameras.
    fn inliers(&self, pose: &Pose, threshold_px: f64) -> Vec<bool> {
        let mut r = Vec::new();
        self.residuals(pose, &mut r);
        self.matches.iter().zip(&r).map(|(m, e)| e.abs() < threshold_px && self.in_front(m, pose)).collect()
    }

    /// Do the map ray and the query ray meet in front of both cameras?
    /// Near-parallel rays (a far point) carry no depth: they pass.
    fn in_front(&self, m: &Match, pose: &Pose) -> bool {
        let origin = self.views[m.view].pose.center;
        let (b, d) = (m.map_world, pose.rotation * m.query_cam);
        let w = origin - pose.center;
        let (bb, bd, dd, bw, dw) = (b.dot(&b), b.dot(&d), d.dot(&d), b.dot(&w), d.dot(&w));
        let denom = bb * dd - bd * bd;
        if denom <= 1e-12 * bb * dd {
            return true;
        }
        // Closest points origin + s b and C + u d.
        let s = (bd * dw - dd * bw) / denom;
        let u = (bb * dw - bd * bw) / denom;
        s > 0.0 && u > 0.0
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// `E` with `x_query^T E x_map = 0` for the query at `query` and the map
/// image at `map` (unit translation); `None` where the centres coincide.
fn essential(map: &Pose, query: &Pose) -> Option<Matrix3<f64>> {
    let rq_t = query.rotation.inverse().to_rotation_matrix();
    let relative = rq_t * map.rotation.to_rotation_matrix();
    let t = rq_t * (map.center - query.center);
    let n = t.norm();
    if !(n > 1e-12) {
        return None;
    }
    Some((t / n).cross_matrix() * relative.matrix())
}

/// Sampson's first-order distance of `(x1, x2)` to `x2^T E x1 = 0`, signed,
/// in the units of the homogeneous coordinates.
fn sampson(e: &Matrix3<f64>, x1: &Vec3, x2: &Vec3) -> f64 {
    let ex1 = e * x1;
    let etx2 = e.transpose() * x2;
    let num = x2.dot(&ex1);
    let den = ex1.x * ex1.x + ex1.y * ex1.y + etx2.x * etx2.x + etx2.y * etx2.y;
    if den <= 0.0 {
        return if num == 0.0 { 0.0 } else { f64::INFINITY };
    }
    num / den.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampson_is_zero_on_true_matches_and_grows_off_them() {
        let map = Pose::new(Rot::from_euler_angles(0.1, 0.2, -0.1), Vec3::new(0.0, 0.0, 0.0));
        let query = Pose::new(Rot::from_euler_angles(-0.05, 0.15, 0.0), Vec3::new(0.5, 0.1, 0.2));
        let x = Vec3::new(0.3, -0.2, 4.0);
        let see = |p: &Pose| {
            let c = p.rotation.inverse() * (x - p.center);
            Vec3::new(c.x / c.z, c.y / c.z, 1.0)
        };
        let e = essential(&map, &query).unwrap();
        assert!(sampson(&e, &see(&map), &see(&query)).abs() < 1e-12);
        let off = see(&query) + Vec3::new(0.0, 0.01, 0.0);
        assert!(sampson(&e, &see(&map), &off).abs() > 1e-3);
        assert!(essential(&map, &Pose::new(query.rotation, map.center)).is_none());
    }
}
