//! Relative pose of a (map image, query) pair from matched keypoints.
//!
//! ```text
//! matches (pixels, undistorted) ─┬─ 5-point essential matrix in RANSAC (Nistér; kornia-3d,
//!                                │  or the pure-Rust epipolar.rs: `Solver`)
//!                                └─ 4-point homography in RANSAC (model selection)
//!   ─→ E wins unless H explains > 0.8 of its inliers (plane or pure rotation)
//!   ─→ cheirality vote of E's four decompositions, LM refinement on Sampson errors
//!   ─→ x_query = R x_map + t (unit t)
//!   ─→ pairloc's conventions: dR = R^T; direction of C_query - C_map = R_map (-R^T t)
//! ```
//!
//! What the data supports decides what comes out: enough inliers of an
//! essential matrix with parallax give a rotation and a direction; a
//! homography (planar scene, or no baseline) or parallax under
//! `min_parallax_deg` gives a rotation only; too few matches or inliers,
//! or an ambiguous decomposition, give nothing.

use super::camera::Intrinsics;
use super::epipolar::{self, SolveError, SolverOptions, Winner};
use super::{Pose, Rot, Vec3};
#[cfg(not(target_arch = "wasm32"))]
use kornia_3d::pose::{EssentialNister5ptSolver, RansacParams, TwoViewError, TwoViewEstimator, TwoViewModel};
#[cfg(not(target_arch = "wasm32"))]
use kornia_algebra::{Mat3F64, Vec2F64};
use nalgebra::{Matrix3, Rotation3};

/// Which implementation of the same pipeline runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Solver {
    /// kornia-3d's `TwoViewEstimator` (native builds only).
    Kornia,
    /// `geometry::epipolar`, nalgebra only: every target, the browser's too.
    PureRust,
}

impl Solver {
    /// The pure-Rust solver, on every target. It answers as kornia's does
    /// (the 200-image rendered room, 100 queries, hybrid: 80/81/81 % within
    /// 2/5/10 cm against kornia's 78/82/84 in the same hour, 90 and 92
    /// solved over all matches) in a quarter of the time (its 5-point
    /// solver 10.6 against 36.5 us a sample; RANSAC 11.8 against 43.5 ms a
    /// frame), and the browser runs the same one. kornia-3d's stays the
    /// reference the tests hold it to (`--two-view kornia`).
    pub const DEFAULT: Self = Solver::PureRust;

    /// `kornia` or `rust` (the CLI's `--two-view`).
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "kornia" => Some(Solver::Kornia),
            "rust" => Some(Solver::PureRust),
            _ => None,
        }
    }
}

/// RANSAC and acceptance settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TwoViewOptions {
    /// Sampson error threshold, pixels (kornia's and OpenCV's 1 px default:
    /// SIFT keypoints are sub-pixel; a 2 px threshold let repeated textures
    /// in).
    pub threshold_px: f64,
    /// RANSAC iterations at most (adaptive below it; kornia's default). The
    /// essential RANSAC stops sooner where no model it could accept is
    /// left to find ([`epipolar::essential_draws`]: the same results).
    pub max_iterations: usize,
    /// Inliers an accepted model needs. 15 (kornia's default): five
    /// correspondences fix E, the rest must agree to trust it.
    pub min_inliers: usize,
    /// Median angle between inlier bearings under which the baseline is
    /// too short for a direction: 1 degree (kornia's triangulation default).
    pub min_parallax_deg: f64,
    /// RANSAC's seed: the same inputs always give the same pose.
    pub seed: u64,
    /// The implementation ([`Solver::DEFAULT`]).
    pub solver: Solver,
}

impl Default for TwoViewOptions {
    fn default() -> Self {
        TwoViewOptions { threshold_px: 1.0, max_iterations: 2000, min_inliers: 15, min_parallax_deg: 1.0, seed: 0, solver: Solver::DEFAULT }
    }
}

/// A verified relative pose in pairloc's conventions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativeGeometry {
    /// `dR = R_map^T R_query`.
    pub rotation: Rot,
    /// Unit direction of `C_query - C_map` in the MAP CAMERA's frame;
    /// `None` where the data gives a rotation only.
    pub direction_in_map: Option<Vec3>,
    /// Inliers of the selected model.
    pub inliers: usize,
    /// Median angle between inlier bearings, degrees.
    pub parallax_deg: f64,
    /// Which model won: an essential matrix or a homography.
    pub model: Model,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Model {
    Essential,
    Homography,
}

impl RelativeGeometry {
    /// `C_query - C_map` direction in the world frame, given the map image's pose.
    pub fn world_direction(&self, map: &Pose) -> Option<Vec3> {
        self.direction_in_map.map(|d| map.rotation * d)
    }
}

