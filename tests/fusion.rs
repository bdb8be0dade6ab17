//! Fusion against exact geometry: exact relative poses give the pose back,
//! noise gives errors that grow smoothly, outliers are rejected, degenerate
//! inputs take defined fallbacks, and L1 averaging finds the minimiser.

mod common;

use common::Rng;
use pairloc::fusion::rotation::l1_average;
use pairloc::fusion::{fuse, Compat, Fallback, FusionError, FusionOptions, Neighbour};
use pairloc::geometry::{rotation_angle_deg, Pose, Rot, Vec3};

/// Exact inputs: the pose comes back to this (metres / degrees).
const EXACT_TOLERANCE: f64 = 1e-9;

/// A query and `n` map cameras around it (1-3 m away), exact predictions.
fn scene(rng: &mut Rng, n: usize) -> (Pose, Vec<Neighbour>) {
    let query = Pose::new(rng.rotation(), rng.vec(2.0));
    let neighbours = (0..n)
        .map(|_| {
            let dir = rng.vec(1.0).normalize();
            let map = Pose::new(rng.rotation(), query.center + dir * (1.0 + 2.0 * rng.uniform()));
            let (dr, dt) = map.relative_to(&query);
            // Only the direction matters: give it an arbitrary length.
            Neighbour { pose: map, relative_rotation: dr, relative_translation: dt * (0.1 + 3.0 * rng.uniform()) }
        })
        .collect();
    (query, neighbours)
}

fn errors(fused: &Pose, truth: &Pose) -> (f64, f64) {
    ((fused.center - truth.center).norm(), rotation_angle_deg(&fused.rotation, &truth.rotation))
}

