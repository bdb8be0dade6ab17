//! Geometric relative poses of (map image, query) pairs, the second source
//! beside the learned head (Zhou et al., ICRA 2020, "To Learn or Not to
//! Learn: Visual Localization from Essential Matrices"):
//!
//! ```text
//! query grey image ─→ SIFT / RootSIFT (features)                    GPU, on a thread beside the backbone
//! candidates' features ←─ kept on the device from earlier rounds     GPU (matching::store)
//!                      ←─ or the map's feature file (only those read)  disk, then uploaded once
//! all (candidate, query) pairs of a round ─→ nearest two            GPU, one submission: all rows,
//!   ─→ ratio test + mutual check (matching)                           then the picked rows back
//!   ─→ 5-point RANSAC + refinement (geometry::twoview)              CPU, pairs side by side
//!   ─→ dR, world direction of C_query - C_map, inliers
//! ```
//!
//! [`select_spread`] then keeps the N verified candidates with the most
//! inliers whose rays to the query cross at wide angles: triangulation
//! needs them, and the top retrieved images are often consecutive frames
//! of one walk.

use crate::data::feature_file::{FeatureFile, FeatureRecord};
use crate::error::{Error, Result};
use crate::features::{Extractor, FeatureOptions, Features, Gray};
use crate::geometry::camera::{Camera, Intrinsics};
use crate::geometry::twoview::{Rejection, RelativeGeometry, TwoView, TwoViewOptions};
use crate::geometry::{Rot, Vec3};
use crate::gpu::Gpu;
use crate::matching::store::{CallSet, KeptSets, Placed};
use crate::matching::{MatchOptions, Matcher};
use crate::multiview::Correspondence;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
// std's Instant panics in a browser (wasm32 has no clock); web-time's is std's on native.
use web_time::Instant;

/// A candidate count within what retrieval returns (1..=MAX_TOP); `name`
/// is the option as the caller spells it (`--candidates`, `candidates`).
pub fn checked_candidates(name: &str, n: usize) -> Result<usize> {
    if !(1..=crate::retrieval::MAX_TOP).contains(&n) {
        return Err(Error::Invalid(format!("{name} must be 1..={}, got {n}", crate::retrieval::MAX_TOP)));
    }
    Ok(n)
}

/// Settings of the geometric path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeometryOptions {
    /// Map images retrieved per query and verified at most (hloc's
    /// re-ranking): the N fused are chosen among the verified by inliers
    /// and spread, and the multi-view solve reads them all. 30: on the
    /// demo building, 10 -> 30 took the unseen room4 from 2.37 to 0.009 m
    /// median (its right images are often ranked 11-30). In rounds of 10
    /// the demo's frame costs about 10 % more than at 10; a place whose
    /// queries rarely settle pays up to 1.75x (the hybrid bench's room).
    pub candidates: usize,
    /// Candidates verified per round ([`Verifier::check`]); a query stops
    /// after the round that settles it. 10: the default count before
    /// rounds, which settles most frames of a place the descriptor knows.
    pub round: usize,
    /// A query is settled when a good multi-view solve (the localizer's
    /// `good_sigma_m` and `good_min_inliers`) stands on this many map
    /// images: 3, one more than a centre needs, so that one wrong image
    /// cannot carry it alone.
    pub settle_views: usize,
    /// Kept neighbours' rays (map centre, direction to the query) differ
    /// by at least this angle while enough verified candidates remain;
    /// the others fill in after. Triangulation error grows as 1 / sin of
    /// the angle between rays: consecutive frames of one walk 3 m away,
    /// a few centimetres apart, gave rays 1-2 degrees apart and metres of
    /// error from 1-degree directions. Scale-free, unlike a spacing in metres.
    pub min_ray_angle_deg: f64,
    /// The queries' SIFT (the map's features are its feature file's, as
    /// `map build` made them). A lower `max_keypoints` here makes every
    /// pair's matching cheaper, at the accuracy's cost: the hybrid bench's
    /// room at 30 candidates went from 245 ms p50 at 1024 to 210 at 768
    /// and 179 at 512, and its timed frames from 0.52 m median to 1.38
    /// and 1.26 (docs/performance.md, 2026-12-21).
    pub features: FeatureOptions,
    /// Queries whose pixels are finer than the map's are described at the
    /// map's scale ([`Verifier`]'s `query_sift_scale`); false: as given.
    /// True: a phone photo against a map of video frames verifies where
    /// at its own size it does not.
    pub match_query_scale: bool,
    pub matching: MatchOptions,
    pub twoview: TwoViewOptions,
    /// Verified pairs whose implied query rotation is further than this
    /// from the consensus are dropped before selection (degrees). True
    /// pairs agree within ~1 degree; pairs verified on repeated textures
    /// of another room were 7-24 degrees off in the demo building, inside
    /// the fusion's 20-degree vote.
    pub rotation_consensus_deg: f64,
    /// The query camera; `None`: the map's, where it holds exactly one
    /// camera at the query's image size.
    pub query_camera: Option<Camera>,
}

