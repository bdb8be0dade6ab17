//! Two-view relative poses against exact geometry: random points seen by two
//! random cameras give the relative pose back in pairloc's conventions
//! (`dR = R_map^T R_query`, world direction of `C_query - C_map`); pixel
//! noise degrades it smoothly; degenerate pairs take their paths. Every
//! test runs both solvers: kornia-3d's and the pure-Rust one (the
//! browser's), which must pass the same bounds.

use pairloc::geometry::camera::Intrinsics;
use pairloc::geometry::twoview::{Model, Rejection, Solver, TwoView, TwoViewOptions};
use pairloc::geometry::{rotation_angle_deg, vector_angle_deg, Pose, Rot, Vec3};
mod common;

use common::Rng;

/// Exact correspondences: rotation and direction back to this (radians).
/// Measured worst over 20 scenes: rotation 7e-13 rad, direction 2.1e-8 rad
/// (kornia's LM refinement stops at its step tolerance, and the direction
/// is the least constrained part).
const EXACT_TOLERANCE_RAD: f64 = 1e-6;

/// Both implementations.
const SOLVERS: [Solver; 2] = [Solver::Kornia, Solver::PureRust];

fn solver(which: Solver) -> TwoView {
    TwoView::new(TwoViewOptions { solver: which, ..Default::default() })
}

fn camera() -> Intrinsics {
    Intrinsics { fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 }
}

/// A map camera, a query camera 0.3-1.3 m away turned by up to ~25 deg,
/// and `n` points 2-6 m in front of the map camera that both see.
struct Scene {
    map: Pose,
    query: Pose,
    map_px: Vec<[f64; 2]>,
    query_px: Vec<[f64; 2]>,
}

fn scene(rng: &mut Rng, n: usize, planar: bool, baseline: f64) -> Scene {
    let map = Pose::new(Rot::from_scaled_axis(rng.vec(1.0)), rng.vec(1.0));
    let offset = rng.vec(1.0).normalize() * baseline;
    let query = Pose::new(map.rotation * Rot::from_scaled_axis(rng.vec(0.25)), map.center + offset);
    let k = camera();
    let (mut map_px, mut query_px) = (Vec::new(), Vec::new());
    while map_px.len() < n {
        // A point in the map camera's frame, then in the world.
        let depth = if planar { 4.0 } else { 2.0 + 4.0 * rng.uniform() };
        let local = Vec3::new((rng.uniform() - 0.5) * depth, (rng.uniform() - 0.5) * depth * 0.75, depth);
        let world = map.rotation * local + map.center;
        let (Some(a), Some(b)) = (k.project(&map, &world), k.project(&query, &world)) else { continue };
        let inside = |p: (f64, f64, f64)| p.0 >= 0.0 && p.0 < 640.0 && p.1 >= 0.0 && p.1 < 480.0;
        if inside(a) && inside(b) {
            map_px.push([a.0, a.1]);
            query_px.push([b.0, b.1]);
        }
    }
    Scene { map, query, map_px, query_px }
}

/// (rotation error, direction error) in degrees of an estimate.
fn errors(s: &Scene, solver: &TwoView) -> (f64, Option<f64>) {
    let g = solver.estimate(&s.map_px, &s.query_px, &camera(), &camera()).expect("a pose");
    let (dr, dt) = s.map.relative_to(&s.query);
    let direction = g.world_direction(&s.map).map(|d| vector_angle_deg(&d, &dt).unwrap());
    (rotation_angle_deg(&g.rotation, &dr), direction)
}

#[test]
fn exact_correspondences_give_the_exact_relative_pose() {
    for which in SOLVERS {
        exact_with(which);
    }
}

fn exact_with(which: Solver) {
    let mut rng = Rng::new(7);
    let solver = solver(which);
    let mut worst = (0.0f64, 0.0f64);
    for _ in 0..20 {
        let baseline = 0.3 + rng.uniform();
        let s = scene(&mut rng, 200, false, baseline);
        let (r, d) = errors(&s, &solver);
        let d = d.expect("a baseline gives a direction");
        worst = (worst.0.max(r), worst.1.max(d));
    }
    let worst = (worst.0.to_radians(), worst.1.to_radians());
    eprintln!("{which:?}: exact: worst rotation {:.2e} rad, direction {:.2e} rad", worst.0, worst.1);
    assert!(worst.0 < EXACT_TOLERANCE_RAD && worst.1 < EXACT_TOLERANCE_RAD, "{worst:?}");
}

#[test]
fn results_are_deterministic_and_report_inliers() {
    for which in SOLVERS {
        deterministic_with(which);
    }
}