/// Why a pair gave no pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rejection {
    /// Fewer matches than `min_inliers`.
    TooFewMatches,
    /// No model with `min_inliers` inliers.
    NoModel,
    /// Two decompositions of E are almost equally supported.
    Ambiguous,
    /// Non-finite input or a failed decomposition.
    Numerical,
    /// kornia's solver in a build without it (the browser's: see
    /// Cargo.toml; `TwoView::new` takes the pure-Rust one there).
    Unavailable,
}

impl Rejection {
    pub fn name(&self) -> &'static str {
        match self {
            Rejection::TooFewMatches => "too_few_matches",
            Rejection::NoModel => "no_model",
            Rejection::Ambiguous => "ambiguous",
            Rejection::Numerical => "numerical",
            Rejection::Unavailable => "unavailable",
        }
    }
}

/// A reusable estimator: the options; kornia's estimator is built per pair
/// (`kornia_estimator`), its essential RANSAC's draws depending
/// on the match count.
pub struct TwoView {
    options: TwoViewOptions,
}

/// A motion `x_query = R x_map + t` with its inliers, from either solver.
struct Found {
    r: Matrix3<f64>,
    t: Vec3,
    inliers: Vec<bool>,
    model: Model,
}

impl TwoView {
    /// The solver `options` name; the pure-Rust one in a browser, where
    /// kornia-3d does not build.
    pub fn new(options: TwoViewOptions) -> Self {
        let solver = if cfg!(target_arch = "wasm32") { Solver::PureRust } else { options.solver };
        TwoView { options: TwoViewOptions { solver, ..options } }
    }

    /// kornia's estimator for `n` matches: the essential RANSAC draws at
    /// most [`epipolar::essential_draws`] (the same bound as the pure-Rust
    /// solver's), the homography's RANSAC as configured.
    #[cfg(not(target_arch = "wasm32"))]
    fn kornia_estimator(&self, n: usize) -> TwoViewEstimator {
        let o = &self.options;
        let ransac = RansacParams {
            max_iterations: o.max_iterations,
            threshold: o.threshold_px,
            min_inliers: o.min_inliers,
            random_seed: Some(o.seed),
            refit: false,
        };
        let essential = RansacParams { max_iterations: epipolar::essential_draws(n, o.min_inliers, o.max_iterations), ..ransac };
        TwoViewEstimator::builder()
            .epipolar_solver(EssentialNister5ptSolver { ransac: essential })
            // The homography only competes in model selection; kornia fails
            // the whole estimate when its RANSAC falls short of min_inliers,
            // so it takes its minimal sample (4) and loses the vote instead.
            .homography_ransac(RansacParams { refit: true, min_inliers: 4, ..ransac })
            .build()
    }

    pub fn options(&self) -> TwoViewOptions {
        self.options
    }

    /// The pose of the query (view 2) relative to the map image (view 1)
    /// from matched pixel positions (undistorted).
    pub fn estimate(
        &self,
        map_points: &[[f64; 2]],
        query_points: &[[f64; 2]],
        map_camera: &Intrinsics,
        query_camera: &Intrinsics,
    ) -> Result<RelativeGeometry, Rejection> {
        self.estimate_with_inliers(map_points, query_points, map_camera, query_camera).map(|(g, _)| g)
    }

    /// [`TwoView::estimate`], and which matches are inliers of the selected
    /// model (one flag per match): the matches the multi-view solve reads.
    pub fn estimate_with_inliers(
        &self,
        map_points: &[[f64; 2]],
        query_points: &[[f64; 2]],
        map_camera: &Intrinsics,
        query_camera: &Intrinsics,
    ) -> Result<(RelativeGeometry, Vec<bool>), Rejection> {
        if map_points.len() != query_points.len() || map_points.len() < self.options.min_inliers.max(5) {
            return Err(Rejection::TooFewMatches);
        }
        let all_finite = map_points.iter().chain(query_points).flatten().all(|v| v.is_finite());
        if !all_finite || !map_camera.is_valid() || !query_camera.is_valid() {
            return Err(Rejection::Numerical);
        }
        let found = match self.options.solver {
            Solver::PureRust => self.solve_pure(map_points, query_points, map_camera, query_camera)?,
            Solver::Kornia => self.solve_kornia(map_points, query_points, map_camera, query_camera)?,
        };
        self.conventions(found, map_points, query_points, map_camera, query_camera)
    }

    /// The pure-Rust pipeline (geometry::epipolar), on checked input.
    fn solve_pure(&self, map_points: &[[f64; 2]], query_points: &[[f64; 2]], map_camera: &Intrinsics, query_camera: &Intrinsics) -> Result<Found, Rejection> {
        let o = &self.options;
        let options = SolverOptions { threshold_px: o.threshold_px, max_iterations: o.max_iterations, min_inliers: o.min_inliers, seed: o.seed, ..SolverOptions::default() };
        let motion = epipolar::solve(map_points, query_points, &map_camera.matrix(), &query_camera.matrix(), &options).map_err(|e| match e {
            SolveError::TooFewMatches => Rejection::TooFewMatches,
            SolveError::NoModel => Rejection::NoModel,
            SolveError::Ambiguous => Rejection::Ambiguous,
            SolveError::Numerical => Rejection::Numerical,
        })?;
        let model = match motion.model {
            Winner::Essential => Model::Essential,
            Winner::Homography => Model::Homography,
        };
        Ok(Found { r: motion.rotation, t: motion.translation, inliers: motion.inliers, model })
    }

