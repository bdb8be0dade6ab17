//! The real-time API: engine, map and head together. One call per frame:
//! preprocess, encode, retrieve, predict relative poses, fuse.
//!
//! ```no_run
//! use pairloc::localizer::{Localizer, LocalizerOptions};
//! # fn main() -> pairloc::Result<()> {
//! let mut localizer = Localizer::open("weights/pairloc.safetensors", "office.map".as_ref(), None, LocalizerOptions::default())?;
//! let frame = pairloc::nn::preprocess::load("frame.png".as_ref())?;
//! let found = localizer.localize(&frame)?;
//! println!("camera at {:?}, {} translation inliers", found.pose.center, found.fused.translation_inliers);
//! # Ok(())
//! # }
//! ```

use crate::data::map_file::Map;
use crate::error::{Error, Result};
use crate::fusion::{fuse, Fused, FusionOptions, Neighbour};
use crate::geometry::Pose;
use crate::gpu::Gpu;
use crate::nn::head::{Head, HeadWeights, RelativePose};
use crate::nn::preprocess::{Preprocess, Rgb8};
use crate::nn::resnet::Engine;
use crate::nn::weights::{fingerprint, load_model, BackboneWeights};
use crate::retrieval::{Hit, MapIndex, Precision, Query};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug)]
pub struct LocalizerOptions {
    /// Neighbours retrieved and fused (the paper's N).
    pub top_n: usize,
    pub fusion: FusionOptions,
    /// How the map's descriptors are held on the device.
    pub precision: Precision,
}

impl Default for LocalizerOptions {
    fn default() -> Self {
        LocalizerOptions { top_n: 5, fusion: FusionOptions::default(), precision: Precision::F32 }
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
    pub fuse: Duration,
}

/// Where a frame was taken, and why pairloc thinks so.
#[derive(Clone, Debug)]
pub struct Localization {
    pub pose: Pose,
    pub fused: Fused,
    /// Retrieved map images, best first.
    pub neighbours: Vec<Hit>,
    pub predictions: Vec<RelativePose>,
    pub times: StageTimes,
}

pub struct Localizer {
    engine: Engine,
    head: Head,
    index: MapIndex,
    map_poses: Vec<Pose>,
    map_descriptors: Vec<f32>,
    preprocess: Preprocess,
    options: LocalizerOptions,
}

impl Localizer {
    /// Loads weights (which must carry a head) and a map made with them.
    pub fn open(weights: &str, map_path: &Path, adapter: Option<&str>, options: LocalizerOptions) -> Result<Self> {
        let (backbone, head) = load_model(weights)?;
        let head = head.ok_or_else(|| {
            Error::Invalid(format!("{weights}: no relative-pose head (head.* tensors); localization needs one"))
        })?;
        let map = Map::read(map_path)?;
        map.check_weights(&fingerprint(&backbone, Some(&head)), map_path)?;
        Self::new(Arc::new(Gpu::new(adapter)?), &backbone, &head, &map, options)
    }

    pub fn new(gpu: Arc<Gpu>, backbone: &BackboneWeights, head: &HeadWeights, map: &Map, options: LocalizerOptions) -> Result<Self> {
        if map.entries.is_empty() {
            return Err(Error::Invalid("the map has no images".into()));
        }
        if head.descriptor_len != map.descriptor_len || backbone.descriptor_len() != map.descriptor_len {
            return Err(Error::Invalid(format!(
                "descriptor lengths differ: map {}, backbone {}, head {}",
                map.descriptor_len,
                backbone.descriptor_len(),
                head.descriptor_len
            )));
        }
        let descriptors = map.descriptors();
        // Retrieval ranks by cosine similarity; the head takes raw features.
        let unit = crate::retrieval::normalized(&descriptors, map.descriptor_len);
        Ok(Localizer {
            index: MapIndex::new(gpu.clone(), &unit, map.descriptor_len, None, options.precision)?,
            engine: Engine::new(gpu.clone(), backbone)?,
            head: Head::new(gpu, head)?,
            map_poses: map.entries.iter().map(|e| e.pose).collect(),
            map_descriptors: descriptors,
            preprocess: map.preprocess,
            options,
        })
    }

