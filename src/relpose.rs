//! Geometric relative poses of (map image, query) pairs, the second source
//! beside the learned head (Zhou et al., ICRA 2020, "To Learn or Not to
//! Learn: Visual Localization from Essential Matrices"):
//!
//! ```text
//! query grey image ─→ SIFT / RootSIFT (features)                    CPU
//! candidates' features ←─ the map's feature file (only those read)  disk
//! all (candidate, query) pairs of a batch ─→ nearest two, both ways GPU, one submission
//!   ─→ ratio test + mutual check (matching)                         CPU
//!   ─→ 5-point RANSAC + refinement (geometry::twoview)              CPU
//!   ─→ dR, world direction of C_query - C_map, inliers
//! ```
//!
//! [`select_spread`] then keeps the N verified candidates with the most
//! inliers whose centres lie apart: triangulation needs baselines, and the
//! top retrieved images are often consecutive frames of one walk.

use crate::data::feature_file::FeatureFile;
use crate::error::{Error, Result};
use crate::features::{Extractor, FeatureOptions, Features, Gray};
use crate::geometry::camera::{Camera, Intrinsics};
use crate::geometry::twoview::{Rejection, RelativeGeometry, TwoView, TwoViewOptions};
use crate::geometry::Vec3;
use crate::gpu::Gpu;
use crate::matching::{MatchOptions, Matcher};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Settings of the geometric path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeometryOptions {
    /// Map images retrieved and verified per query (hloc's re-ranking):
    /// the N fused are chosen among them by inliers and spread.
    pub candidates: usize,
    /// Kept neighbours' centres are at least this far apart (metres) while
    /// enough verified candidates remain; closer ones fill in after.
    pub min_spacing_m: f64,
    pub features: FeatureOptions,
    pub matching: MatchOptions,
    pub twoview: TwoViewOptions,
    /// The query camera; `None`: the map's, where it holds exactly one
    /// camera at the query's image size.
    pub query_camera: Option<Camera>,
}

impl Default for GeometryOptions {
    fn default() -> Self {
        GeometryOptions {
            candidates: 10,
            min_spacing_m: 0.25,
            features: FeatureOptions::default(),
            matching: MatchOptions::default(),
            twoview: TwoViewOptions::default(),
            query_camera: None,
        }
    }
}

/// The outcome of verifying one pair.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairCheck {
    /// Mutual ratio-test matches.
    pub matches: usize,
    /// The pose, or why there is none.
    pub geometry: std::result::Result<RelativeGeometry, Rejection>,
}

impl PairCheck {
    pub fn inliers(&self) -> usize {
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
    twoview: TwoView,
    options: GeometryOptions,
}

impl Verifier {
    pub fn new(gpu: Arc<Gpu>, file: FeatureFile, options: GeometryOptions) -> Self {
        Verifier {
            extractor: Extractor::new(options.features),
            matcher: Matcher::new(gpu),
            twoview: TwoView::new(options.twoview),
            file,
            options,
        }
    }

    pub fn options(&self) -> GeometryOptions {
        self.options
    }