    #[cfg(target_arch = "wasm32")]
    fn solve_kornia(&self, _: &[[f64; 2]], _: &[[f64; 2]], _: &Intrinsics, _: &Intrinsics) -> Result<Found, Rejection> {
        Err(Rejection::Unavailable)
    }

    /// RANSAC, model selection and the decomposition (kornia-3d), on checked input.
    #[cfg(not(target_arch = "wasm32"))]
    fn solve_kornia(&self, map_points: &[[f64; 2]], query_points: &[[f64; 2]], map_camera: &Intrinsics, query_camera: &Intrinsics) -> Result<Found, Rejection> {
        let x1: Vec<Vec2F64> = map_points.iter().map(|p| Vec2F64::new(p[0], p[1])).collect();
        let x2: Vec<Vec2F64> = query_points.iter().map(|p| Vec2F64::new(p[0], p[1])).collect();
        let (k1, k2) = (kornia_k(map_camera), kornia_k(query_camera));
        let found = self.kornia_estimator(x1.len()).estimate(&x1, &x2, &k1, &k2).map_err(|e| match e {
            TwoViewError::InvalidInput { .. } => Rejection::TooFewMatches,
            TwoViewError::RansacFailure => Rejection::NoModel,
            TwoViewError::AmbiguousCheirality { .. } => Rejection::Ambiguous,
            _ => Rejection::Numerical,
        })?;
        let model = match found.model {
            TwoViewModel::Homography(_) => Model::Homography,
            _ => Model::Essential,
        };
        let t = Vec3::new(found.translation.x, found.translation.y, found.translation.z);
        Ok(Found { r: to_nalgebra(&found.rotation), t, inliers: found.inliers, model })
    }

    /// pairloc's conventions, the parallax and the acceptance tests.
    fn conventions(&self, found: Found, map_points: &[[f64; 2]], query_points: &[[f64; 2]], map_camera: &Intrinsics, query_camera: &Intrinsics) -> Result<(RelativeGeometry, Vec<bool>), Rejection> {
        let Found { r, t, inliers: flags, model } = found;
        let inliers = flags.iter().filter(|&&b| b).count();
        if inliers < self.options.min_inliers {
            return Err(Rejection::NoModel);
        }
        let parallax_deg = median_parallax_deg(map_points, query_points, &flags, map_camera, query_camera, &r);
        if !r.iter().chain(t.iter()).all(|v| v.is_finite()) {
            return Err(Rejection::Numerical);
        }
        let rotation = Rot::from_rotation_matrix(&Rotation3::from_matrix(&r.transpose()));
        let supports_direction = model == Model::Essential && parallax_deg >= self.options.min_parallax_deg && t.norm() > 1e-12;
        let direction_in_map = supports_direction.then(|| (-(r.transpose() * t)).normalize());
        if !rotation.coords.iter().all(|v| v.is_finite()) {
            return Err(Rejection::Numerical);
        }
        Ok((RelativeGeometry { rotation, direction_in_map, inliers, parallax_deg, model }, flags))
    }
}

#[cfg(not(target_arch = "wasm32"))]
fn kornia_k(k: &Intrinsics) -> Mat3F64 {
    // Both column-major.
    Mat3F64::from_cols_array(k.matrix().as_slice().try_into().expect("3 x 3"))
}

#[cfg(not(target_arch = "wasm32"))]
fn to_nalgebra(m: &Mat3F64) -> Matrix3<f64> {
    let c = m.to_cols_array();
    Matrix3::from_column_slice(&c)
}

/// Median angle between the two bearings of each inlier, the map's rotated
/// into the query's frame (`R b_map` against `b_query`): what is left is
/// the baseline's parallax alone (a pure rotation gives 0).
fn median_parallax_deg(x1: &[[f64; 2]], x2: &[[f64; 2]], inliers: &[bool], k1: &Intrinsics, k2: &Intrinsics, r: &Matrix3<f64>) -> f64 {
    let bearing = |p: &[f64; 2], k: &Intrinsics| Vec3::new((p[0] - k.cx) / k.fx, (p[1] - k.cy) / k.fy, 1.0).normalize();
    let mut angles: Vec<f64> = x1
        .iter()
        .zip(x2)
        .zip(inliers)
        .filter(|(_, &inl)| inl)
        .map(|((a, b), _)| (r * bearing(a, k1)).dot(&bearing(b, k2)).clamp(-1.0, 1.0).acos().to_degrees())
        .collect();
    if angles.is_empty() {
        return 0.0;
    }
    let mid = angles.len() / 2;
    angles.select_nth_unstable_by(mid, f64::total_cmp);
    angles[mid]
}