impl Default for GeometryOptions {
    fn default() -> Self {
        GeometryOptions {
            candidates: 30,
            round: 10,
            settle_views: 3,
            min_ray_angle_deg: 10.0,
            rotation_consensus_deg: 5.0,
            features: FeatureOptions::default(),
            match_query_scale: true,
            matching: MatchOptions::default(),
            twoview: TwoViewOptions::default(),
            query_camera: None,
        }
    }
}

/// The outcome of verifying one pair.
#[derive(Clone, Debug, PartialEq)]
pub struct PairCheck {
    /// Mutual ratio-test matches.
    pub matches: usize,
    /// The pose, or why there is none.
    pub geometry: std::result::Result<RelativeGeometry, Rejection>,
    /// The inliers of the two-view model in normalised coordinates of
    /// each camera (empty where it gave no pose): the multi-view solve's input.
    pub inliers: Vec<Correspondence>,
}

/// Every pair of one query, and the query camera's focal length (pixels)
/// that the multi-view solve measures its errors in.
#[derive(Clone, Debug, PartialEq)]
pub struct QueryChecks {
    pub pairs: Vec<PairCheck>,
    pub focal_px: f64,
}

impl PairCheck {
    pub fn inlier_count(&self) -> usize {
        self.geometry.as_ref().map_or(0, |g| g.inliers)
    }
}

/// Time per stage of one batch.
#[derive(Clone, Copy, Debug, Default)]
pub struct GeometryTimes {
    pub features: Duration,
    pub matching: Duration,
    pub ransac: Duration,
}

/// Features, matcher and solver of a map.
pub struct Verifier {
    file: FeatureFile,
    extractor: Extractor,
    matcher: Matcher,
    /// The map images' features last matched, their descriptors on the
    /// matcher's device (all of them where they fit: see
    /// [`Matcher::kept_sets`]); `None` where not one image fits.
    kept: Option<KeptSets<PathBuf, FeatureRecord>>,
    twoview: TwoView,
    options: GeometryOptions,
    /// The map images' focal length in the pixels SIFT saw them at
    /// (their cameras' median); `None`: the file holds no camera.
    map_sift_focal_px: Option<f64>,
}

/// Half of SIFT's step between layers, 2^(1/6): scales closer than this
/// meet within SIFT's own sampling.
const HALF_SIFT_LAYER: f64 = 1.122_462_048_309_373;

/// The median of the map cameras' focal lengths (mean of fx and fy), each
/// in the pixels SIFT saw its images at (`max_image_side`'s scale).
fn map_sift_focal_px(file: &FeatureFile, max_image_side: usize) -> Option<f64> {
    let mut focals: Vec<f64> = file
        .cameras()
        .iter()
        .map(|(w, h, k)| k.focal_px() * crate::features::sift_scale(*w as usize, *h as usize, max_image_side))
        .filter(|f| f.is_finite() && *f > 0.0)
        .collect();
    focals.sort_by(f64::total_cmp);
    focals.get(focals.len() / 2).copied()
}

