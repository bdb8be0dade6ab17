//! Evaluation against ground truth: per scene and overall, median
//! translation and rotation errors and recall at 5 cm / 5 deg,
//! 25 cm / 10 deg and 50 cm / 20 deg, beside the retrieval-only baseline
//! (the pose of the top-1 neighbour). With `oracle`, retrieval is replaced
//! by the map images nearest to the true pose (camera-centre distance, ties
//! by rotation angle), as in the paper's ideal-retrieval experiment.

use crate::batch::{for_each_batch, OnBadImage, Prepare};
use crate::data::poses::PosedImage;
use crate::error::Result;
use crate::geometry::{rotation_angle_deg, Pose};
use crate::localizer::{Localization, Localizer, PairSource, StageTimes};
use crate::retrieval::Hit;
use serde::Serialize;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

/// (metres, degrees) pairs that count as localized.
pub const RECALL_THRESHOLDS: [(f64, f64); 3] = [(0.05, 5.0), (0.25, 10.0), (0.5, 20.0)];

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Recall {
    pub metres: f64,
    pub degrees: f64,
    pub fraction: f64,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ErrorStats {
    pub images: usize,
    pub median_translation_m: f64,
    pub median_rotation_deg: f64,
    pub recall: Vec<Recall>,
}

/// How the fused pairs of a scene's queries were made.
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct PairCounts {
    pub learned: usize,
    pub geometric: usize,
    pub rotation_only: usize,
    pub retrieval: usize,
    /// Median two-view inliers of the verified pairs (0 when none).
    pub median_inliers: f64,
}

impl PairCounts {
    fn of(results: &[&Localization]) -> Self {
        let mut c = PairCounts::default();
        let mut inliers = Vec::new();
        for e in results.iter().flat_map(|l| &l.evidence) {
            match e.source {
                PairSource::Learned => c.learned += 1,
                PairSource::Geometric => c.geometric += 1,
                PairSource::RotationOnly => c.rotation_only += 1,
                PairSource::Retrieval => c.retrieval += 1,
            }
            if e.inliers > 0 {
                inliers.push(e.inliers as f64);
            }
        }
        c.median_inliers = if inliers.is_empty() { 0.0 } else { median(inliers) };
        c
    }
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SceneReport {
    pub scene: String,
    pub pairloc: ErrorStats,
    pub retrieval_baseline: ErrorStats,
    pub pairs: PairCounts,
    /// Per image: (translation m, rotation deg) of pairloc, for the curves.
    #[serde(skip)]
    pub errors: Vec<(f64, f64)>,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Report {
    /// learned, geometric or hybrid.
    pub relpose: String,
    pub oracle: bool,
    pub neighbours: usize,
    pub scenes: Vec<SceneReport>,
    pub overall: SceneReport,
    /// Test images that could not be read.
    pub skipped: Vec<String>,
    /// Mean time per test image of each stage that ran, in pipeline order.
    pub stage_ms: Vec<StageMs>,
}

/// A stage's mean time per image.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct StageMs {
    pub stage: &'static str,
    pub ms: f64,
}

fn mean_stage_ms(results: &[&Localization]) -> Vec<StageMs> {
    let mut sum = StageTimes::default();
    for r in results {
        sum += r.times;
    }
    let n = results.len().max(1) as f64;
    sum.stages().into_iter().filter(|s| !s.1.is_zero()).map(|(stage, t)| StageMs { stage, ms: t.as_secs_f64() * 1e3 / n }).collect()
}

/// The stage line under a table: "ms per image: encode 12.1, features 150.3, ...".
pub fn stage_line(report: &Report) -> String {
    let parts: Vec<String> = report.stage_ms.iter().map(|s| format!("{} {:.1}", s.stage, s.ms)).collect();
    format!("ms per image: {}\n", parts.join(", "))
}

/// (translation m, rotation deg).
pub type PoseError = (f64, f64);

/// Translation (m) and rotation (deg) error of an estimate.
pub fn pose_error(estimate: &Pose, truth: &Pose) -> (f64, f64) {
    ((estimate.center - truth.center).norm(), rotation_angle_deg(&estimate.rotation, &truth.rotation))
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

pub fn stats(errors: &[(f64, f64)]) -> ErrorStats {
    let n = errors.len();
    ErrorStats {
        images: n,
        median_translation_m: median(errors.iter().map(|e| e.0).collect()),
        median_rotation_deg: median(errors.iter().map(|e| e.1).collect()),
        recall: RECALL_THRESHOLDS
            .iter()
            .map(|&(m, d)| Recall {
                metres: m,
                degrees: d,
                fraction: if n == 0 { 0.0 } else { errors.iter().filter(|e| e.0 <= m && e.1 <= d).count() as f64 / n as f64 },
            })
            .collect(),
    }
}

/// The `n` map images nearest to `truth`: by camera-centre distance, ties
/// by rotation angle, then by index.
pub fn oracle_neighbours(map_poses: &[Pose], truth: &Pose, n: usize) -> Vec<Hit> {
    let mut order: Vec<(f64, f64, usize)> = map_poses
        .iter()
        .enumerate()
        .map(|(i, p)| ((p.center - truth.center).norm(), rotation_angle_deg(&p.rotation, &truth.rotation), i))
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2)));
    order.into_iter().take(n).map(|(_, _, i)| Hit { index: i as u32, score: 0.0 }).collect()
}

