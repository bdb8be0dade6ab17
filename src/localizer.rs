//! The real-time API: engine, map, head and the geometric verifier
//! together. One call per frame: preprocess, encode, retrieve, relative
//! poses (learned, geometric or both), fuse, and in the geometric modes
//! the pose from every match ([`crate::multiview`]) with its confidence.
//!
//! ```no_run
//! use pairloc::localizer::{Localizer, LocalizerOptions};
//! # fn main() -> pairloc::Result<()> {
//! let mut localizer = Localizer::open("models/pairloc-synth-r18.safetensors", "office.map".as_ref(), None, LocalizerOptions::default())?;
//! let frame = pairloc::nn::preprocess::load("frame.png".as_ref())?;
//! let found = localizer.localize(&frame)?;
//! // `good`: solved over every match, sigma within 5 cm, 300 matches or more, no rival place.
//! match found.solved.filter(|_| found.good) {
//!     Some(s) => println!("camera at {:?}, sigma {:.3} m ({} matches, {} map images)", found.pose.center, s.sigma_m, s.inliers, s.views),
//!     None => println!("camera near {:?} ({}; not good)", found.pose.center, found.source.name()),
//! }
//! # Ok(())
//! # }
//! ```

use crate::data::feature_file::{self, FeatureFile};
use crate::data::map_file::Map;
use crate::data::results::{ConfidenceRecord, NeighbourRecord, Record};
use crate::error::{Error, Result};
use crate::features::Gray;
use crate::fusion::rotation::l1_average;
use crate::fusion::{fuse, Fused, FusionOptions, Neighbour};
use crate::geometry::{Pose, Rot, Vec3};
use crate::gpu::Gpu;
use crate::nn::head::{DeviceRows, Head, RelativePose};
use crate::nn::head_weights::HeadWeights;
use crate::nn::preprocess::{Preprocess, Rgb8};
use crate::nn::resnet::Engine;
use crate::nn::model::Model;
use crate::nn::weights::BackboneWeights;
use crate::multiview::{SolveOptions, Solved, Unsolved, View};
use crate::relpose::{keep_rotation_consensus, select_spread, Candidate, GeometryOptions, PairCheck, QueryChecks, QueryFeatures, Verifier};
use crate::retrieval::{Hit, MapIndex, Precision, Query};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
// std's Instant panics in a browser (wasm32 has no clock); web-time's is std's on native.
use web_time::Instant;

/// Where relative poses come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RelPoseMode {
    /// The paper's regression head on the descriptor pair.
    Learned,
    /// Local features and a 5-point essential matrix only.
    Geometric,
    /// Geometric where a query's pairs verify (two rays or more), the head
    /// filling in where they do not.
    Hybrid,
}

impl RelPoseMode {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "learned" => Some(RelPoseMode::Learned),
            "geometric" => Some(RelPoseMode::Geometric),
            "hybrid" => Some(RelPoseMode::Hybrid),
            _ => None,
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            RelPoseMode::Learned => "learned",
            RelPoseMode::Geometric => "geometric",
            RelPoseMode::Hybrid => "hybrid",
        }
    }
}

/// How the query's pose is made from its verified pairs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseMethod {
    /// Geometric modes: every inlier match of every verified map image
    /// ([`crate::multiview`]), fusion where that cannot fix a centre.
    /// Learned mode always fuses.
    AllMatches,
    /// The paper's fusion of one relative pose per pair only.
    Fusion,
}

impl PoseMethod {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "all-matches" => Some(PoseMethod::AllMatches),
            "fusion" => Some(PoseMethod::Fusion),
            _ => None,
        }
    }
}

/// Where a frame's pose came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseSource {
    /// The multi-view solve over every match.
    AllMatches,
    /// The paper's fusion of verified (geometric) pairs, learned ones
    /// filling in where the mode allows.
    Fusion,
    /// The paper's fusion of the head's pairs alone.
    Learned,
    /// Nothing verified and no head: the best retrieved image's pose.
    Retrieval,
}