impl Verifier {
    /// The queries' SIFT runs on [`Gpu::beside`] `gpu` (its own device on
    /// lavapipe): the localizer extracts it on another thread while `gpu`
    /// runs the frame's backbone submission. Matching runs on `gpu`.
    pub fn new(gpu: Arc<Gpu>, file: FeatureFile, options: GeometryOptions) -> Result<Self> {
        let matcher = Matcher::new(gpu.clone());
        Ok(Verifier {
            extractor: Extractor::for_worker(options.features, &gpu, 1),
            kept: matcher.kept_sets(file.images(), file.max_record_keypoints())?,
            matcher,
            twoview: TwoView::new(options.twoview),
            map_sift_focal_px: map_sift_focal_px(&file, options.features.max_image_side),
            file,
            options,
        })
    }

    /// The scale a query is described at: its pixels brought to the map's
    /// (`map_sift_focal_px`) where they are finer by more than half of
    /// SIFT's layer step (2^(1/6)), else 1 (and `max_image_side`'s cap).
    /// SIFT is built to match across scales, but on renders it did not
    /// reliably: four 640x480 test frames scaled up 5x against a map of
    /// 160 such renders (tests/geometric_localize.rs) gave 340-585 solve
    /// inliers each brought to the map's pixels, 0-39 at 1.5x and 0 at
    /// 2x and 2.5x. Another room's frame at 1.5x / 2x / 3x / 4x / 6.3x:
    /// 277 / 337 / 297 / 275 / 189 inliers, 1.0-2.2 cm off but 10.6 at 3x
    /// (at its own size, capped at 1600: 357 / 352 / 280 / 248 / 210).
    fn query_sift_scale(&self, gray: &Gray, k: &Intrinsics) -> f64 {
        let Some(map_focal) = self.map_sift_focal_px.filter(|_| self.options.match_query_scale) else { return 1.0 };
        let seen = k.focal_px() * crate::features::sift_scale(gray.width, gray.height, self.options.features.max_image_side);
        if seen > map_focal * HALF_SIFT_LAYER {
            map_focal / k.focal_px()
        } else {
            1.0
        }
    }

    /// The matcher (its kernel and tile, for reports).
    pub fn matcher(&self) -> &Matcher {
        &self.matcher
    }

    /// How many map images' descriptors stay on the device between
    /// rounds, and the rows each slot holds (`None`: none are kept).
    pub fn kept_capacity(&self) -> Option<(usize, usize)> {
        self.kept.as_ref().map(|k| (k.slots(), k.slot_rows()))
    }

    pub fn options(&self) -> GeometryOptions {
        self.options
    }

    /// The map's feature file, as opened.
    pub fn feature_file(&self) -> &FeatureFile {
        &self.file
    }

    /// The queries' local features and cameras, for any number of
    /// [`Verifier::check`] rounds.
    pub fn extract_queries(&mut self, queries: &[Gray]) -> Result<Vec<QueryFeatures>> {
        crate::gpu::block_on(self.extract_queries_async(queries))
    }

    /// [`Verifier::extract_queries`], awaiting the device.
    pub async fn extract_queries_async(&mut self, queries: &[Gray]) -> Result<Vec<QueryFeatures>> {
        let mut out = Vec::with_capacity(queries.len());
        for gray in queries {
            let (camera, k) = self.query_camera(gray)?;
            let features = self.extractor.detect_scaled_async(gray, self.query_sift_scale(gray, &k)).await?.into_features();
            out.push(QueryFeatures { points: camera.undistort_points(&k, &features.keypoints), camera: k, features });
        }
        Ok(out)
    }

    /// Checks every (candidate, query) pair: `candidates[q]` are the map
    /// paths (as stored) of `query_sets[q]`'s candidates; all pairs in one
    /// matching submission (`features` time stays 0: extraction is
    /// [`Verifier::extract_queries`]'s).
    pub fn check(&mut self, query_sets: &[&QueryFeatures], candidates: &[Vec<PathBuf>]) -> Result<(Vec<QueryChecks>, GeometryTimes)> {
        crate::gpu::block_on(self.check_async(query_sets, candidates))
    }

