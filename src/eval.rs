//! Evaluation against ground truth: per scene and overall, median
//! translation and rotation errors and recall at 5 cm / 5 deg,
//! 25 cm / 10 deg and 50 cm / 20 deg (and at 2 / 5 / 10 cm and 1 / 2 / 5
//! deg apart), beside the retrieval-only baseline (the pose of the top-1
//! neighbour) and, in the geometric modes, the paper's fusion of the same
//! run's pairs; where each pose came from, and how well its confidence
//! sorts good poses from bad. With `oracle`, retrieval is replaced
//! by the map images nearest to the true pose (camera-centre distance, ties
//! by rotation angle), as in the paper's ideal-retrieval experiment.

use crate::batch::{for_each_batch, OnBadImage, Prepare};
use crate::data::poses::PosedImage;
use crate::error::Result;
use crate::geometry::{rotation_angle_deg, Pose};
use crate::localizer::{Localization, Localizer, PairSource, PoseSource, RelPoseMode, StageTimes};
use crate::retrieval::Hit;
use serde::Serialize;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

/// (metres, degrees) pairs that count as localized.
pub const RECALL_THRESHOLDS: [(f64, f64); 3] = [(0.05, 5.0), (0.25, 10.0), (0.5, 20.0)];
/// Finer thresholds, translation (metres) and rotation (degrees) apart:
/// where geometric poses are told apart.
pub const TRANSLATION_RECALL_M: [f64; 3] = [0.02, 0.05, 0.10];
pub const ROTATION_RECALL_DEG: [f64; 3] = [1.0, 2.0, 5.0];
/// A "good" pose further off than this counts against the confidence.
pub const GOOD_POSE_MAX_ERROR_M: f64 = 0.5;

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
    /// Share within each of [`TRANSLATION_RECALL_M`] (any rotation).
    pub recall_translation: Vec<Recall>,
    /// Share within each of [`ROTATION_RECALL_DEG`] (any translation).
    pub recall_rotation: Vec<Recall>,
}

/// Where the poses came from (counts of queries).
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct SourceCounts {
    pub all_matches: usize,
    pub fusion: usize,
    pub learned: usize,
    pub retrieval: usize,
}

impl SourceCounts {
    fn of(results: &[&Localization]) -> Self {
        let mut c = SourceCounts::default();
        for r in results {
            match r.source {
                PoseSource::AllMatches => c.all_matches += 1,
                PoseSource::Fusion => c.fusion += 1,
                PoseSource::Learned => c.learned += 1,
                PoseSource::Retrieval => c.retrieval += 1,
            }
        }
        c
    }
}

/// How the poses the localizer calls good fared.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct ConfidenceStats {
    /// Poses called good.
    pub good: usize,
    /// Of those, off by more than [`GOOD_POSE_MAX_ERROR_M`].
    pub good_but_off: usize,
    /// `good_but_off / good` (0 when none is good).
    pub good_off_share: f64,
    /// Median translation error of the good poses, metres (NaN: none).
    pub good_median_translation_m: f64,
    /// Median position sigma of the solved poses, metres (NaN: none).
    pub median_sigma_m: f64,
    /// Solved poses with a runner-up elsewhere (never good).
    pub ambiguous: usize,
}

impl ConfidenceStats {
    fn of(results: &[&Localization], errors: &[PoseError]) -> Self {
        let good: Vec<f64> = results.iter().zip(errors).filter(|(r, _)| r.good).map(|(_, e)| e.0).collect();
        let off = good.iter().filter(|&&e| e > GOOD_POSE_MAX_ERROR_M).count();
        ConfidenceStats {
            good: good.len(),
            good_but_off: off,
            good_off_share: if good.is_empty() { 0.0 } else { off as f64 / good.len() as f64 },
            good_median_translation_m: median(good),
            median_sigma_m: median(results.iter().filter_map(|r| r.solved.map(|s| s.sigma_m)).collect()),
            ambiguous: results.iter().filter(|r| r.runner_up.is_some()).count(),
        }
    }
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
    /// The paper's fusion of the same pairs (what `--pose fusion` gives),
    /// in the geometric modes.
    pub fusion: Option<ErrorStats>,
    pub pairs: PairCounts,
    pub sources: SourceCounts,
    pub confidence: ConfidenceStats,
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
                fraction: share(errors, |e| e.0 <= m && e.1 <= d),
            })
            .collect(),
        recall_translation: TRANSLATION_RECALL_M.iter().map(|&m| Recall { metres: m, degrees: f64::INFINITY, fraction: share(errors, |e| e.0 <= m) }).collect(),
        recall_rotation: ROTATION_RECALL_DEG.iter().map(|&d| Recall { metres: f64::INFINITY, degrees: d, fraction: share(errors, |e| e.1 <= d) }).collect(),
    }
}