impl PoseSource {
    pub fn name(&self) -> &'static str {
        match self {
            PoseSource::AllMatches => "all_matches",
            PoseSource::Fusion => "fusion",
            PoseSource::Learned => "learned",
            PoseSource::Retrieval => "retrieval",
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct LocalizerOptions {
    /// Neighbours fused (the paper's N).
    pub top_n: usize,
    pub fusion: FusionOptions,
    /// How the map's descriptors are held on the device.
    pub precision: Precision,
    /// `None`: hybrid when the map has local features and the model a
    /// head, geometric with features but no head, learned otherwise.
    pub relpose: Option<RelPoseMode>,
    pub geometry: GeometryOptions,
    /// The GPU-resident query path (default on): backbone, normalisation,
    /// retrieval and the head recorded into one submission per batch, only
    /// the top N and the head's outputs read back; one host round trip per
    /// frame instead of three. Off: one submission per stage, each timed
    /// apart (benchmarks compare the two). Where the map's raw descriptors
    /// do not fit one storage binding (the head gathers its rows from
    /// them), the staged path runs either way.
    pub gpu_resident: bool,
    /// How verified pairs become the pose (geometric modes).
    pub pose: PoseMethod,
    pub solve: SolveOptions,
    /// A pose is "good" ([`Localization::good`]) when the multi-view solve
    /// made it with a position sigma at most this (metres), on at least
    /// `good_min_inliers` matches, and no runner-up fits as well.
    pub good_sigma_m: f64,
    pub good_min_inliers: usize,
}

impl Default for LocalizerOptions {
    fn default() -> Self {
        LocalizerOptions {
            top_n: FusionOptions::default().neighbours,
            fusion: FusionOptions::default(),
            precision: Precision::F32,
            relpose: None,
            geometry: GeometryOptions::default(),
            gpu_resident: true,
            pose: PoseMethod::AllMatches,
            solve: SolveOptions::default(),
            good_sigma_m: GOOD_SIGMA_M,
            good_min_inliers: GOOD_MIN_INLIERS,
        }
    }
}

/// The relative-pose mode a localizer runs: the one asked for, else hybrid
/// where the map has local features and the model a head, geometric with
/// features and no head, learned without features.
pub fn resolve_mode(requested: Option<RelPoseMode>, has_features: bool, has_head: bool) -> RelPoseMode {
    match (requested, has_features, has_head) {
        (Some(m), _, _) => m,
        (None, true, true) => RelPoseMode::Hybrid,
        (None, true, false) => RelPoseMode::Geometric,
        (None, false, _) => RelPoseMode::Learned,
    }
}

/// Time spent per stage for one frame (a batch's shared stages divided
/// evenly among its frames).
#[derive(Clone, Copy, Debug, Default)]
pub struct StageTimes {
    pub preprocess: Duration,
    pub encode: Duration,
    pub retrieve: Duration,
    pub head: Duration,
    /// The GPU-resident path's one submission: backbone, normalisation,
    /// retrieval and head together, not timed apart (`encode`, `retrieve`
    /// and `head` stay zero there).
    pub resident: Duration,
    /// Local features of the query (geometric modes).
    pub features: Duration,
    /// Reading candidates' features and matching them on the GPU.
    pub matching: Duration,
    /// Two-view RANSAC and refinement.
    pub ransac: Duration,
    pub fuse: Duration,
    /// The multi-view solve over every match (geometric modes).
    pub solve: Duration,
    /// Time two of the stages above ran side by side (the query's
    /// features during the GPU submission), counted in both: not a stage,
    /// [`StageTimes::total`] takes it off.
    pub overlap: Duration,
}

impl std::ops::AddAssign for StageTimes {
    fn add_assign(&mut self, other: StageTimes) {
        self.preprocess += other.preprocess;
        self.encode += other.encode;
        self.retrieve += other.retrieve;
        self.head += other.head;
        self.resident += other.resident;
        self.features += other.features;
        self.matching += other.matching;
        self.ransac += other.ransac;
        self.fuse += other.fuse;
        self.solve += other.solve;
        self.overlap += other.overlap;
    }
}

impl StageTimes {
    /// The frame's time: every stage, less the time two ran side by side.
    pub fn total(&self) -> Duration {
        self.stages().iter().map(|s| s.1).sum::<Duration>().saturating_sub(self.overlap)
    }

    /// (name, time) of every stage, in pipeline order.
    pub fn stages(&self) -> [(&'static str, Duration); 10] {
        [
            ("preprocess", self.preprocess),
            ("encode", self.encode),
            ("retrieve", self.retrieve),
            ("head", self.head),
            ("gpu submission", self.resident),
            ("features", self.features),
            ("matching", self.matching),
            ("ransac", self.ransac),
            ("fuse", self.fuse),
            ("solve", self.solve),
        ]
    }
}

/// How the relative pose of one fused pair was made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PairSource {
    /// The head's prediction.
    Learned,
    /// Essential matrix: rotation and direction.
    Geometric,
    /// Homography or no parallax: rotation only.
    RotationOnly,
    /// Nothing verified in geometric mode: the retrieved image's pose as is.
    Retrieval,
}

impl PairSource {
    pub fn name(&self) -> &'static str {
        match self {
            PairSource::Learned => "learned",
            PairSource::Geometric => "geometric",
            PairSource::RotationOnly => "rotation_only",
            PairSource::Retrieval => "retrieval",
        }
    }
}

/// One fused pair and its evidence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairEvidence {
    pub source: PairSource,
    /// Mutual ratio-test matches (0 where not verified).
    pub matches: usize,
    /// Inliers of the two-view model (0 where not verified).
    pub inliers: usize,
}

/// Where a frame was taken, and why pairloc thinks so.
#[derive(Clone, Debug)]
pub struct Localization {
    pub pose: Pose,
    pub fused: Fused,
    pub mode: RelPoseMode,
    /// The fused map images, in fusion order.
    pub neighbours: Vec<Hit>,
    /// Their relative poses (a rotation-only pair has a zero translation).
    pub predictions: Vec<RelativePose>,
    pub evidence: Vec<PairEvidence>,
    /// Retrieved map images, best first (the candidates of the geometric modes).
    pub retrieved: Vec<Hit>,
    /// Candidates the geometric modes matched and solved (the first
    /// `checked` of `retrieved`: [`GeometryOptions::round`] at a time
    /// until the query settled); 0 in learned mode. The frame's matching
    /// and RANSAC grow with it.
    pub checked: usize,
    /// What made `pose`.
    pub source: PoseSource,
    /// The multi-view solve's result where it made `pose`.
    pub solved: Option<Solved>,
    /// Why the multi-view solve did not make `pose`, where it ran.
    pub unsolved: Option<Unsolved>,
    /// A second solve over the verified map images that `solved` leaves
    /// out, where it stands on at least [`AMBIGUITY_SHARE`] of `solved`'s
    /// inliers: another place fits the photo as well (repeated furniture,
    /// a copied room), and the pose is not called good.
    pub runner_up: Option<Solved>,
    /// Solved over every match with a position sigma within
    /// [`LocalizerOptions::good_sigma_m`]: what an app that wants good
    /// poses only keeps.
    pub good: bool,
    pub times: StageTimes,
}

pub struct Localizer {
    engine: Engine,
    head: Option<Head>,
    verifier: Option<Verifier>,
    mode: RelPoseMode,
    index: MapIndex,
    map_poses: Vec<Pose>,
    map_paths: Vec<PathBuf>,
    map_descriptors: Vec<f32>,
    /// The map's raw descriptors on the device, for the head's gather on the
    /// GPU-resident path; `None` without a head, or where they do not fit
    /// one binding.
    device_map: Option<wgpu::Buffer>,
    preprocess: Preprocess,
    options: LocalizerOptions,
}