    /// [`Verifier::check`], awaiting the device.
    pub async fn check_async(&mut self, query_sets: &[&QueryFeatures], candidates: &[Vec<PathBuf>]) -> Result<(Vec<QueryChecks>, GeometryTimes)> {
        let mut times = GeometryTimes::default();
        let t = Instant::now();
        // The candidates' records: kept ones where they lie, the others read.
        let paths: Vec<PathBuf> = candidates.iter().flatten().cloned().collect();
        let file = &mut self.file;
        let placed = match &mut self.kept {
            Some(kept) => kept.admit(&self.matcher, &paths, |p| file.read(p))?,
            None => paths.iter().map(|p| Ok(file.read(p)?.map_or(Placed::Missing, Placed::Loaded))).collect::<Result<Vec<_>>>()?,
        };
        // Sets: queries first, then every candidate of every query.
        let mut sets: Vec<CallSet> = query_sets.iter().map(|q| CallSet::Fresh(&q.features)).collect();
        let mut pairs = Vec::new();
        let mut owner = Vec::with_capacity(placed.len());
        for (q, paths) in candidates.iter().enumerate() {
            owner.extend(std::iter::repeat_n(q, paths.len()));
        }
        for (p, &q) in placed.iter().zip(&owner) {
            let set = match p {
                Placed::Kept(slot) => CallSet::Kept(*slot),
                Placed::Loaded(record) => CallSet::Fresh(&record.features),
                Placed::Missing => continue,
            };
            pairs.push((sets.len(), q));
            sets.push(set);
        }
        let matches = match &mut self.kept {
            Some(kept) => self.matcher.match_kept_async(kept, &sets, &pairs, &self.options.matching).await?,
            None => {
                let fresh: Vec<&Features> = sets
                    .iter()
                    .map(|s| match s {
                        CallSet::Fresh(f) => *f,
                        CallSet::Kept(_) => unreachable!("without a store every set is loaded"),
                    })
                    .collect();
                self.matcher.match_pairs_async(&fresh, &pairs, &self.options.matching).await?
            }
        };
        times.matching = t.elapsed();
        let t = Instant::now();
        let kept = self.kept.as_ref();
        // Every pair's points first, then the solver over all of them at once.
        let mut next = matches.into_iter();
        let jobs: Vec<Option<PairJob>> = placed
            .iter()
            .zip(&owner)
            .map(|(p, &q)| {
                let rec = placed_record(kept, p)?;
                let m = next.next().expect("one match list per pair");
                let query = query_sets[q];
                Some(PairJob {
                    map_points: m.iter().map(|&(a, _)| to_f64(rec.features.keypoints[a as usize])).collect(),
                    query_points: m.iter().map(|&(_, b)| query.points[b as usize]).collect(),
                    map_camera: rec.camera,
                    query_camera: query.camera,
                })
            })
            .collect();
        let mut checks = solve_pairs(&self.twoview, &jobs).into_iter();
        let out = candidates
            .iter()
            .zip(query_sets)
            .map(|(paths, q)| QueryChecks { pairs: checks.by_ref().take(paths.len()).collect(), focal_px: q.focal_px() })
            .collect();
        times.ransac = t.elapsed();
        Ok((out, times))
    }

    /// The query's camera and its intrinsics at the image's size.
    fn query_camera(&self, gray: &Gray) -> Result<(Camera, Intrinsics)> {
        let (w, h) = (gray.width as u32, gray.height as u32);
        if let Some(camera) = self.options.query_camera {
            let k = camera.for_image(w, h).map_err(|why| Error::Frame(format!("--intrinsics: {why}")))?;
            return Ok((camera, k));
        }
        let at_size = self.file.cameras_at(w, h);
        match at_size.as_slice() {
            [k] => Ok((Camera::pinhole(*k, Some((w, h))), *k)),
            [] => Err(Error::Frame(format!(
                "a {w}x{h} query, and the map holds no camera at that size: pass the query camera (--intrinsics fx,fy,cx,cy or 7scenes)"
            ))),
            many => Err(Error::Frame(format!(
                "a {w}x{h} query, and the map holds {} cameras at that size: pass the query camera (--intrinsics fx,fy,cx,cy)",
                many.len()
            ))),
        }
    }
}