fn deterministic_with(which: Solver) {
    let mut rng = Rng::new(8);
    let mut s = scene(&mut rng, 150, false, 0.8);
    // A fifth of the matches wrong.
    for i in (0..s.query_px.len()).step_by(5) {
        s.query_px[i] = [640.0 * rng.uniform(), 480.0 * rng.uniform()];
    }
    let a = solver(which).estimate(&s.map_px, &s.query_px, &camera(), &camera()).unwrap();
    let b = solver(which).estimate(&s.map_px, &s.query_px, &camera(), &camera()).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.model, Model::Essential);
    assert!((118..=122).contains(&a.inliers), "{which:?}: {} inliers of 120 true", a.inliers);
    assert!(a.parallax_deg > 1.0);
}

/// Median errors over 40 scenes per noise level (Gaussian, per coordinate).
#[test]
fn pixel_noise_degrades_smoothly() {
    for which in SOLVERS {
        noise_with(which);
    }
}

fn noise_with(which: Solver) {
    let solver = TwoView::new(TwoViewOptions { threshold_px: 3.0, solver: which, ..Default::default() });
    let mut table = Vec::new();
    for sigma in [0.0, 0.25, 0.5, 1.0, 2.0] {
        let mut rng = Rng::new(11);
        let (mut rot, mut dir) = (Vec::new(), Vec::new());
        for _ in 0..40 {
            let baseline = 0.3 + rng.uniform();
            let mut s = scene(&mut rng, 300, false, baseline);
            for p in s.map_px.iter_mut().chain(s.query_px.iter_mut()) {
                p[0] += sigma * rng.normal();
                p[1] += sigma * rng.normal();
            }
            let (r, d) = errors(&s, &solver);
            rot.push(r);
            dir.push(d.unwrap_or(180.0));
        }
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        table.push((sigma, median(rot), median(dir)));
    }
    for (s, r, d) in &table {
        eprintln!("{which:?}: sigma {s:.2} px: median rotation {r:.4} deg, direction {d:.3} deg");
    }
    for w in table.windows(2) {
        assert!(w[1].1 >= w[0].1 * 0.8 && w[1].2 >= w[0].2 * 0.8, "errors should grow with noise: {table:?}");
    }
    // Smooth: at 1 px (SIFT's typical error) a fraction of a degree.
    let at_1px = table.iter().find(|t| t.0 == 1.0).unwrap();
    assert!(at_1px.1 < 0.3 && at_1px.2 < 3.0, "{at_1px:?}");
}

#[test]
fn no_baseline_gives_a_rotation_only() {
    for which in SOLVERS {
        no_baseline_with(which);
    }
}

fn no_baseline_with(which: Solver) {
    let mut rng = Rng::new(12);
    let s = scene(&mut rng, 200, false, 0.0);
    match solver(which).estimate(&s.map_px, &s.query_px, &camera(), &camera()) {
        Ok(g) => {
            assert_eq!(g.direction_in_map, None, "{which:?}: pure rotation must not give a direction: {g:?}");
            let (dr, _) = s.map.relative_to(&s.query);
            assert!(rotation_angle_deg(&g.rotation, &dr) < 0.01);
        }
        Err(why) => assert!(matches!(why, Rejection::Ambiguous | Rejection::NoModel), "{which:?}: {why:?}"),
    }
}

#[test]
fn a_plane_gives_a_rotation_only() {
    for which in SOLVERS {
        let mut rng = Rng::new(13);
        let s = scene(&mut rng, 200, true, 0.6);
        let g = solver(which).estimate(&s.map_px, &s.query_px, &camera(), &camera()).unwrap();
        assert_eq!(g.model, Model::Homography, "{which:?}");
        assert_eq!(g.direction_in_map, None, "{which:?}");
        let (dr, _) = s.map.relative_to(&s.query);
        let error = rotation_angle_deg(&g.rotation, &dr);
        eprintln!("{which:?}: plane: rotation error {error:.2e} deg");
        assert!(error < 1e-6, "{which:?}: {error} deg");
    }
}

#[test]
fn too_few_or_random_matches_give_nothing() {
    for which in SOLVERS {
        nothing_with(which);
    }
}

fn nothing_with(which: Solver) {
    let mut rng = Rng::new(14);
    let s = scene(&mut rng, 10, false, 0.6);
    let solver = solver(which);
    assert_eq!(solver.estimate(&s.map_px, &s.query_px, &camera(), &camera()), Err(Rejection::TooFewMatches));
    let random: Vec<[f64; 2]> = (0..100).map(|_| [640.0 * rng.uniform(), 480.0 * rng.uniform()]).collect();
    let other: Vec<[f64; 2]> = (0..100).map(|_| [640.0 * rng.uniform(), 480.0 * rng.uniform()]).collect();
    assert!(solver.estimate(&random, &other, &camera(), &camera()).is_err());
    let mut bad = scene(&mut rng, 50, false, 0.6);
    bad.map_px[3][0] = f64::NAN;
    assert_eq!(solver.estimate(&bad.map_px, &bad.query_px, &camera(), &camera()), Err(Rejection::Numerical));
}