impl Localizer {
    /// Loads weights and a map made with them, and the map's feature file
    /// (`office.map` -> `office.features`) where there is one.
    pub fn open(weights: &str, map_path: &Path, adapter: Option<&str>, options: LocalizerOptions) -> Result<Self> {
        let Model { backbone, head, fingerprint, .. } = Model::load(weights)?;
        let map = Map::read(map_path)?;
        map.check_weights(&fingerprint, map_path)?;
        let features_path = feature_file::path_for_map(map_path);
        let features = if features_path.is_file() { Some(FeatureFile::open(&features_path)?) } else { None };
        let needs_features = matches!(options.relpose, Some(RelPoseMode::Geometric | RelPoseMode::Hybrid));
        if needs_features && features.is_none() {
            return Err(Error::Invalid(format!(
                "{}: no feature file {}; geometric relative poses need the map's local features: run `pairloc map add --map {} --dataset ...` with the map's dataset to add them, or use --relpose learned",
                map_path.display(),
                features_path.display(),
                map_path.display()
            )));
        }
        if head.is_none() && !matches!(options.relpose, Some(RelPoseMode::Geometric)) && features.is_none() {
            return Err(Error::Invalid(format!(
                "{weights}: no relative-pose head (head.* tensors) and {} has no local features: nothing gives relative poses",
                map_path.display()
            )));
        }
        let gpu = Arc::new(Gpu::new(adapter)?);
        let mut localizer = Self::new(gpu, &backbone, head.as_ref(), &map, options)?;
        if let Some(file) = features {
            localizer = localizer.with_features(file)?;
        }
        Ok(localizer)
    }

    /// A localizer in learned mode (with a head) or waiting for
    /// [`Localizer::with_features`].
    pub fn new(gpu: Arc<Gpu>, backbone: &BackboneWeights, head: Option<&HeadWeights>, map: &Map, options: LocalizerOptions) -> Result<Self> {
        if map.entries.is_empty() {
            return Err(Error::Invalid("the map has no images".into()));
        }
        let head_len = head.map_or(map.descriptor_len, |h| h.descriptor_len);
        if head_len != map.descriptor_len || backbone.descriptor_len() != map.descriptor_len {
            return Err(Error::Invalid(format!(
                "descriptor lengths differ: map {}, backbone {}, head {head_len}",
                map.descriptor_len,
                backbone.descriptor_len(),
            )));
        }
        let descriptors = map.descriptors();
        // Retrieval ranks by cosine similarity; the head takes raw features.
        let unit = crate::retrieval::normalized(&descriptors, map.descriptor_len);
        let fits_binding = (descriptors.len() * 4) as u64 <= gpu.limits.max_storage_buffer_binding_size.min(gpu.limits.max_buffer_size);
        let device_map = match head {
            Some(_) if options.gpu_resident && fits_binding => Some(gpu.storage_init("map descriptors (raw)", &descriptors)?),
            _ => None,
        };
        Ok(Localizer {
            index: MapIndex::new(gpu.clone(), &unit, map.descriptor_len, None, options.precision)?,
            engine: Engine::new(gpu.clone(), backbone)?,
            head: head.map(|h| Head::new(gpu, h)).transpose()?,
            verifier: None,
            mode: RelPoseMode::Learned,
            map_poses: map.entries.iter().map(|e| e.pose).collect(),
            map_paths: map.entries.iter().map(|e| e.path.clone()).collect(),
            map_descriptors: descriptors,
            device_map,
            preprocess: map.preprocess,
            options,
        }
        .with_mode())
    }

    /// Adds the map's local features: the geometric modes become available
    /// (and hybrid the default where there is a head). A file whose records
    /// were made for another map's images of the same paths is an error
    /// ([`FeatureFile::check_made_for`]).
    pub fn with_features(mut self, mut file: FeatureFile) -> Result<Self> {
        file.check_made_for(self.map_paths.iter().map(PathBuf::as_path).zip(&self.map_poses))?;
        let gpu = self.engine.gpu().clone();
        self.verifier = Some(Verifier::new(gpu, file, self.options.geometry)?);
        Ok(self.with_mode())
    }

    fn with_mode(mut self) -> Self {
        self.mode = resolve_mode(self.options.relpose, self.verifier.is_some(), self.head.is_some());
        self
    }

    pub fn mode(&self) -> RelPoseMode {
        self.mode
    }

    /// Switches the source of relative poses; an error where this
    /// localizer lacks what the mode needs (a head, the map's features).
    pub fn set_mode(&mut self, mode: RelPoseMode) -> Result<()> {
        match mode {
            RelPoseMode::Learned if self.head.is_none() => Err(Error::Invalid("learned relative poses need a model with a head".into())),
            RelPoseMode::Geometric | RelPoseMode::Hybrid if self.verifier.is_none() => {
                Err(Error::Invalid(format!("{} relative poses need the map's local features", mode.name())))
            }
            _ => {
                self.mode = mode;
                Ok(())
            }
        }
    }

    pub fn preprocess(&self) -> Preprocess {
        self.preprocess
    }

    pub fn map_pose(&self, index: u32) -> Pose {
        self.map_poses[index as usize]
    }

    /// Every map image's pose, in map order.
    pub fn map_poses(&self) -> &[Pose] {
        &self.map_poses
    }