fn share(errors: &[PoseError], keep: impl Fn(&PoseError) -> bool) -> f64 {
    if errors.is_empty() {
        0.0
    } else {
        errors.iter().filter(|e| keep(e)).count() as f64 / errors.len() as f64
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

/// A scene's name, pairloc's errors, the top-1 baseline's errors, fusion's errors, the results.
type SceneResults = (String, Vec<PoseError>, Vec<PoseError>, Vec<PoseError>, Vec<Localization>);

/// Localizes every test image and compares with its pose.
pub fn evaluate(
    localizer: &mut Localizer,
    test: &[PosedImage],
    map_poses: &[Pose],
    neighbours: usize,
    oracle: bool,
    batch: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Report> {
    let by_path: HashMap<&std::path::Path, &PosedImage> = test.iter().map(|t| (t.path.as_path(), t)).collect();
    let paths: Vec<PathBuf> = test.iter().map(|t| t.path.clone()).collect();
    // Per scene: name, pairloc's errors, the top-1 baseline's errors, the results.
    let mut per_scene: Vec<SceneResults> = Vec::new();
    let mut skipped = Vec::new();
    let mut report_bad = |p: &std::path::Path, _: &crate::Error| skipped.push(p.display().to_string());
    let prepare = if localizer.needs_gray() { Prepare::TensorAndGray } else { Prepare::Tensor };
    // The oracle hands over as many true neighbours as retrieval would.
    let candidates = localizer.retrieved_count().max(neighbours);
    let mut done = 0;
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
            let fusion = pose_error(&loc.fused.pose, &truth.pose);
            let slot = match per_scene.iter().position(|s| s.0 == truth.scene) {
                Some(i) => i,
                None => {
                    per_scene.push((truth.scene.clone(), Vec::new(), Vec::new(), Vec::new(), Vec::new()));
                    per_scene.len() - 1
                }
            };
            per_scene[slot].1.push(ours);
            per_scene[slot].2.push(base);
            per_scene[slot].3.push(fusion);
            per_scene[slot].4.push(loc);
        }
        done += batch_paths.len();
        progress(done, paths.len());
        Ok(())
    })?;
    let geometric = localizer.mode() != RelPoseMode::Learned;
    let scene = |name: &str, ours: &[PoseError], base: &[PoseError], fusion: &[PoseError], results: &[&Localization]| SceneReport {
        scene: name.to_string(),
        pairloc: stats(ours),
        retrieval_baseline: stats(base),
        fusion: geometric.then(|| stats(fusion)),
        pairs: PairCounts::of(results),
        sources: SourceCounts::of(results),
        confidence: ConfidenceStats::of(results, ours),
        errors: ours.to_vec(),
    };
    let all_ours: Vec<PoseError> = per_scene.iter().flat_map(|s| s.1.iter().copied()).collect();
    let all_base: Vec<PoseError> = per_scene.iter().flat_map(|s| s.2.iter().copied()).collect();
    let all_fusion: Vec<PoseError> = per_scene.iter().flat_map(|s| s.3.iter().copied()).collect();
    let all_results: Vec<&Localization> = per_scene.iter().flat_map(|s| s.4.iter()).collect();
    Ok(Report {
        relpose: localizer.mode().name().to_string(),
        oracle,
        neighbours,
        scenes: per_scene.iter().map(|(n, o, b, f, r)| scene(n, o, b, f, &r.iter().collect::<Vec<_>>())).collect(),
        overall: scene("overall", &all_ours, &all_base, &all_fusion, &all_results),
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

/// The geometric modes' second table: fine recalls of pairloc's poses and
/// of fusion's from the same pairs, where the poses came from, and how the
/// good ones fared; empty in learned mode.
pub fn solve_table(report: &Report) -> String {
    if report.overall.fusion.is_none() {
        return String::new();
    }
    let pct = |r: &[Recall]| r.iter().map(|r| format!("{:.0}", r.fraction * 100.0)).collect::<Vec<_>>().join("/");
    let mut out = format!(
        "{:<16} | {:>17} {:>11} {:>8} | {:>17} {:>11} | {:>13} | {:>16}\n",
        "scene", "pairloc m / deg", "% 2/5/10cm", "% 1/2/5d", "fusion m / deg", "% 2/5/10cm", "all/fus/lrn/rt", "good (>0.5 m)"
    );
    for s in report.scenes.iter().chain(std::iter::once(&report.overall)) {
        let Some(f) = &s.fusion else { continue };
        let (p, c, src) = (&s.pairloc, &s.confidence, &s.sources);
        out.push_str(&format!(
            "{:<16} | {:>8.3} / {:>6.2} {:>11} {:>8} | {:>8.3} / {:>6.2} {:>11} | {:>13} | {:>16}\n",
            s.scene,
            p.median_translation_m,
            p.median_rotation_deg,
            pct(&p.recall_translation),
            pct(&p.recall_rotation),
            f.median_translation_m,
            f.median_rotation_deg,
            pct(&f.recall_translation),
            format!("{}/{}/{}/{}", src.all_matches, src.fusion, src.learned, src.retrieval),
            format!("{} ({})", c.good, c.good_but_off),
        ));
    }
    out
}