/// A query's local features, their undistorted positions and its camera.
pub struct QueryFeatures {
    points: Vec<[f64; 2]>,
    camera: Intrinsics,
    features: Features,
}

impl QueryFeatures {
    /// The query camera's focal length, pixels (mean of fx and fy).
    pub fn focal_px(&self) -> f64 {
        self.camera.focal_px()
    }
}

/// One matched (map image, query) pair, ready for the solver.
struct PairJob {
    map_points: Vec<[f64; 2]>,
    query_points: Vec<[f64; 2]>,
    map_camera: Intrinsics,
    query_camera: Intrinsics,
}

/// The record a candidate was placed with, `None` where the file has none.
fn placed_record<'a>(kept: Option<&'a KeptSets<PathBuf, FeatureRecord>>, placed: &'a Placed<FeatureRecord>) -> Option<&'a FeatureRecord> {
    match placed {
        Placed::Kept(slot) => kept.and_then(|k| k.payload(*slot)),
        Placed::Loaded(record) => Some(record),
        Placed::Missing => None,
    }
}

/// The solver on every pair (`None`: the map image has no features),
/// results in order. Natively the pairs run on rayon's pool, so that the
/// 10 pairs of a query keep both cores busy (kornia's solver itself runs
/// its two RANSACs side by side, the 5-point one the longer); each pair
/// draws its own samples, so the results do not depend on the order.
fn solve_pairs(twoview: &TwoView, jobs: &[Option<PairJob>]) -> Vec<PairCheck> {
    let solve = |job: &Option<PairJob>| match job {
        None => PairCheck { matches: 0, geometry: Err(Rejection::TooFewMatches), inliers: Vec::new() },
        Some(j) => match twoview.estimate_with_inliers(&j.map_points, &j.query_points, &j.map_camera, &j.query_camera) {
            Ok((g, flags)) => PairCheck { matches: j.map_points.len(), geometry: Ok(g), inliers: j.normalised_inliers(&flags) },
            Err(why) => PairCheck { matches: j.map_points.len(), geometry: Err(why), inliers: Vec::new() },
        },
    };
    #[cfg(not(target_arch = "wasm32"))]
    {
        use rayon::prelude::*;
        jobs.par_iter().map(solve).collect()
    }
    #[cfg(target_arch = "wasm32")]
    {
        jobs.iter().map(solve).collect()
    }
}

impl PairJob {
    /// The flagged matches in each camera's normalised coordinates.
    fn normalised_inliers(&self, flags: &[bool]) -> Vec<Correspondence> {
        let normalise = |p: &[f64; 2], k: &Intrinsics| [(p[0] - k.cx) / k.fx, (p[1] - k.cy) / k.fy];
        self.map_points
            .iter()
            .zip(&self.query_points)
            .zip(flags)
            .filter(|(_, &inlier)| inlier)
            .map(|((m, q), _)| Correspondence { map: normalise(m, &self.map_camera), query: normalise(q, &self.query_camera) })
            .collect()
    }
}

fn to_f64(p: [f32; 2]) -> [f64; 2] {
    [p[0] as f64, p[1] as f64]
}

/// A verified candidate as the selection sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Two-view inliers; 0: not verified, never picked.
    pub inliers: usize,
    /// World direction from the map image to the query; `None`: rotation only.
    pub direction: Option<Vec3>,
    /// The query's rotation this pair implies, `R_map dR`.
    pub rotation: Rot,
}