    pub fn preprocess(&self) -> Preprocess {
        self.preprocess
    }

    pub fn map_pose(&self, index: u32) -> Pose {
        self.map_poses[index as usize]
    }

    /// Localizes one decoded frame.
    pub fn localize(&mut self, image: &Rgb8) -> Result<Localization> {
        let t = Instant::now();
        let tensor = self.preprocess.tensor(image)?;
        let prep = t.elapsed();
        let mut out = self.localize_tensors(&tensor, 1)?;
        let mut one = out.pop().expect("one frame in, one out");
        one.times.preprocess = prep;
        Ok(one)
    }

    /// Localizes `n` preprocessed frames (NCHW, the map's crop size): one
    /// encode, one retrieval and one head submission for the batch.
    pub fn localize_tensors(&mut self, tensors: &[f32], n: usize) -> Result<Vec<Localization>> {
        let side = self.preprocess.crop;
        let t = Instant::now();
        let descriptors = self.engine.embed_nchw(tensors, n, side, side)?;
        let encode = t.elapsed();
        let d = self.engine.descriptor_len();
        let t = Instant::now();
        let unit = crate::retrieval::normalized(&descriptors, d);
        let queries: Vec<Query> = unit.chunks(d).map(|q| Query { descriptor: q, exclude: &[], scene: None }).collect();
        let hits = self.index.search(&queries, self.options.top_n)?;
        let retrieve = t.elapsed();
        let per = |x: Duration| x / n.max(1) as u32;
        self.finish(&descriptors, hits, per(encode), per(retrieve))
    }

    /// Head and fusion for given neighbours of each query descriptor (the
    /// oracle experiment passes the true nearest map images).
    pub fn localize_with_neighbours(&mut self, descriptors: &[f32], neighbours: Vec<Vec<Hit>>) -> Result<Vec<Localization>> {
        self.finish(descriptors, neighbours, Duration::ZERO, Duration::ZERO)
    }

    fn finish(&mut self, descriptors: &[f32], hits: Vec<Vec<Hit>>, encode: Duration, retrieve: Duration) -> Result<Vec<Localization>> {
        let d = self.engine.descriptor_len();
        // All pairs of the batch in one head submission.
        let t = Instant::now();
        let mut rows = Vec::new();
        for (q, h) in descriptors.chunks(d).zip(&hits) {
            for hit in h {
                rows.extend_from_slice(&self.map_descriptors[hit.index as usize * d..][..d]);
                rows.extend_from_slice(q);
            }
        }
        let pairs = rows.len() / (2 * d);
        let raw = if pairs > 0 { self.head.predict_raw(&rows, pairs)? } else { Vec::new() };
        let head_time = t.elapsed() / hits.len().max(1) as u32;
        let mut predictions = raw.iter().map(RelativePose::from_raw);
        let mut out = Vec::with_capacity(hits.len());
        for h in hits {
            let t = Instant::now();
            let preds: Vec<RelativePose> = predictions.by_ref().take(h.len()).collect();
            let neighbours: Vec<Neighbour> =
                h.iter().zip(&preds).map(|(hit, p)| Neighbour::from_prediction(self.map_poses[hit.index as usize], p)).collect();
            let fused = fuse(&neighbours, &self.options.fusion).map_err(|e| Error::Invalid(e.to_string()))?;
            let times = StageTimes { preprocess: Duration::ZERO, encode, retrieve, head: head_time, fuse: t.elapsed() };
            out.push(Localization { pose: fused.pose, fused, neighbours: h, predictions: preds, times });
        }
        Ok(out)
    }

    /// Descriptors of preprocessed frames (for evaluation's oracle runs).
    pub fn encode(&mut self, tensors: &[f32], n: usize) -> Result<Vec<f32>> {
        let side = self.preprocess.crop;
        self.engine.embed_nchw(tensors, n, side, side)
    }
}
