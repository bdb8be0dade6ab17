//! The whole geometric path on rendered images against their true poses:
//! SIFT on 640x480 renders of `pairloc synth`, GPU matching, 5-point RANSAC,
//! conversion to pairloc's conventions. Pairs are frames 12 apart on one
//! hand-held walk (baselines 8-35 cm, textures of low contrast).
//! Measured (defaults): ~540 keypoints per image, 23 of 23 pairs verified,
//! 19 with a direction; median rotation 0.04 deg, direction 0.65 deg.
//! Tolerances ~5x above: a systematic error of a convention (a transposed
//! rotation, a frame mix-up) costs tens of degrees. Both SIFT backends, on
//! the same renders (GPU and kornia-imgproc), and both two-view solvers on
//! the same matches (kornia-3d's and the pure-Rust one the browser runs).

mod common;

use pairloc::data::seven_scenes::{self, Split};
use pairloc::features::{Backend, Extractor, FeatureOptions, Gray};
use pairloc::geometry::camera::Intrinsics;
use pairloc::geometry::twoview::{Solver, TwoView, TwoViewOptions};
use pairloc::geometry::{rotation_angle_deg, vector_angle_deg};
use pairloc::matching::{MatchOptions, Matcher};
use pairloc::synth::{generate, SynthOptions};

#[test]
fn rendered_pairs_give_their_true_relative_poses() {
    let gpu = common::gpu();
    let dir = std::env::temp_dir().join(format!("pairloc-geometric-pairs-{}", std::process::id()));
    let options = SynthOptions { rooms: 1, frames: 80, width: 640, height: 480, train_sequences: 1, test_sequences: 0, ..Default::default() };
    generate(&gpu, &dir, &options, |_, _| {}).unwrap();
    let frames = seven_scenes::read(&dir, Split::Train).unwrap();
    for backend in [Backend::Gpu, Backend::Cpu] {
        check_pairs(&gpu, &frames, backend);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn check_pairs(gpu: &std::sync::Arc<pairloc::gpu::Gpu>, frames: &[pairloc::data::poses::PosedImage], backend: Backend) {
    let mut extractor = Extractor::new(FeatureOptions { backend, ..FeatureOptions::default() }, gpu);
    let features: Vec<_> = frames.iter().map(|f| extractor.extract(&Gray::from_rgb(&pairloc::nn::preprocess::load(&f.path).unwrap())).unwrap()).collect();
    let matcher = Matcher::new(gpu.clone());
    let pairs: Vec<(usize, usize)> = (0..frames.len() - 12).step_by(3).map(|i| (i, i + 12)).collect();
    let sets: Vec<_> = features.iter().collect();
    let matches = matcher.match_pairs(&sets, &pairs, &MatchOptions::default()).unwrap();
    let keypoints = features.iter().map(|f| f.len()).sum::<usize>() / features.len();
    eprintln!("SIFT {}: {keypoints} keypoints per image", backend.name());
    let [kornia, pure] = [Solver::Kornia, Solver::PureRust].map(|which| check_solver(frames, &features, &pairs, &matches, TwoView::new(TwoViewOptions { solver: which, ..Default::default() })));
    // The same matches through both solvers: about the same pairs verified
    // and rotations that agree. Their RANSACs draw different samples, so
    // they disagree by about their error against the truth: measured 0.061
    // deg between them with 0.050 and 0.069 to the truth (GPU SIFT); over
    // 8 seeds both pool to a median of 0.053 deg. A convention slip in
    // either costs degrees.
    let both: Vec<f64> = kornia.iter().zip(&pure).filter_map(|(a, b)| Some(rotation_angle_deg(a.as_ref()?, b.as_ref()?))).collect();
    let (nk, np) = (kornia.iter().flatten().count(), pure.iter().flatten().count());
    let disagreement = median(both);
    eprintln!("  kornia {nk} and pure-Rust {np} verified; median rotation between them {disagreement:.3} deg");
    assert!(np + 2 >= nk, "pure-Rust verified {np} pairs, kornia {nk}");
    assert!(disagreement < 0.2, "median rotation between the solvers {disagreement} deg");
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Each pair's rotation (None where rejected), after checking the
/// solver's errors against the true poses.
fn check_solver(frames: &[pairloc::data::poses::PosedImage], features: &[pairloc::features::Features], pairs: &[(usize, usize)], matches: &[pairloc::matching::Matches], solver: TwoView) -> Vec<Option<pairloc::geometry::Rot>> {
    let k = Intrinsics::default_for(640, 480);
    let (mut rotation, mut direction, mut verified, mut found) = (Vec::new(), Vec::new(), 0, Vec::new());
    for (&(a, b), m) in pairs.iter().zip(matches) {
        let pa: Vec<[f64; 2]> = m.iter().map(|&(i, _)| features[a].keypoints[i as usize].map(f64::from)).collect();
        let pb: Vec<[f64; 2]> = m.iter().map(|&(_, j)| features[b].keypoints[j as usize].map(f64::from)).collect();
        let Ok(g) = solver.estimate(&pa, &pb, &k, &k) else {
            found.push(None);
            continue;
        };
        found.push(Some(g.rotation));
        verified += 1;
        let (dr, dt) = frames[a].pose.relative_to(&frames[b].pose);
        rotation.push(rotation_angle_deg(&g.rotation, &dr));
        if let Some(d) = g.world_direction(&frames[a].pose) {
            direction.push(vector_angle_deg(&d, &dt).unwrap());
        }
    }
    let (r, d) = (median(rotation.clone()), median(direction.clone()));
    eprintln!(
        "  solver {:?}: {verified} of {} pairs verified, {} with a direction; median rotation {r:.3} deg, direction {d:.2} deg",
        solver.options().solver,
        pairs.len(),
        direction.len()
    );
    assert!(verified * 10 >= pairs.len() * 8, "{verified} of {} pairs verified", pairs.len());
    assert!(r < 0.2, "median rotation error {r} deg");
    assert!(d < 3.0, "median direction error {d} deg");
    assert!(direction.len() * 10 >= pairs.len() * 6, "{} of {} pairs with a direction", direction.len(), pairs.len());
    found
}