/// A scene's name, pairloc's errors, the top-1 baseline's errors, the results.
type SceneResults = (String, Vec<PoseError>, Vec<PoseError>, Vec<Localization>);

/// Localizes every test image and compares with its pose.
pub fn evaluate(localizer: &mut Localizer, test: &[PosedImage], map_poses: &[Pose], neighbours: usize, oracle: bool, batch: usize) -> Result<Report> {
    let by_path: HashMap<&std::path::Path, &PosedImage> = test.iter().map(|t| (t.path.as_path(), t)).collect();
    let paths: Vec<PathBuf> = test.iter().map(|t| t.path.clone()).collect();
    // Per scene: name, pairloc's errors, the top-1 baseline's errors, the results.
    let mut per_scene: Vec<SceneResults> = Vec::new();
    let mut skipped = Vec::new();
    let mut report_bad = |p: &std::path::Path, _: &crate::Error| skipped.push(p.display().to_string());
    let prepare = if localizer.needs_gray() { Prepare::TensorAndGray } else { Prepare::Tensor };
    // The oracle hands over as many true neighbours as retrieval would.
    let candidates = localizer.retrieved_count().max(neighbours);
    for_each_batch(&paths, localizer.preprocess(), prepare, batch, OnBadImage::Skip(&mut report_bad), &AtomicBool::new(false), |tensors, batch_paths, grays| {
        let truths: Vec<&PosedImage> = batch_paths.iter().map(|p| by_path[p.as_path()]).collect();
        let results = if oracle {
            let descriptors = localizer.encode(tensors, batch_paths.len())?;
            let hits = truths.iter().map(|t| oracle_neighbours(map_poses, &t.pose, candidates)).collect();
            localizer.localize_with_neighbours(&descriptors, hits, grays)?
        } else {
            localizer.localize_frames(tensors, grays, batch_paths.len())?
        };
        for (truth, loc) in truths.iter().zip(results) {
            let ours = pose_error(&loc.pose, &truth.pose);
            // Retrieval-only: the top-1 retrieved image, before any re-ranking.
            let top = loc.retrieved.first().map(|h| map_poses[h.index as usize]).unwrap_or(loc.pose);
            let base = pose_error(&top, &truth.pose);
            let slot = match per_scene.iter().position(|s| s.0 == truth.scene) {
                Some(i) => i,
                None => {
                    per_scene.push((truth.scene.clone(), Vec::new(), Vec::new(), Vec::new()));
                    per_scene.len() - 1
                }
            };
            per_scene[slot].1.push(ours);
            per_scene[slot].2.push(base);
            per_scene[slot].3.push(loc);
        }
        Ok(())
    })?;
    let scene = |name: &str, ours: &[(f64, f64)], base: &[(f64, f64)], results: &[&Localization]| SceneReport {
        scene: name.to_string(),
        pairloc: stats(ours),
        retrieval_baseline: stats(base),
        pairs: PairCounts::of(results),
        errors: ours.to_vec(),
    };
    let all_ours: Vec<(f64, f64)> = per_scene.iter().flat_map(|s| s.1.iter().copied()).collect();
    let all_base: Vec<(f64, f64)> = per_scene.iter().flat_map(|s| s.2.iter().copied()).collect();
    let all_results: Vec<&Localization> = per_scene.iter().flat_map(|s| s.3.iter()).collect();
    Ok(Report {
        relpose: localizer.mode().name().to_string(),
        oracle,
        neighbours,
        scenes: per_scene.iter().map(|(n, o, b, r)| scene(n, o, b, &r.iter().collect::<Vec<_>>())).collect(),
        overall: scene("overall", &all_ours, &all_base, &all_results),
        skipped,
        stage_ms: mean_stage_ms(&all_results),
    })
}

/// The per-scene table as text.
pub fn table(report: &Report) -> String {
    let mut out = format!(
        "{:<16} {:>6} | {:>17} {:>20} | {:>17} | {:>17}\n",
        "scene", "images", "pairloc m / deg", "recall 5/25/50 cm", "top-1 m / deg", "pairs geo/rot/lrn"
    );
    for s in report.scenes.iter().chain(std::iter::once(&report.overall)) {
        let r = |e: &ErrorStats| e.recall.iter().map(|r| format!("{:.0}%", r.fraction * 100.0)).collect::<Vec<_>>().join("/");
        out.push_str(&format!(
            "{:<16} {:>6} | {:>8.3} / {:>6.2} {:>20} | {:>8.3} / {:>6.2} | {:>17}\n",
            s.scene,
            s.pairloc.images,
            s.pairloc.median_translation_m,
            s.pairloc.median_rotation_deg,
            r(&s.pairloc),
            s.retrieval_baseline.median_translation_m,
            s.retrieval_baseline.median_rotation_deg,
            format!("{}/{}/{}", s.pairs.geometric, s.pairs.rotation_only, s.pairs.learned + s.pairs.retrieval)
        ));
    }
    out
}