/// Drops (sets to 0 inliers) the verified candidates whose implied query
/// rotation is more than `threshold_deg` from the consensus: the candidate
/// whose agreeing set (itself included) holds the most inliers. Repeated
/// textures verify wrong pairs with a few tens of inliers; they disagree
/// with the true ones by tens of degrees.
pub fn keep_rotation_consensus(candidates: &mut [Candidate], threshold_deg: f64) {
    let agrees = |a: &Candidate, b: &Candidate| a.rotation.angle_to(&b.rotation).to_degrees() <= threshold_deg;
    let support = |c: &Candidate| candidates.iter().filter(|o| o.inliers > 0 && agrees(c, o)).map(|o| o.inliers).sum::<usize>();
    let best = (0..candidates.len()).filter(|&i| candidates[i].inliers > 0).max_by_key(|&i| (support(&candidates[i]), std::cmp::Reverse(i)));
    let Some(best) = best else { return };
    let anchor = candidates[best];
    for c in candidates.iter_mut() {
        if c.inliers > 0 && !agrees(&anchor, c) {
            c.inliers = 0;
        }
    }
}

/// Indices of up to `n` candidates to fuse. Candidates with a direction
/// come first, most inliers first (ties to the better retrieved); one whose
/// direction is within `min_angle_deg` of a kept one's waits. Then the
/// waiting, then the rotation-only ones, in the same order, fill up to `n`.
pub fn select_spread(candidates: &[Candidate], n: usize, min_angle_deg: f64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..candidates.len()).filter(|&i| candidates[i].inliers > 0).collect();
    order.sort_by(|&a, &b| candidates[b].inliers.cmp(&candidates[a].inliers).then(a.cmp(&b)));
    let min_cos = min_angle_deg.to_radians().cos();
    let (mut kept, mut waiting, mut rotation_only) = (Vec::new(), Vec::new(), Vec::new());
    for i in order {
        let Some(d) = candidates[i].direction else {
            rotation_only.push(i);
            continue;
        };
        let parallel = kept.iter().any(|&k: &usize| candidates[k].direction.is_some_and(|e| e.dot(&d) > min_cos));
        if parallel || kept.len() == n {
            waiting.push(i);
        } else {
            kept.push(i);
        }
    }
    let room = n.saturating_sub(kept.len());
    kept.extend(waiting.into_iter().chain(rotation_only).take(room));
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(inliers: usize, deg: f64) -> Candidate {
        let d = Vec3::new(deg.to_radians().cos(), deg.to_radians().sin(), 0.0);
        Candidate { inliers, direction: Some(d), rotation: Rot::identity() }
    }

    #[test]
    fn selection_prefers_inliers_and_wide_ray_angles() {
        // 0 and 1 nearly parallel (2 deg), 2 unverified, 3 at 30 deg, 4 rotation only.
        let mut c = vec![ray(100, 0.0), ray(90, 2.0), ray(0, 60.0), ray(40, 30.0), ray(50, 0.0)];
        c[4].direction = None;
        assert_eq!(select_spread(&c, 2, 10.0), vec![0, 3]);
        // Room left over: the parallel one, then the rotation-only one; never the unverified.
        assert_eq!(select_spread(&c, 5, 10.0), vec![0, 3, 1, 4]);
        assert!(select_spread(&[ray(0, 0.0)], 5, 10.0).is_empty());
    }

    #[test]
    fn rotation_consensus_drops_the_disagreeing() {
        let turned = |inliers, deg: f64| Candidate { rotation: Rot::from_euler_angles(0.0, 0.0, deg.to_radians()), ..ray(inliers, 0.0) };
        // Two agreeing (80 + 60 inliers) against one with more inliers alone (100).
        let mut c = vec![turned(100, 45.0), turned(80, 0.0), turned(60, 5.0), turned(0, 90.0)];
        keep_rotation_consensus(&mut c, 20.0);
        assert_eq!(c.iter().map(|x| x.inliers).collect::<Vec<_>>(), vec![0, 80, 60, 0]);
    }
}
