//! The multi-view solve against exact geometry: map cameras with known
//! poses and a query, points seen by all, exact correspondences give the
//! query pose back; pixel noise and outliers degrade it smoothly (the
//! table this test prints is in docs/geometric.md); a single map image,
//! collinear centres and pure rotation take their stated paths.

use pairloc::geometry::{rotation_angle_deg, Pose, Rot, Vec3};
use pairloc::multiview::{solve, Correspondence, SolveOptions, Unsolved, View};
mod common;

use common::Rng;

/// Exact correspondences: centre (m) and rotation (deg) back to this.
/// Measured worst over 20 scenes: see `exact_matches_give_the_pose_back`.
const EXACT_TOLERANCE_M: f64 = 1e-6;
const EXACT_TOLERANCE_DEG: f64 = 1e-6;
const FOCAL_PX: f64 = 525.0;

/// Normalised image coordinates of a world point, `None` behind the
/// camera or outside a 640 x 480 image of focal `FOCAL_PX`.
fn see(pose: &Pose, x: &Vec3) -> Option<[f64; 2]> {
    let c = pose.rotation.inverse() * (x - pose.center);
    if c.z <= 0.1 {
        return None;
    }
    let (u, v) = (c.x / c.z, c.y / c.z);
    (u.abs() * FOCAL_PX < 320.0 && v.abs() * FOCAL_PX < 240.0).then_some([u, v])
}

struct Scene {
    query: Pose,
    views: Vec<View>,
}

/// The query at a random pose, `map_centres` (offsets from the query's
/// centre, in the query's frame) turned by up to ~10 deg, and
/// `per_view` points 2-8 m in front of the query seen by both.
fn scene(rng: &mut Rng, offsets: &[Vec3], per_view: usize) -> Scene {
    let query = Pose::new(rng.rotation(), rng.vec(2.0));
    let views = offsets
        .iter()
        .map(|o| {
            let pose = Pose::new(query.rotation * rng.perturbation(6.0), query.center + query.rotation * o);
            let mut matches = Vec::new();
            while matches.len() < per_view {
                let depth = 2.0 + 6.0 * rng.uniform();
                let local = Vec3::new((rng.uniform() - 0.5) * depth, (rng.uniform() - 0.5) * depth * 0.75, depth);
                let x = query.rotation * local + query.center;
                if let (Some(map), Some(q)) = (see(&pose, &x), see(&query, &x)) {
                    matches.push(Correspondence { map, query: q });
                }
            }
            View { pose, matches }
        })
        .collect();
    Scene { query, views }
}

fn spread_offsets(rng: &mut Rng, n: usize) -> Vec<Vec3> {
    (0..n).map(|_| rng.vec(0.5)).collect()
}

/// (centre error m, rotation error deg) of a solve started `start_deg` off
/// in rotation, no centre hint.
fn errors(s: &Scene, rng: &mut Rng, start_deg: f64) -> Result<(f64, f64), Unsolved> {
    let start = s.query.rotation * rng.perturbation(start_deg);
    let solved = solve(&s.views, start, None, FOCAL_PX, &SolveOptions::default())?;
    Ok(((solved.pose.center - s.query.center).norm(), rotation_angle_deg(&solved.pose.rotation, &s.query.rotation)))
}

fn add_noise(s: &mut Scene, rng: &mut Rng, sigma_px: f64, outlier_share: f64) {
    let sigma = sigma_px / FOCAL_PX;
    for v in &mut s.views {
        for m in &mut v.matches {
            if rng.uniform() < outlier_share {
                // Anywhere in the query image.
                m.query = [(rng.uniform() - 0.5) * 640.0 / FOCAL_PX, (rng.uniform() - 0.5) * 480.0 / FOCAL_PX];
            } else {
                m.query[0] += sigma * rng.normal();
                m.query[1] += sigma * rng.normal();
                m.map[0] += sigma * rng.normal();
                m.map[1] += sigma * rng.normal();
            }
        }
    }
}

#[test]
fn exact_matches_give_the_pose_back() {
    let mut rng = Rng::new(11);
    let (mut worst_m, mut worst_deg) = (0.0f64, 0.0f64);
    for _ in 0..20 {
        let offsets = spread_offsets(&mut rng, 5);
        let s = scene(&mut rng, &offsets, 60);
        let (m, deg) = errors(&s, &mut rng, 0.3).expect("a pose");
        worst_m = worst_m.max(m);
        worst_deg = worst_deg.max(deg);
    }
    println!("exact: worst centre {worst_m:.2e} m, rotation {worst_deg:.2e} deg");
    assert!(worst_m < EXACT_TOLERANCE_M && worst_deg < EXACT_TOLERANCE_DEG, "{worst_m} m, {worst_deg} deg");
}