    /// The result record of `found` (the `pairloc localize` outputs' row):
    /// `index` is the photo's position in its input, `image` its name.
    pub fn record<'a>(&self, found: &Localization, index: usize, image: &'a str) -> Record<'a> {
        Record {
            index,
            image,
            pose: found.pose,
            translation_inliers: found.fused.translation_inliers,
            rotation_inliers: found.fused.rotation_inliers,
            relpose: found.mode.name(),
            pose_source: found.source.name(),
            confidence: ConfidenceRecord {
                sigma_m: found.solved.map(|s| s.sigma_m),
                sigma_deg: found.solved.map(|s| s.sigma_deg),
                match_inliers: found.solved.map_or(0, |s| s.inliers),
                views: found.solved.map_or(0, |s| s.views),
                ambiguous: found.runner_up.is_some(),
                good: found.good,
            },
            neighbours: found
                .neighbours
                .iter()
                .zip(&found.evidence)
                .map(|(h, e)| NeighbourRecord { path: self.map_path(h.index).display().to_string(), score: h.score, source: e.source.name(), inliers: e.inliers })
                .collect(),
        }
    }

    /// A map image's descriptor as the map stores it (raw, not normalised).
    pub fn map_descriptor(&self, index: u32) -> &[f32] {
        let d = self.engine.descriptor_len();
        &self.map_descriptors[index as usize * d..][..d]
    }

    /// A map image's path as the map stores it.
    pub fn map_path(&self, index: u32) -> &Path {
        &self.map_paths[index as usize]
    }

    /// Do the frames of this mode need their grey images?
    pub fn needs_gray(&self) -> bool {
        self.mode != RelPoseMode::Learned
    }

    /// Localizes one decoded frame. Blocking: native builds (in a browser,
    /// [`Localizer::localize_async`]).
    pub fn localize(&mut self, image: &Rgb8) -> Result<Localization> {
        crate::gpu::block_on(self.localize_async(image))
    }

    /// [`Localizer::localize`], awaiting the device. In a browser only the
    /// GPU-resident path awaits: the staged path and the geometric modes
    /// read back blocking, so there they are an error.
    pub async fn localize_async(&mut self, image: &Rgb8) -> Result<Localization> {
        let t = Instant::now();
        let tensor = self.preprocess.tensor(image)?;
        let gray: Vec<Gray> = if self.needs_gray() { vec![Gray::from_rgb(image)] } else { Vec::new() };
        let prep = t.elapsed();
        let mut out = self.localize_frames_async(&tensor, &gray, 1).await?;
        let mut one = out.pop().expect("one frame in, one out");
        one.times.preprocess = prep;
        Ok(one)
    }

    /// Localizes `n` preprocessed frames (NCHW, the map's crop size) with
    /// their grey images (geometric modes; empty in learned mode): one
    /// encode, one retrieval, one head and one matching submission for the batch.
    pub fn localize_frames(&mut self, tensors: &[f32], grays: &[Gray], n: usize) -> Result<Vec<Localization>> {
        crate::gpu::block_on(self.localize_frames_async(tensors, grays, n))
    }

    /// [`Localizer::localize_frames`], where a frame that cannot be
    /// localized for its own reason ([`Error::Frame`]: a size the map holds
    /// no camera for, too large for SIFT on the adapter) is that frame's
    /// error and the others are localized: a batch that fails so goes again
    /// one frame at a time (such frames are rare; the batch is the fast
    /// path). Any other error is the whole batch's. What batch jobs call
    /// (`pairloc localize`, Python's and Ray's), so that one odd photo
    /// costs one record, not its batch or the job.
    pub fn localize_frames_each(&mut self, tensors: &[f32], grays: &[Gray], n: usize) -> Result<Vec<Result<Localization>>> {
        match self.localize_frames(tensors, grays, n) {
            Ok(all) => return Ok(all.into_iter().map(Ok).collect()),
            Err(e @ Error::Frame(_)) if n == 1 => return Ok(vec![Err(e)]),
            Err(Error::Frame(_)) => {}
            Err(e) => return Err(e),
        }
        let floats = tensors.len() / n; // localize_frames checked the length
        let mut each = Vec::with_capacity(n);
        for i in 0..n {
            // Grey images come only in the geometric modes.
            let gray = grays.get(i..i + 1).unwrap_or(&[]);
            match self.localize_frames(&tensors[i * floats..(i + 1) * floats], gray, 1) {
                Ok(one) => each.extend(one.into_iter().map(Ok)),
                Err(e @ Error::Frame(_)) => each.push(Err(e)),
                Err(e) => return Err(e),
            }
        }
        Ok(each)
    }

    /// [`Localizer::localize_frames`], awaiting the device (see
    /// [`Localizer::localize_async`]).
    pub async fn localize_frames_async(&mut self, tensors: &[f32], grays: &[Gray], n: usize) -> Result<Vec<Localization>> {
        let side = self.preprocess.crop;
        if tensors.len() != n * 3 * side * side {
            return Err(Error::Invalid(format!("{} floats for {n} frames of 3 x {side} x {side}", tensors.len())));
        }
        if self.resident_path_runs() {
            return self.localize_resident(tensors, grays, n).await;
        }
        let t = Instant::now();
        let descriptors = self.engine.embed_nchw_async(tensors, n, side, side).await?;
        let encode = t.elapsed();
        let d = self.engine.descriptor_len();
        let t = Instant::now();
        let unit = crate::retrieval::normalized(&descriptors, d);
        let queries: Vec<Query> = unit.chunks(d).map(|q| Query { descriptor: q, exclude: &[], scene: None }).collect();
        let hits = self.index.search(&queries, self.retrieved_count())?;
        let retrieve = t.elapsed();
        let t = Instant::now();
        let learned = self.predict(&descriptors, &hits)?;
        let per = |x: Duration| x / n.max(1) as u32;
        let times = StageTimes { encode: per(encode), retrieve: per(retrieve), head: per(t.elapsed()), ..StageTimes::default() };
        self.finish(hits, learned, grays, times, None).await
    }

    /// Whether [`Localizer::localize_frames`] takes the GPU-resident path:
    /// asked for, and the head (where this mode runs it) has the map's raw
    /// descriptors on the device.
    fn resident_path_runs(&self) -> bool {
        self.options.gpu_resident && (!self.runs_head() || self.device_map.is_some())
    }

    /// Whether this mode asks the head (learned, and hybrid where pairs do
    /// not verify) and there is one.
    fn runs_head(&self) -> bool {
        self.head.is_some() && matches!(self.mode, RelPoseMode::Learned | RelPoseMode::Hybrid)
    }

    /// The GPU-resident path: per batch one submission of backbone,
    /// normalisation, retrieval and (where the mode runs it) the head; one
    /// readback of the top N and the head's outputs.
    async fn localize_resident(&mut self, tensors: &[f32], grays: &[Gray], n: usize) -> Result<Vec<Localization>> {
        let t = Instant::now();
        let (submitted, queries) = self.resident_beside_query_features(tensors, grays, n).await;
        let wall = t.elapsed();
        let (hits, learned, resident) = submitted?;
        let (queries, features) = match queries.transpose()? {
            Some((q, features)) => (Some(q), features),
            None => (None, Duration::ZERO),
        };
        let per = |x: Duration| x / n.max(1) as u32;
        // The query features' time, as the stage's, and the part of it spent beside the submission.
        let times = StageTimes { resident: per(resident), features: per(features), overlap: per((resident + features).saturating_sub(wall)), ..StageTimes::default() };
        self.finish(hits, learned, grays, times, queries).await
    }

    /// The resident submissions of `n` frames (hits, head outputs and the
    /// time they took) and, where this mode verifies pairs, the frames'
    /// query features (and their time), extracted on another thread on
    /// the verifier's device ([`Gpu::beside`]) meanwhile: on lavapipe,
    /// the two devices' kernels share the cores that one device's
    /// submission leaves idle (docs/performance.md). The submission's
    /// error comes first, as it would one after the other.
    #[cfg(not(target_arch = "wasm32"))]
    async fn resident_beside_query_features(&mut self, tensors: &[f32], grays: &[Gray], n: usize) -> ResidentAndFeatures {
        let mut verifier = if self.mode == RelPoseMode::Learned || grays.len() != n { None } else { self.verifier.take() };
        let out = std::thread::scope(|scope| {
            let features = verifier.as_mut().map(|v| {
                scope.spawn(move || {
                    let t = Instant::now();
                    v.extract_queries(grays).map(|q| (q, t.elapsed()))
                })
            });
            let submitted = crate::gpu::block_on(self.resident_batches(tensors, n));
            let features = features.map(|h| h.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)));
            (submitted, features)
        });
        if verifier.is_some() {
            self.verifier = verifier;
        }
        out
    }

    /// [`Localizer::resident_beside_query_features`] in a browser (one
    /// thread): the submissions only; the features follow in `finish`.
    #[cfg(target_arch = "wasm32")]
    async fn resident_beside_query_features(&mut self, tensors: &[f32], _grays: &[Gray], n: usize) -> ResidentAndFeatures {
        (self.resident_batches(tensors, n).await, None)
    }

    /// Every frame's resident submission, as many frames to one as the
    /// device and the kernels allow.
    async fn resident_batches(&mut self, tensors: &[f32], n: usize) -> Result<Resident> {
        let side = self.preprocess.crop;
        let k = self.retrieved_count();
        let per_submission = self
            .engine
            .max_batch(side, side)?
            .min(self.index.max_queries_per_search(k))
            .min(crate::gpu::MAX_WORKGROUPS_PER_DIM as usize / k)
            .max(1);
        let (mut hits, mut learned) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let t = Instant::now();
        for batch in tensors.chunks(per_submission * 3 * side * side) {
            let (h, l) = self.resident_submission(batch, batch.len() / (3 * side * side), k).await?;
            hits.extend(h);
            learned.extend(l);
        }
        Ok((hits, learned, t.elapsed()))
    }

    /// One submission for `n` frames; `k` hits each.
    async fn resident_submission(&mut self, tensors: &[f32], n: usize, k: usize) -> Result<HitsAndPredictions> {
        let side = self.preprocess.crop;
        let gpu = self.engine.gpu().clone();
        let run_head = self.runs_head();
        let forward = self.engine.record_forward(tensors, n, side, side)?;
        let (normalize, unit) = self.index.record_normalize(forward.descriptors, n)?;
        let search = self.index.record_search(&unit, n, k)?;
        let mut dispatches: Vec<&crate::gpu::Dispatch> = forward.dispatches.iter().chain([&normalize]).chain(&search.dispatches).collect();
        let hit_bytes = (n * k * 8) as u64;
        let head = match (&mut self.head, &self.device_map) {
            (Some(head), Some(map)) if run_head => {
                let rows = DeviceRows {
                    hits: &search.hits,
                    per_query: k,
                    map,
                    map_rows: self.map_poses.len(),
                    queries: forward.descriptors,
                    query_stride: forward.row_floats,
                };
                Some(head.record_from_hits(rows, n)?)
            }
            _ => None,
        };
        // The head's output pixels: 8 floats per pair.
        let head_bytes = if head.is_some() { (n * k * 8 * 4) as u64 } else { 0 };
        if let Some((head_dispatches, _)) = &head {
            dispatches.extend(head_dispatches);
        }
        let readback = gpu.readback_buffer(hit_bytes + head_bytes);
        crate::gpu::submit(&gpu, dispatches, |enc| {
            enc.copy_buffer_to_buffer(&search.hits, 0, &readback, 0, hit_bytes);
            if let Some((_, output)) = &head {
                enc.copy_buffer_to_buffer(output, 0, &readback, hit_bytes, head_bytes);
            }
        });
        let floats = gpu.read_f32_async(&readback, ((hit_bytes + head_bytes) / 4) as usize).await?;
        let (hit_floats, head_floats) = floats.split_at((hit_bytes / 4) as usize);
        let hits = crate::retrieval::parse_hits(hit_floats, k);
        let learned = match head {
            // Pair slots follow the query's k hits; "no hit" slots are dropped with them.
            Some(_) => {
                let raw = crate::nn::head::raw_outputs(head_floats);
                hits.iter().zip(raw.chunks(k)).map(|(h, r)| r[..h.len()].iter().map(RelativePose::from_raw).collect()).collect()
            }
            None => hits.iter().map(|_| Vec::new()).collect(),
        };
        Ok((hits, learned))
    }

    /// Learned mode's batch path (no grey images).
    pub fn localize_tensors(&mut self, tensors: &[f32], n: usize) -> Result<Vec<Localization>> {
        self.localize_frames(tensors, &[], n)
    }

    /// Relative poses and fusion for given candidates of each query
    /// descriptor (the oracle experiment passes the true nearest map images).
    pub fn localize_with_neighbours(&mut self, descriptors: &[f32], neighbours: Vec<Vec<Hit>>, grays: &[Gray]) -> Result<Vec<Localization>> {
        let learned = self.predict(descriptors, &neighbours)?;
        crate::gpu::block_on(self.finish(neighbours, learned, grays, StageTimes::default(), None))
    }

    /// The map's geometric verifier, where the map has local features.
    pub fn verifier(&self) -> Option<&Verifier> {
        self.verifier.as_ref()
    }

    /// Map images retrieved per query: N, or the geometric candidates.
    pub fn retrieved_count(&self) -> usize {
        match self.mode {
            RelPoseMode::Learned => self.options.top_n,
            _ => self.options.top_n.max(self.options.geometry.candidates),
        }
    }

    /// Geometric checks (where the mode runs them), pair choice and fusion,
    /// per query; `learned` holds the head's prediction per hit (empty where
    /// the mode runs no head); `times` the batch's stages so far, per frame;
    /// `queries` the frames' features where they were extracted already.
    async fn finish(&mut self, hits: Vec<Vec<Hit>>, learned: Vec<Vec<RelativePose>>, grays: &[Gray], times: StageTimes, queries: Option<Vec<QueryFeatures>>) -> Result<Vec<Localization>> {
        if self.mode == RelPoseMode::Learned && self.head.is_none() {
            return Err(Error::Invalid("learned relative poses need a model with a head (head.* tensors)".into()));
        }
        let n = hits.len().max(1) as u32;
        let (checks, geometry_times) = match (&self.verifier, self.mode) {
            (_, RelPoseMode::Learned) => (Vec::new(), Default::default()),
            (None, _) => return Err(Error::Invalid(format!("{} relative poses need the map's local features", self.mode.name()))),
            (Some(_), _) => {
                if grays.len() != hits.len() {
                    return Err(Error::Invalid(format!("{} grey images for {} queries: geometric modes need each frame's", grays.len(), hits.len())));
                }
                // The verifier is lent out for the rounds, which read the rest of self.
                let mut verifier = self.verifier.take().expect("matched Some");
                let checked = self.verify_in_rounds(&mut verifier, &hits, grays, queries).await;
                self.verifier = Some(verifier);
                checked?
            }
        };
        let mut out = Vec::with_capacity(hits.len());
        for (q, retrieved) in hits.into_iter().enumerate() {
            let t = Instant::now();
            let query_checks = checks.get(q);
            let pair_checks = query_checks.map(|c| c.pairs.as_slice()).unwrap_or(&[]);
            let ranked = self.rotation_consensus(&retrieved, pair_checks);
            let pairs = self.choose_pairs(&retrieved, learned.get(q).map(Vec::as_slice).unwrap_or(&[]), pair_checks, &ranked);
            let neighbours: Vec<Neighbour> = pairs.iter().map(|p| Neighbour::new(self.map_poses[p.hit.index as usize], p.pose.rotation, p.pose.translation)).collect();
            let fused = fuse(&neighbours, &self.options.fusion).map_err(|e| Error::Invalid(e.to_string()))?;
            let fuse_time = t.elapsed();
            let t = Instant::now();
            let fused_center = fused.translation_fallback.is_none().then_some(fused.pose.center);
            let solve = query_checks.and_then(|c| self.solve_all_matches(&retrieved, c, &ranked, fused_center));
            // Learned mode and --pose fusion run no solve: no stage to time.
            let solve_time = if solve.is_some() { t.elapsed() } else { Duration::ZERO };
            let (solved, unsolved) = match solve {
                Some(Ok(s)) => (Some(s), None),
                Some(Err(why)) => (None, Some(why)),
                None => (None, None),
            };
            let runner_up = match (&solved, query_checks) {
                (Some(s), Some(c)) => self.runner_up(&retrieved, c, s),
                _ => None,
            };
            let times = StageTimes {
                features: times.features + geometry_times.features / n,
                matching: geometry_times.matching / n,
                ransac: geometry_times.ransac / n,
                fuse: fuse_time,
                solve: solve_time,
                ..times
            };
            out.push(Localization {
                pose: solved.map_or(fused.pose, |s| s.pose),
                fused,
                mode: self.mode,
                neighbours: pairs.iter().map(|p| p.hit).collect(),
                predictions: pairs.iter().map(|p| p.pose).collect(),
                evidence: pairs.iter().map(|p| p.evidence).collect(),
                checked: pair_checks.len(),
                retrieved,
                source: pose_source(solved.is_some(), &pairs),
                good: solved.is_some_and(|s| self.is_good(&s)) && runner_up.is_none(),
                solved,
                unsolved,
                runner_up,
                times,
            });
        }
        Ok(out)
    }

    /// Geometric checks of each query's candidates, best retrieved first,
    /// [`GeometryOptions::round`] at a time: a query whose pairs so far
    /// settle it ([`Localizer::settled`]) stops, the others check their
    /// next round; each round's pairs of all queries in one matching
    /// submission. Easy frames pay for one round, hard ones (a place the
    /// descriptor ranks poorly) reach deeper into the candidates.
    async fn verify_in_rounds(&self, verifier: &mut Verifier, hits: &[Vec<Hit>], grays: &[Gray], queries: Option<Vec<QueryFeatures>>) -> Result<(Vec<QueryChecks>, crate::relpose::GeometryTimes)> {
        let t = Instant::now();
        let queries = match queries {
            Some(q) => q,
            None => verifier.extract_queries_async(grays).await?,
        };
        let mut times = crate::relpose::GeometryTimes { features: t.elapsed(), ..Default::default() };
        let mut checks: Vec<QueryChecks> = queries.iter().map(|q| QueryChecks { pairs: Vec::new(), focal_px: q.focal_px() }).collect();
        let round = self.options.geometry.round.max(1);
        let mut pending: Vec<usize> = (0..hits.len()).collect();
        while !pending.is_empty() {
            let next: Vec<Vec<PathBuf>> = pending
                .iter()
                .map(|&q| hits[q].iter().skip(checks[q].pairs.len()).take(round).map(|h| self.map_paths[h.index as usize].clone()).collect())
                .collect();
            if next.iter().all(Vec::is_empty) {
                break;
            }
            let set: Vec<&crate::relpose::QueryFeatures> = pending.iter().map(|&q| &queries[q]).collect();
            let (fresh, t) = verifier.check_async(&set, &next).await?;
            times.matching += t.matching;
            times.ransac += t.ransac;
            for (&q, found) in pending.iter().zip(fresh) {
                checks[q].pairs.extend(found.pairs);
            }
            pending.retain(|&q| checks[q].pairs.len() < hits[q].len() && !self.settled(&hits[q], &checks[q]));
        }
        Ok((checks, times))
    }

    /// The best solve over the verified map images that `winner` does not
    /// explain (fewer than `min_view_inliers` of their matches fit it),
    /// after their own rotation consensus; kept where it stands on at
    /// least [`AMBIGUITY_SHARE`] of the winner's inliers.
    fn runner_up(&self, retrieved: &[Hit], checks: &QueryChecks, winner: &Solved) -> Option<Solved> {
        let solve = &self.options.solve;
        let left_out: Vec<usize> = (0..checks.pairs.len())
            .filter(|&i| checks.pairs[i].inlier_count() > 0)
            .filter(|&i| {
                let view = self.view_of(retrieved[i], &checks.pairs[i]);
                crate::multiview::view_inliers(&view, &winner.pose, checks.focal_px, solve.threshold_px) < solve.min_view_inliers
            })
            .collect();
        if left_out.len() < solve.min_views {
            return None;
        }
        let hits: Vec<Hit> = left_out.iter().map(|&i| retrieved[i]).collect();
        let others = QueryChecks { pairs: left_out.iter().map(|&i| checks.pairs[i].clone()).collect(), focal_px: checks.focal_px };
        let ranked = self.rotation_consensus(&hits, &others.pairs);
        let second = self.solve_all_matches(&hits, &others, &ranked, None)?.ok()?;
        (second.inliers as f64 >= AMBIGUITY_SHARE * winner.inliers as f64).then_some(second)
    }

    /// Within the good thresholds of sigma and inliers.
    fn is_good(&self, s: &Solved) -> bool {
        s.sigma_m <= self.options.good_sigma_m && s.inliers >= self.options.good_min_inliers
    }

    /// Whether a query's pairs checked so far are enough: with all-matches
    /// poses, a good solve over `GeometryOptions::settle_views` map images
    /// or more. Stopping on the sigma alone (without good's inlier floor)
    /// saved time (the hybrid bench's frame at 30 candidates 1.42x the
    /// time of 10 instead of 1.75x) but stopped too early where the pairs
    /// are poor (tests/geometric_localize.rs: 0.085 -> 0.103 m, 1.44 ->
    /// 2.01 deg). `--pose fusion` checks every candidate, as the paper's
    /// path always did: its selection of N spread rays needs them all
    /// (stopping at the first N verified rays took a test room from 0.08
    /// to 0.24 m).
    fn settled(&self, retrieved: &[Hit], checks: &QueryChecks) -> bool {
        if self.options.pose == PoseMethod::Fusion {
            return false;
        }
        let ranked = self.rotation_consensus(retrieved, &checks.pairs);
        match self.solve_all_matches(retrieved, checks, &ranked, None) {
            Some(Ok(s)) => s.views >= self.options.geometry.settle_views && self.is_good(&s),
            _ => false,
        }
    }

    /// The multi-view solve over the matches of every verified candidate
    /// that agrees with the rotation consensus, from the L1 average of
    /// their rotations and `center` (fusion's) as one more hypothesis;
    /// `None` where it does not run (learned mode, `--pose fusion`,
    /// nothing verified).
    fn solve_all_matches(&self, retrieved: &[Hit], checks: &QueryChecks, ranked: &[Candidate], center: Option<Vec3>) -> Option<std::result::Result<Solved, Unsolved>> {
        if self.mode == RelPoseMode::Learned || self.options.pose != PoseMethod::AllMatches {
            return None;
        }
        let kept: Vec<usize> = (0..ranked.len()).filter(|&i| ranked[i].inliers > 0).collect();
        if kept.is_empty() {
            return None;
        }
        let views: Vec<View> = kept.iter().map(|&i| self.view_of(retrieved[i], &checks.pairs[i])).collect();
        let rotation = l1_average(&kept.iter().map(|&i| ranked[i].rotation).collect::<Vec<_>>());
        let options = SolveOptions { seed: self.options.geometry.twoview.seed, ..self.options.solve };
        Some(crate::multiview::solve(&views, rotation, center, checks.focal_px, &options))
    }

    /// A verified map image as the multi-view solve reads it.
    fn view_of(&self, hit: Hit, check: &PairCheck) -> View {
        View { pose: self.map_poses[hit.index as usize], matches: check.inliers.clone() }
    }

    /// The head's predictions for every retrieved pair of the batch, in one
    /// submission; empty per query where this mode runs no head.
    fn predict(&mut self, descriptors: &[f32], hits: &[Vec<Hit>]) -> Result<Vec<Vec<RelativePose>>> {
        if !self.runs_head() {
            return Ok(hits.iter().map(|_| Vec::new()).collect());
        }
        let d = self.engine.descriptor_len();
        let mut rows = Vec::new();
        for (q, h) in descriptors.chunks(d).zip(hits) {
            for hit in h {
                rows.extend_from_slice(&self.map_descriptors[hit.index as usize * d..][..d]);
                rows.extend_from_slice(q);
            }
        }
        let pairs = rows.len() / (2 * d);
        let head = self.head.as_mut().expect("runs_head: there is a head");
        let raw = if pairs > 0 { head.predict_raw(&rows, pairs)? } else { Vec::new() };
        let mut predictions = raw.iter().map(RelativePose::from_raw);
        Ok(hits.iter().map(|h| predictions.by_ref().take(h.len()).collect()).collect())
    }

    /// The verified candidates as the selection sees them, those that
    /// disagree with the rotation consensus set to 0 inliers.
    fn rotation_consensus(&self, retrieved: &[Hit], checks: &[PairCheck]) -> Vec<Candidate> {
        let mut ranked: Vec<Candidate> = checks
            .iter()
            .zip(retrieved)
            .map(|(c, h)| {
                let map = self.map_poses[h.index as usize];
                let g = c.geometry.as_ref().ok();
                Candidate {
                    inliers: c.inlier_count(),
                    direction: g.and_then(|g| g.world_direction(&map)),
                    rotation: g.map_or(map.rotation, |g| map.rotation * g.rotation),
                }
            })
            .collect();
        keep_rotation_consensus(&mut ranked, self.options.geometry.rotation_consensus_deg);
        ranked
    }

    /// The N pairs to fuse, with their relative poses and evidence;
    /// `ranked`: [`Localizer::rotation_consensus`] of `checks`.
    fn choose_pairs(&self, retrieved: &[Hit], learned: &[RelativePose], checks: &[PairCheck], ranked: &[Candidate]) -> Vec<ChosenPair> {
        let n = self.options.top_n;
        let learned_pair = |i: usize| ChosenPair {
            hit: retrieved[i],
            pose: learned[i],
            evidence: PairEvidence { source: PairSource::Learned, matches: checks.get(i).map_or(0, |c| c.matches), inliers: 0 },
        };
        if self.mode == RelPoseMode::Learned {
            return (0..retrieved.len().min(n)).map(learned_pair).collect();
        }
        let mut chosen: Vec<ChosenPair> = select_spread(ranked, n, self.options.geometry.min_ray_angle_deg)
            .into_iter()
            .map(|i| self.geometric_pair(retrieved[i], &checks[i]))
            .collect();
        // Hybrid: the head only for a query whose verified pairs cannot
        // triangulate (fewer than two rays). Its near-chance directions
        // beside verified ones cost more than they add (demo, room4: 3.39 m
        // with them filling every free slot, 1.01 m with geometry alone).
        let rays = chosen.iter().filter(|c| c.evidence.source == PairSource::Geometric).count();
        if self.mode == RelPoseMode::Hybrid && !learned.is_empty() && rays < 2 {
            // Candidates past the rounds that ran were never checked: unverified too.
            let unverified = (0..retrieved.len()).filter(|&i| checks.get(i).is_none_or(|c| c.geometry.is_err()));
            chosen.extend(unverified.take(n.saturating_sub(chosen.len())).map(learned_pair));
        }
        if chosen.is_empty() {
            if let Some(&top) = retrieved.first() {
                // Nothing verified, no head to ask: the best retrieved image's pose.
                let pose = RelativePose { rotation: Rot::identity(), translation: Vec3::zeros() };
                chosen.push(ChosenPair { hit: top, pose, evidence: PairEvidence { source: PairSource::Retrieval, matches: 0, inliers: 0 } });
            }
        }
        chosen
    }

    fn geometric_pair(&self, hit: Hit, check: &PairCheck) -> ChosenPair {
        let g = check.geometry.as_ref().expect("select_spread picks verified pairs only");
        let map = self.map_poses[hit.index as usize];
        let direction = g.world_direction(&map);
        let source = if direction.is_some() { PairSource::Geometric } else { PairSource::RotationOnly };
        ChosenPair {
            hit,
            pose: RelativePose { rotation: g.rotation, translation: direction.unwrap_or_else(Vec3::zeros) },
            evidence: PairEvidence { source, matches: check.matches, inliers: g.inliers },
        }
    }

    /// Descriptors of preprocessed frames (for evaluation's oracle runs).
    pub fn encode(&mut self, tensors: &[f32], n: usize) -> Result<Vec<f32>> {
        crate::gpu::block_on(self.encode_async(tensors, n))
    }

    /// [`Localizer::encode`], awaiting the device.
    pub async fn encode_async(&mut self, tensors: &[f32], n: usize) -> Result<Vec<f32>> {
        let side = self.preprocess.crop;
        self.engine.embed_nchw_async(tensors, n, side, side).await
    }
}