#[test]
fn exact_relative_poses_give_the_exact_pose() {
    let mut rng = Rng::new(1);
    for n in [2, 3, 5, 8] {
        for _ in 0..50 {
            let (truth, neighbours) = scene(&mut rng, n);
            let options = FusionOptions { neighbours: n, ..Default::default() };
            let fused = fuse(&neighbours, &options).unwrap();
            let (et, er) = errors(&fused.pose, &truth);
            assert!(et < EXACT_TOLERANCE && er < EXACT_TOLERANCE, "n={n}: {et:e} m, {er:e} deg");
            assert_eq!(fused.translation_inliers, n);
            assert_eq!(fused.rotation_inliers, n - 1);
            assert!(fused.translation_fallback.is_none() && fused.rotation_fallback.is_none());
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median errors over 300 random scenes of 5 neighbours, with Gaussian
/// noise of `sigma` degrees on each direction and each relative rotation.
fn noisy_median_errors(sigma: f64) -> (f64, f64) {
    let mut rng = Rng::new(2);
    let (mut et, mut er) = (Vec::new(), Vec::new());
    for _ in 0..300 {
        let (truth, mut neighbours) = scene(&mut rng, 5);
        for nb in &mut neighbours {
            nb.relative_translation = rng.perturbation(sigma) * nb.relative_translation;
            nb.relative_rotation *= rng.perturbation(sigma);
        }
        let fused = fuse(&neighbours, &FusionOptions::default()).unwrap();
        let (t, r) = errors(&fused.pose, &truth);
        et.push(t);
        er.push(r);
    }
    (median(et), median(er))
}

#[test]
fn noise_gives_errors_that_grow_smoothly() {
    let sigmas = [0.0, 0.5, 1.0, 2.0, 5.0, 10.0];
    let table: Vec<(f64, f64)> = sigmas.iter().map(|&s| noisy_median_errors(s)).collect();
    eprintln!("sigma (deg) | median translation error (m) | median rotation error (deg)");
    for (s, (t, r)) in sigmas.iter().zip(&table) {
        eprintln!("{s:>11} | {t:>28.4} | {r:>27.3}");
    }
    assert!(table[0].0 < EXACT_TOLERANCE && table[0].1 < EXACT_TOLERANCE);
    for w in table.windows(2) {
        assert!(w[1].0 > w[0].0 && w[1].1 > w[0].1, "errors must grow with noise: {table:?}");
    }
    for ((s, (t, r)), _) in sigmas.iter().zip(&table).zip(0..).skip(1) {
        // Smooth: roughly proportional to sigma (cameras 1-3 m away; a
        // rotation averaged over 5 hypotheses).
        assert!(*r < 1.5 * s, "sigma {s}: rotation error {r}");
        assert!(*t < 0.1 * s, "sigma {s}: translation error {t}");
    }
}

#[test]
fn one_or_two_outliers_among_five_are_rejected() {
    let mut rng = Rng::new(3);
    for outliers in [1, 2] {
        let (mut ours, mut naive) = (Vec::new(), Vec::new());
        for _ in 0..200 {
            let (truth, mut neighbours) = scene(&mut rng, 5);
            for nb in neighbours.iter_mut().take(outliers) {
                // 60-120 degrees off, in both rotation and direction.
                let axis = rng.vec(1.0).normalize();
                let bad = Rot::from_scaled_axis(axis * (60.0 + 60.0 * rng.uniform()).to_radians());
                nb.relative_rotation *= bad;
                nb.relative_translation = bad * nb.relative_translation;
            }
            let fused = fuse(&neighbours, &FusionOptions::default()).unwrap();
            let (et, er) = errors(&fused.pose, &truth);
            // Rotation: the inliers agree exactly, so they always win alone.
            assert!(er < 1e-6, "{outliers} outliers: rotation {er:e} deg");
            assert_eq!(fused.rotation_inliers, 4 - outliers);
            assert!(fused.translation_inliers >= 5 - outliers);
            ours.push(et);
            naive.push((naive_mean_of_pairs(&neighbours) - truth.center).norm());
        }
        let exact = ours.iter().filter(|e| **e < 1e-6).count();
        let (mean, naive_mean) = (ours.iter().sum::<f64>() / 200.0, naive.iter().sum::<f64>() / 200.0);
        eprintln!("{outliers} outliers: {exact}/200 exact, mean error {mean:.3} m (mean of all pair points: {naive_mean:.3} m)");
        // A pair with an outlier ray can tie with the true point on votes
        // (its point lies near the good rays), and tied hypotheses are
        // averaged, as the paper specifies: most results are exact, and the
        // outliers pull far less than in an unvoted mean.
        assert!(median(ours.clone()) < 1e-6, "{outliers} outliers: median error {}", median(ours));
        assert!(mean * 4.0 < naive_mean, "{outliers} outliers: mean {mean} vs unvoted {naive_mean}");
    }
}

/// The unvoted baseline: the mean of all pairwise triangulations.
fn naive_mean_of_pairs(neighbours: &[Neighbour]) -> Vec3 {
    let mut points = Vec::new();
    for i in 0..neighbours.len() {
        for j in i + 1..neighbours.len() {
            let rays = [neighbours[i], neighbours[j]].map(|n| (n.pose.center, n.relative_translation));
            points.extend(pairloc::fusion::translation::least_squares_point(&rays));
        }
    }
    points.iter().sum::<Vec3>() / points.len() as f64
}

#[test]
fn parallel_rays_from_collinear_cameras_fall_back_without_nan() {
    let query = Pose::new(Rot::identity(), Vec3::new(5.0, 0.0, 0.0));
    let neighbours: Vec<Neighbour> = (0..5)
        .map(|i| {
            let map = Pose::new(Rot::from_euler_angles(0.1 * i as f64, 0.0, 0.0), Vec3::new(i as f64, 0.0, 0.0));
            let (dr, dt) = map.relative_to(&query);
            Neighbour { pose: map, relative_rotation: dr, relative_translation: dt }
        })
        .collect();
    let fused = fuse(&neighbours, &FusionOptions::default()).unwrap();
    assert_eq!(fused.translation_fallback, Some(Fallback::ParallelRays));
    assert_eq!(fused.pose.center, neighbours[0].pose.center, "falls back to the best-ranked neighbour");
    assert!(fused.pose.center.iter().all(|v| v.is_finite()));
    assert!(rotation_angle_deg(&fused.pose.rotation, &query.rotation) < EXACT_TOLERANCE);
}

#[test]
fn a_single_neighbour_gives_its_own_estimate() {
    let mut rng = Rng::new(4);
    let (truth, neighbours) = scene(&mut rng, 1);
    let fused = fuse(&neighbours, &FusionOptions::default()).unwrap();
    assert_eq!(fused.translation_fallback, Some(Fallback::TooFewNeighbours));
    assert_eq!(fused.rotation_fallback, Some(Fallback::TooFewNeighbours));
    assert_eq!(fused.pose.center, neighbours[0].pose.center);
    assert!(rotation_angle_deg(&fused.pose.rotation, &truth.rotation) < EXACT_TOLERANCE);
}

#[test]
fn diverging_rays_get_no_votes_and_fall_back() {
    // Two cameras looking away from each other: the lines meet behind both.
    let rot = Rot::identity();
    let a = Neighbour { pose: Pose::new(rot, Vec3::new(-1.0, 0.0, 0.0)), relative_rotation: rot, relative_translation: Vec3::new(-1.0, 1.0, 0.0) };
    let b = Neighbour { pose: Pose::new(rot, Vec3::new(1.0, 0.0, 0.0)), relative_rotation: rot, relative_translation: Vec3::new(1.0, 1.0, 0.0) };
    let fused = fuse(&[a, b], &FusionOptions::default()).unwrap();
    assert_eq!(fused.translation_fallback, Some(Fallback::NoVotes));
    assert_eq!(fused.pose.center, a.pose.center);
    // As lines (MATLAB) the same rays do meet, at (0, -1, 0).
    let matlab = FusionOptions { compat: Compat::Matlab, ..Default::default() };
    let fused = fuse(&[a, b], &matlab).unwrap();
    assert!((fused.pose.center - Vec3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
}

#[test]
fn non_finite_neighbours_are_left_out() {
    let mut rng = Rng::new(5);
    let (truth, mut neighbours) = scene(&mut rng, 5);
    neighbours[1].relative_translation = Vec3::new(f64::NAN, 0.0, 1.0);
    neighbours[3].pose.center = Vec3::new(0.0, f64::INFINITY, 0.0);
    let fused = fuse(&neighbours, &FusionOptions::default()).unwrap();
    let (et, er) = errors(&fused.pose, &truth);
    assert!(et < EXACT_TOLERANCE && er < EXACT_TOLERANCE);
    assert_eq!(fused.translation_inliers, 3);
    for nb in &mut neighbours {
        nb.relative_translation = Vec3::new(f64::NAN, 0.0, 0.0);
    }
    assert_eq!(fuse(&neighbours, &FusionOptions::default()).unwrap_err(), FusionError::NoUsableNeighbours);
    assert_eq!(fuse(&[], &FusionOptions::default()).unwrap_err(), FusionError::NoUsableNeighbours);
}

#[test]
fn matlab_mode_halves_the_threshold() {
    // A ray 15 degrees off votes under the paper's 20 degree test but not
    // under MATLAB's 2 acos(|cos|) < 20.
    let mut rng = Rng::new(6);
    let (_, mut neighbours) = scene(&mut rng, 5);
    let axis = neighbours[4].relative_translation.cross(&Vec3::new(0.3, 0.2, 0.9)).normalize();
    neighbours[4].relative_translation = Rot::from_scaled_axis(axis * 15f64.to_radians()) * neighbours[4].relative_translation;
    let paper = fuse(&neighbours, &FusionOptions::default()).unwrap();
    let matlab = fuse(&neighbours, &FusionOptions { compat: Compat::Matlab, ..Default::default() }).unwrap();
    assert_eq!(paper.translation_inliers, 5);
    // MATLAB counts only the 3 rays outside the pair, and the tilted one fails.
    assert_eq!(matlab.translation_inliers, 2);
}

fn sum_of_angles(rotations: &[Rot], s: &Rot) -> f64 {
    rotations.iter().map(|r| r.angle_to(s)).sum()
}

/// Brute force: pattern search from every sample and the identity, with
/// steps shrinking from 0.5 rad to 1e-10 rad.
fn brute_force_l1(rotations: &[Rot]) -> Rot {
    let mut best = rotations[0];
    let mut starts: Vec<Rot> = rotations.to_vec();
    starts.push(Rot::identity());
    let axes = [Vec3::x(), Vec3::y(), Vec3::z(), -Vec3::x(), -Vec3::y(), -Vec3::z()];
    for start in starts {
        let mut s = start;
        let mut step = 0.5;
        while step > 1e-10 {
            let current = sum_of_angles(rotations, &s);
            let candidate = axes.iter().map(|a| Rot::from_scaled_axis(a * step) * s).min_by(|a, b| {
                sum_of_angles(rotations, a).total_cmp(&sum_of_angles(rotations, b))
            });
            match candidate {
                Some(c) if sum_of_angles(rotations, &c) < current => s = c,
                _ => step /= 2.0,
            }
        }
        if sum_of_angles(rotations, &s) < sum_of_angles(rotations, &best) {
            best = s;
        }
    }
    best
}

#[test]
fn l1_averaging_matches_a_brute_force_minimiser() {
    let mut rng = Rng::new(7);
    for trial in 0..20 {
        let center = rng.rotation();
        let n = 3 + trial % 6;
        let rotations: Vec<Rot> = (0..n).map(|_| center * rng.perturbation(if trial % 2 == 0 { 5.0 } else { 25.0 })).collect();
        let ours = l1_average(&rotations);
        let brute = brute_force_l1(&rotations);
        let (f_ours, f_brute) = (sum_of_angles(&rotations, &ours), sum_of_angles(&rotations, &brute));
        assert!(f_ours <= f_brute + 1e-9, "trial {trial}: ours {f_ours} > brute force {f_brute}");
        assert!(rotation_angle_deg(&ours, &brute) < 1e-3, "trial {trial}: minimisers differ");
    }
}