#[test]
fn the_confidence_reports_inliers_views_and_a_sigma_that_tracks_the_error() {
    let mut rng = Rng::new(5);
    let offsets = spread_offsets(&mut rng, 4);
    let mut s = scene(&mut rng, &offsets, 80);
    add_noise(&mut s, &mut rng, 0.5, 0.0);
    let solved = solve(&s.views, s.query.rotation, None, FOCAL_PX, &SolveOptions::default()).expect("a pose");
    assert_eq!(solved.views, 4);
    assert!(solved.inliers >= 300, "{} of 320 inliers", solved.inliers);
    let error = (solved.pose.center - s.query.center).norm();
    println!("error {error:.2e} m sigma {:.2e} m, rotation error {:.2e} deg sigma {:.2e} deg, rms {:.3} px, {} inliers", solved.sigma_m, rotation_angle_deg(&solved.pose.rotation, &s.query.rotation), solved.sigma_deg, solved.rms_px, solved.inliers);
    // One draw: the error within a few sigmas, the sigma not absurdly large.
    assert!(error < 4.0 * solved.sigma_m && solved.sigma_m < 0.05, "error {error} m, sigma {} m", solved.sigma_m);
    assert!(solved.rms_px > 0.2 && solved.rms_px < 1.0, "rms {} px at 0.5 px noise", solved.rms_px);
}

/// Median centre and rotation errors over `trials` scenes.
fn median_errors(seed: u64, sigma_px: f64, outliers: f64, trials: usize) -> (f64, f64, usize) {
    let mut rng = Rng::new(seed);
    let (mut m, mut d, mut failed) = (Vec::new(), Vec::new(), 0);
    for _ in 0..trials {
        let offsets = spread_offsets(&mut rng, 5);
        let mut s = scene(&mut rng, &offsets, 100);
        add_noise(&mut s, &mut rng, sigma_px, outliers);
        match errors(&s, &mut rng, 0.3) {
            Ok((a, b)) => {
                m.push(a);
                d.push(b);
            }
            Err(_) => failed += 1,
        }
    }
    let med = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    (med(m), med(d), failed)
}

/// (noise px, centre m, rotation deg): the medians measured over 20 scenes
/// of 5 map images 0.5 m around the query, 100 matches each, 30 %
/// outliers, points 2-8 m away, bounds 1.3x above them. Up to 1 px the
/// error is linear in the noise (4 mm and 0.05 deg per px, and the solve's
/// own sigmas say as much); at 2 px it grows faster: the 2 px threshold
/// cuts into the inliers' Gaussian.
const NOISE_BOUNDS: [(f64, f64, f64); 5] = [(0.0, 1e-9, 1e-9), (0.25, 1.3e-3, 1.6e-2), (0.5, 3.2e-3, 3.6e-2), (1.0, 5.6e-3, 6.7e-2), (2.0, 2.2e-2, 2.6e-1)];

#[test]
fn noise_and_outliers_degrade_the_pose_smoothly() {
    println!("| noise px | outliers | median centre error m | median rotation error deg | unsolved of 20 |");
    for (sigma, max_m, max_deg) in NOISE_BOUNDS {
        let (m, deg, failed) = median_errors(3, sigma, 0.3, 20);
        println!("| {sigma} | 30 % | {m:.2e} | {deg:.2e} | {failed} |");
        assert_eq!(failed, 0, "{sigma} px: {failed} unsolved");
        assert!(m < max_m && deg < max_deg, "{sigma} px: {m} m, {deg} deg");
    }
}

#[test]
fn a_single_map_image_gives_no_centre() {
    let mut rng = Rng::new(7);
    let s = scene(&mut rng, &[Vec3::new(0.4, 0.1, 0.0)], 100);
    assert_eq!(errors(&s, &mut rng, 0.0), Err(Unsolved::TooFewViews));
}

#[test]
fn a_query_on_the_line_of_the_map_centres_gives_no_centre() {
    let mut rng = Rng::new(8);
    // Map centres 0.3, 0.6, -0.4 m along one axis through the query.
    let axis = Vec3::new(1.0, 0.2, 0.1).normalize();
    let s = scene(&mut rng, &[axis * 0.3, axis * 0.6, axis * -0.4], 100);
    assert_eq!(errors(&s, &mut rng, 0.0), Err(Unsolved::Degenerate));
    // Off the line, the same map images fix it.
    let s = scene(&mut rng, &[axis * 0.3, axis * 0.6, Vec3::new(0.0, 0.0, 0.4)], 100);
    assert!(errors(&s, &mut rng, 0.0).expect("a pose").0 < EXACT_TOLERANCE_M);
}

#[test]
fn pure_rotation_gives_no_centre() {
    // Every map image at the query's centre, turned: no parallax.
    let mut rng = Rng::new(9);
    let mut s = scene(&mut rng, &[Vec3::zeros(), Vec3::zeros(), Vec3::zeros()], 100);
    assert_eq!(errors(&s, &mut rng, 0.0), Err(Unsolved::TooFewViews));
    add_noise(&mut s, &mut rng, 0.5, 0.0);
    assert_eq!(errors(&s, &mut rng, 0.0), Err(Unsolved::TooFewViews));
}

#[test]
fn bad_input_is_refused_not_solved() {
    let mut rng = Rng::new(10);
    let offsets = spread_offsets(&mut rng, 3);
    let mut s = scene(&mut rng, &offsets, 30);
    assert_eq!(solve(&s.views, s.query.rotation, None, 0.0, &SolveOptions::default()), Err(Unsolved::Numerical));
    s.views[0].matches[0].map[0] = f64::NAN;
    assert_eq!(solve(&s.views, s.query.rotation, None, FOCAL_PX, &SolveOptions::default()), Err(Unsolved::Numerical));
    assert_eq!(solve(&[], Rot::identity(), None, FOCAL_PX, &SolveOptions::default()), Err(Unsolved::TooFewViews));
}