    /// Checks every (candidate, query) pair: `candidates[q]` are the map
    /// paths (as stored) of query `q`'s candidates.
    pub fn verify(&mut self, queries: &[Gray], candidates: &[Vec<PathBuf>]) -> Result<(Vec<Vec<PairCheck>>, GeometryTimes)> {
        let mut times = GeometryTimes::default();
        let t = Instant::now();
        let mut query_sets = Vec::with_capacity(queries.len());
        for gray in queries {
            let camera = self.query_camera(gray)?;
            let features = self.extractor.extract(gray)?;
            query_sets.push((undistorted(&features, &camera.0, &camera.1), camera.1, features));
        }
        times.features = t.elapsed();
        let t = Instant::now();
        let mut records = Vec::new();
        for paths in candidates {
            records.push(paths.iter().map(|p| self.file.read(p)).collect::<Result<Vec<_>>>()?);
        }
        // Sets: queries first, then every candidate of every query.
        let mut sets: Vec<&Features> = query_sets.iter().map(|q| &q.2).collect();
        let mut pairs = Vec::new();
        for (q, recs) in records.iter().enumerate() {
            for r in recs.iter().flatten() {
                pairs.push((sets.len(), q));
                sets.push(&r.features);
            }
        }
        let matches = self.matcher.match_pairs(&sets, &pairs, &self.options.matching)?;
        times.matching = t.elapsed();
        let t = Instant::now();
        let mut out = Vec::with_capacity(queries.len());
        let mut next = matches.into_iter();
        for (q, recs) in records.iter().enumerate() {
            let (query_points, query_k, _) = &query_sets[q];
            let checks = recs
                .iter()
                .map(|rec| match rec {
                    None => PairCheck { matches: 0, geometry: Err(Rejection::TooFewMatches) },
                    Some(rec) => {
                        let m = next.next().expect("one match list per pair");
                        let map_points: Vec<[f64; 2]> = m.iter().map(|&(a, _)| to_f64(rec.features.keypoints[a as usize])).collect();
                        let query_pts: Vec<[f64; 2]> = m.iter().map(|&(_, b)| query_points[b as usize]).collect();
                        let geometry = self.twoview.estimate(&map_points, &query_pts, &rec.camera, query_k);
                        PairCheck { matches: m.len(), geometry }
                    }
                })
                .collect();
            out.push(checks);
        }
        times.ransac = t.elapsed();
        Ok((out, times))
    }

    /// The query's camera and its intrinsics at the image's size.
    fn query_camera(&self, gray: &Gray) -> Result<(Camera, Intrinsics)> {
        let (w, h) = (gray.width as u32, gray.height as u32);
        if let Some(camera) = self.options.query_camera {
            let k = camera.for_image(w, h).map_err(|why| Error::Invalid(format!("--intrinsics: {why}")))?;
            return Ok((camera, k));
        }
        let at_size = self.file.cameras_at(w, h);
        match at_size.as_slice() {
            [k] => Ok((Camera::pinhole(*k, Some((w, h))), *k)),
            [] => Err(Error::Invalid(format!(
                "a {w}x{h} query, and the map holds no camera at that size: pass the query camera (--intrinsics fx,fy,cx,cy or 7scenes)"
            ))),
            many => Err(Error::Invalid(format!(
                "a {w}x{h} query, and the map holds {} cameras at that size: pass the query camera (--intrinsics fx,fy,cx,cy)",
                many.len()
            ))),
        }
    }
}

fn to_f64(p: [f32; 2]) -> [f64; 2] {
    [p[0] as f64, p[1] as f64]
}

/// Keypoints with the lens distortion undone (pixels of the same pinhole).
pub fn undistorted(features: &Features, camera: &Camera, k: &Intrinsics) -> Vec<[f64; 2]> {
    features
        .keypoints
        .iter()
        .map(|&p| {
            let (x, y) = camera.undistort(k, p[0] as f64, p[1] as f64);
            [x, y]
        })
        .collect()
}

/// Indices of up to `n` candidates to fuse. `candidates[i]` is
/// `(inliers, centre)` (0 inliers: unverified, never picked). Most inliers
/// first (ties to the better retrieved); a candidate within `min_spacing`
/// of one already kept waits, and the waiting fill in, in the same order,
/// when fewer than `n` are spread apart.
pub fn select_spread(candidates: &[(usize, Vec3)], n: usize, min_spacing: f64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..candidates.len()).filter(|&i| candidates[i].0 > 0).collect();
    order.sort_by(|&a, &b| candidates[b].0.cmp(&candidates[a].0).then(a.cmp(&b)));
    let mut kept: Vec<usize> = Vec::new();
    let mut waiting = Vec::new();
    for i in order {
        if kept.len() == n {
            break;
        }
        let near = kept.iter().any(|&k| (candidates[k].1 - candidates[i].1).norm() < min_spacing);
        if near {
            waiting.push(i);
        } else {
            kept.push(i);
        }
    }
    kept.extend(waiting.into_iter().take(n.saturating_sub(kept.len())));
    kept
}