/// A runner-up solve on this share of the winner's inliers makes a pose
/// ambiguous ([`Localization::runner_up`]). One half: a copied room seen
/// from a little further off still matches half as well.
pub const AMBIGUITY_SHARE: f64 = 0.5;

/// Default of [`LocalizerOptions::good_sigma_m`]: the solve's sigma is
/// honest where the matches are right (its tests: the error within 2-3
/// sigma); 5 cm is the finest recall the evaluation reports.
pub const GOOD_SIGMA_M: f64 = 0.05;
/// Default of [`LocalizerOptions::good_min_inliers`]. A wrong place can
/// fit as well as the right one (the demo's room1 copies room0's
/// furniture 6.6 m away: sigmas of millimetres there), but with fewer
/// matches. Measured on the demo's rooms 0, 1 and 4 (300 queries, 30
/// candidates): of the poses called good, 19 % were over 0.5 m off with
/// no inlier floor, 8 % at 200, 3 % at 300, which keeps 189 of the 217
/// good poses within 5 cm.
pub const GOOD_MIN_INLIERS: usize = 300;

/// What made a pose: the solve, or fusion of which pairs.
fn pose_source(solved: bool, pairs: &[ChosenPair]) -> PoseSource {
    let has = |s: PairSource| pairs.iter().any(|p| p.evidence.source == s);
    if solved {
        PoseSource::AllMatches
    } else if has(PairSource::Geometric) || has(PairSource::RotationOnly) {
        PoseSource::Fusion
    } else if has(PairSource::Learned) {
        PoseSource::Learned
    } else {
        PoseSource::Retrieval
    }
}

/// Per query: its retrieved hits, and the head's predictions for them
/// (empty where the mode runs no head).
type HitsAndPredictions = (Vec<Vec<Hit>>, Vec<Vec<RelativePose>>);

/// Every frame's hits and head outputs, and the submissions' time.
type Resident = (Vec<Vec<Hit>>, Vec<Vec<RelativePose>>, Duration);

/// The resident submissions, and the query features extracted beside them
/// (`None` where the mode verifies no pairs, or in a browser) with their time.
type ResidentAndFeatures = (Result<Resident>, Option<Result<(Vec<QueryFeatures>, Duration)>>);

struct ChosenPair {
    hit: Hit,
    pose: RelativePose,
    evidence: PairEvidence,
}
