//! Local features for geometric relative poses.
//!
//! ```text
//! RGB image ─→ grey (ITU-R 601, 0..255 f32, as OpenCV)
//!           ─→ SIFT, OpenCV's (small images upsampled 2x first), on the GPU
//!              (WGSL, [`gpu`]) or the CPU (kornia-imgproc): [`Backend`]
//!           ─→ strongest `max_keypoints` by response
//!           ─→ RootSIFT (L1-normalise, square root: unit L2) ─→ u8 (x 255, rounded)
//! ```
//!
//! Descriptors are kept as u8 (128 bytes a keypoint): the GPU matcher
//! ([`crate::matching`]) unpacks them with `unpack4x8unorm`, so the map's
//! features move to the device at a quarter of the f32 size, and the CPU
//! reference sees exactly the same values.

pub mod gpu;

use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::nn::preprocess::Rgb8;
use kornia_imgproc::features::{sift_detect_and_compute, FirstOctave, SiftConfig, SiftWorkspace};
use std::sync::Arc;

/// Bytes (and dimensions) of one descriptor.
pub const DESCRIPTOR_LEN: usize = 128;
/// OpenCV's SIFT settings that both backends share (`cv::SIFT::create`'s
/// defaults): the blur of each octave's base, the layers per octave in
/// which extrema are searched, and the principal-curvature ratio above
/// which an extremum is an edge.
pub const SIGMA: f64 = 1.6;
pub const OCTAVE_LAYERS: usize = 3;
pub const EDGE_THRESHOLD: f64 = 10.0;

/// A grey image, values 0..255 as f32 (what kornia's SIFT takes).
#[derive(Clone, Debug, PartialEq)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<f32>,
}

impl Gray {
    /// Luminance `0.299 R + 0.587 G + 0.114 B`, OpenCV's `COLOR_RGB2GRAY` weights.
    pub fn from_rgb(image: &Rgb8) -> Gray {
        let pixels = image
            .pixels
            .chunks_exact(3)
            .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
            .collect();
        Gray { width: image.width, height: image.height, pixels }
    }
}

/// Keypoints and descriptors of one image.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Features {
    /// Size of the image the keypoints were found in.
    pub width: u32,
    pub height: u32,
    /// Pixel positions `(x, y)`, x to the right, y down, pixel centres at
    /// integers (OpenCV's convention).
    pub keypoints: Vec<[f32; 2]>,
    /// `keypoints.len() * DESCRIPTOR_LEN` bytes, RootSIFT quantised.
    pub descriptors: Vec<u8>,
}

impl Features {
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    pub fn descriptor(&self, i: usize) -> &[u8] {
        &self.descriptors[i * DESCRIPTOR_LEN..][..DESCRIPTOR_LEN]
    }
}

/// Features as a store of kept sets holds them (`matching::store`).
impl AsRef<Features> for Features {
    fn as_ref(&self) -> &Features {
        self
    }
}

/// One SIFT keypoint, as OpenCV's `cv::KeyPoint`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Keypoint {
    /// Position in pixels (x right, y down, pixel centres at integers).
    pub x: f32,
    pub y: f32,
    /// Diameter of the region described, pixels (OpenCV's `size`).
    pub size: f32,
    /// Degrees in [0, 360), counter-clockwise with y up (OpenCV's `angle`).
    pub angle: f32,
    /// |DoG| at the refined extremum, 0..1 units (OpenCV's `response`).
    pub response: f32,
    /// OpenCV's packing: octave (low byte, -1 for an upsampled base),
    /// layer << 8, sub-layer offset << 16.
    pub octave: i32,
}

/// Keypoints and their RootSIFT u8 descriptors, with everything OpenCV
/// gives for each (what `pairloc features` writes).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sift {
    pub width: u32,
    pub height: u32,
    pub keypoints: Vec<Keypoint>,
    /// `keypoints.len() * DESCRIPTOR_LEN` bytes.
    pub descriptors: Vec<u8>,
}

impl Sift {
    /// What matching reads: positions and descriptors.
    pub fn into_features(self) -> Features {
        Features { width: self.width, height: self.height, keypoints: self.keypoints.iter().map(|k| [k.x, k.y]).collect(), descriptors: self.descriptors }
    }
}

/// Where SIFT runs. Both give OpenCV's keypoints and descriptors
/// (tests/gpu_sift.rs: on the fixture photos 99.9-100 % of OpenCV's
/// keypoints within 1e-2 px, descriptors equal at the median).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Backend {
    /// The WGSL kernels on the engine's device, hardware or software
    /// ([`Backend::resolve`]).
    #[default]
    Auto,
    /// WGSL kernels on the engine's device ([`gpu::GpuSift`]).
    Gpu,
    /// kornia-imgproc on the CPU, OpenCV's bit for bit: the reference.
    Cpu,
}

impl Backend {
    pub fn parse(name: &str) -> Option<Backend> {
        match name {
            "auto" => Some(Backend::Auto),
            "gpu" => Some(Backend::Gpu),
            "cpu" => Some(Backend::Cpu),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Backend::Auto => "auto",
            Backend::Gpu => "gpu",
            Backend::Cpu => "cpu",
        }
    }

    /// The backend `Auto` stands for: the GPU kernels, on every adapter.
    /// On a hardware GPU they are passes over planes of a megabyte; on
    /// lavapipe, which runs them on the same two cores as kornia-imgproc,
    /// they took 2.2x kornia's time per 640x480 image until the kernels
    /// were fitted to it, and now take 0.80x (94.7 against 118.5 ms on the
    /// coffee photo, llvmpipe, 2 cores, one run: `cargo bench --bench
    /// pipeline -- SIFT`); `map build` of 200 rendered 640x480 images ran
    /// 1.30x faster. In a browser it is the only choice: kornia-imgproc's
    /// SIFT reads `std::time::Instant`, which panics on
    /// wasm32-unknown-unknown. `Cpu` stays the reference, OpenCV's bit for bit.
    pub fn resolve(self) -> Backend {
        if self == Backend::Auto || cfg!(target_arch = "wasm32") { Backend::Gpu } else { self }
    }
}

/// SIFT settings. Defaults are OpenCV's (`cv::SIFT::create`), except the cap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureOptions {
    /// Keypoints kept per image, strongest first (OpenCV's `nfeatures`).
    /// 1024: at 640x480 it keeps RANSAC fed (hundreds of matches per
    /// overlapping pair) while matching stays a few ms per pair on the GPU;
    /// 0 keeps all.
    pub max_keypoints: usize,
    /// DoG contrast threshold in OpenCV's units (kornia divides it by the
    /// layers per octave as OpenCV does). 0.001, a fortieth of OpenCV's
    /// 0.04: measured on 640x480 renders of `pairloc synth` (pairs 12
    /// frames apart, tests/geometric_pairs.rs), 0.04 / 0.01 / 0.0025 / 0.001
    /// gave 81 / 628 / 404 / 542 keypoints (upsampled / upsampled / native
    /// / native) and median direction errors of 53 / 4.2 / 0.80 / 0.65 deg.
    /// On textured photos the cap, not the threshold, decides what is kept:
    /// the strongest responses.
    pub contrast_threshold: f64,
    /// Images whose short side is under this are upsampled 2x before the
    /// pyramid (OpenCV's, COLMAP's and VLFeat's first octave -1). 480:
    /// 320x240 renders gave 142 keypoints natively and 523 upsampled
    /// (median direction error 7.5 -> 1.7 deg, 35 -> 123 ms); at 640x480 the
    /// native octave already gives ~540 in 140 ms.
    pub upsample_below: usize,
    /// Images whose long side is over this are scaled down to it before
    /// SIFT (area-weighted), and their keypoints given back in the
    /// image's own pixels; 0 never scales. 1600, hloc's SIFT default
    /// (`resize_max`): it bounds SIFT's time and memory on a phone's
    /// 12-megapixel photos (1.41 -> 0.78 GB resident for a 4032x3024
    /// query), and its map images and queries meet at one scale. (A
    /// query finer than the map is also brought to the map's scale:
    /// `GeometryOptions::match_query_scale`.) Measured on a 640x480
    /// render scaled up and localized against a map of 100 such renders
    /// (hybrid, 30 candidates, --intrinsics): at 1x, 1.5x, 2x, 3x, 4x and
    /// 6.3x (4032x3024) described at full size 305 / 357 / 352 / 75 / 0 /
    /// 0 solve inliers (the last two fell back to fusion, 1.6-2 m off);
    /// scaled to 1600, the 3x, 4x and 6.3x 280 / 248 / 210, all six
    /// within 1.3-3.1 cm.
    pub max_image_side: usize,
    /// Where SIFT runs (see [`Backend`]'s default).
    pub backend: Backend,
}

impl Default for FeatureOptions {
    fn default() -> Self {
        FeatureOptions { max_keypoints: 1024, contrast_threshold: 0.001, upsample_below: 480, max_image_side: 1600, backend: Backend::default() }
    }
}

/// Images whose features are computed at once, each on its own thread
/// and [`Extractor`] (`map build`, `pairloc features`): while one image's
/// SIFT waits on a readback (between detection and description) or
/// decodes its PNG, the other's kernels run. On lavapipe each worker
/// after the first opens its own device ([`Extractor::for_worker`],
/// [`Gpu::beside`]): one device's queue runs one submission at a time.
/// `map build` of 200 rendered 640x480 images on lavapipe (2 cores),
/// alternating in one hour: one at a time 20.2-21.2 s, two 17.0-17.2 s
/// (the same features file), three 16.5-16.7 s. Two: a third gains 3 %
/// for a third device's SIFT planes (tens of MiB at 640x480, hundreds for
/// a 12-megapixel photo).
pub const CONCURRENT_IMAGES: usize = 2;

/// A reusable extractor: holds SIFT's planes between images (the GPU's
/// buffers for one image size, or kornia's scratch).
pub struct Extractor {
    options: FeatureOptions,
    engine: Engine,
}

enum Engine {
    Gpu(Box<gpu::GpuSift>),
    Cpu(SiftWorkspace),
}

impl Extractor {
    /// SIFT on `options.backend` ([`Backend::resolve`]); the GPU backend
    /// runs on `device`.
    pub fn new(options: FeatureOptions, device: &Arc<Gpu>) -> Self {
        let engine = match options.backend.resolve() {
            Backend::Cpu => Engine::Cpu(SiftWorkspace::new()),
            _ => Engine::Gpu(Box::new(gpu::GpuSift::new(device.clone(), options))),
        };
        Extractor { options, engine }
    }

    /// The extractor of the `worker`-th of several that run side by side
    /// ([`CONCURRENT_IMAGES`]; the localizer's query SIFT beside its
    /// backbone is worker 1): worker 0 on `device`, the others on
    /// [`Gpu::beside`] where SIFT runs on the GPU (their own device on a
    /// CPU adapter; `device`, shared, where another cannot be opened: the
    /// same features, fewer at once).
    pub fn for_worker(options: FeatureOptions, device: &Arc<Gpu>, worker: usize) -> Self {
        if worker > 0 && options.backend.resolve() == Backend::Gpu {
            if let Ok(beside) = device.beside() {
                return Self::new(options, &beside);
            }
        }
        Self::new(options, device)
    }

    /// Where this extractor's SIFT runs (`Gpu` or `Cpu`, never `Auto`).
    pub fn backend(&self) -> Backend {
        match self.engine {
            Engine::Gpu(_) => Backend::Gpu,
            Engine::Cpu(_) => Backend::Cpu,
        }
    }

    pub fn options(&self) -> FeatureOptions {
        self.options
    }

    /// SIFT keypoints and RootSIFT u8 descriptors of `image`. A textureless
    /// image gives an empty set, not an error.
    pub fn extract(&mut self, image: &Gray) -> Result<Features> {
        Ok(self.detect(image)?.into_features())
    }

    /// [`Extractor::extract`], awaiting the device (a browser's readbacks).
    pub async fn extract_async(&mut self, image: &Gray) -> Result<Features> {
        Ok(self.detect_async(image).await?.into_features())
    }

    /// [`Extractor::extract`] with each keypoint's size, angle, response
    /// and octave.
    pub fn detect(&mut self, image: &Gray) -> Result<Sift> {
        crate::gpu::block_on(self.detect_async(image))
    }

    /// [`Extractor::detect`], awaiting the device.
    pub async fn detect_async(&mut self, image: &Gray) -> Result<Sift> {
        self.detect_scaled_async(image, 1.0).await
    }

    /// [`Extractor::detect_async`] on `image` scaled by `scale` (at most
    /// 1, and at most what `max_image_side` allows), the keypoints given
    /// back in `image`'s pixels: the localizer brings a query's pixels to
    /// the map's scale so ([`crate::relpose`]).
    pub async fn detect_scaled_async(&mut self, image: &Gray, scale: f64) -> Result<Sift> {
        let scale = scale.min(sift_scale(image.width, image.height, self.options.max_image_side));
        match scaled(image, scale) {
            None => self.detect_as_given(image).await,
            Some(small) => Ok(in_pixels_of(self.detect_as_given(&small).await?, image)),
        }
    }

    /// SIFT on `image` as it is, whatever its size.
    async fn detect_as_given(&mut self, image: &Gray) -> Result<Sift> {
        match &mut self.engine {
            Engine::Gpu(sift) => sift.detect_async(&image.pixels, image.width, image.height).await,
            Engine::Cpu(workspace) => detect_cpu(workspace, &self.options, image),
        }
    }
}

/// The scale SIFT sees a `width` x `height` image at: 1, or what brings
/// its long side to `max_side` (0: no limit).
pub fn sift_scale(width: usize, height: usize, max_side: usize) -> f64 {
    let long = width.max(height);
    if max_side == 0 || long <= max_side { 1.0 } else { max_side as f64 / long as f64 }
}

/// `image` scaled so that its long side is `max_side`, or `None` where it
/// fits (see [`scaled`]).
pub fn scaled_to_fit(image: &Gray, max_side: usize) -> Option<Gray> {
    scaled(image, sift_scale(image.width, image.height, max_side))
}

/// `image` scaled down by `scale` (the image crate's triangle filter,
/// whose support widens with the scale: each output pixel averages the
/// area it covers), or `None` where `scale` is 1 or more (or the image
/// holds no pixels to scale).
pub fn scaled(image: &Gray, scale: f64) -> Option<Gray> {
    if scale.is_nan() || scale >= 1.0 || image.pixels.len() != image.width * image.height || image.pixels.is_empty() {
        return None;
    }
    let side = |n: usize| ((n as f64 * scale).round() as u32).clamp(1, n as u32);
    let (w, h) = (side(image.width), side(image.height));
    // The image crate clamps f32 pixels to 0..1: scaled there and back
    // (the triangle's weights are non-negative, so nothing is clamped).
    let unit: Vec<f32> = image.pixels.iter().map(|v| v / 255.0).collect();
    let source = image::ImageBuffer::<image::Luma<f32>, _>::from_raw(image.width as u32, image.height as u32, unit)?;
    let small = image::imageops::resize(&source, w, h, image::imageops::FilterType::Triangle);
    Some(Gray { width: w as usize, height: h as usize, pixels: small.into_raw().into_iter().map(|v| v * 255.0).collect() })
}

/// `found` (SIFT of a scaled copy of `image`) in `image`'s pixels: each
/// axis by its own ratio, pixel centres at integers on both sides; sizes by
/// the mean ratio. Angles, responses and octaves stay the scaled image's.
fn in_pixels_of(found: Sift, image: &Gray) -> Sift {
    let (rx, ry) = (image.width as f32 / found.width as f32, image.height as f32 / found.height as f32);
    let keypoints = found
        .keypoints
        .into_iter()
        .map(|k| Keypoint { x: (k.x + 0.5) * rx - 0.5, y: (k.y + 0.5) * ry - 0.5, size: k.size * 0.5 * (rx + ry), ..k })
        .collect();
    Sift { width: image.width as u32, height: image.height as u32, keypoints, descriptors: found.descriptors }
}

/// kornia-imgproc's SIFT, descriptors to RootSIFT u8.
fn detect_cpu(workspace: &mut SiftWorkspace, options: &FeatureOptions, image: &Gray) -> Result<Sift> {
    let config = SiftConfig {
        n_features: options.max_keypoints,
        contrast_threshold: options.contrast_threshold,
        n_octave_layers: OCTAVE_LAYERS,
        edge_threshold: EDGE_THRESHOLD,
        sigma: SIGMA,
    };
    let short_side = image.width.min(image.height);
    let first = if short_side < options.upsample_below { FirstOctave::Double } else { FirstOctave::Native };
    let found = sift_detect_and_compute(workspace, &image.pixels, image.width, image.height, &config, first, usize::MAX, false)
        .map_err(|e| Error::Frame(format!("SIFT on a {}x{} image: {e}", image.width, image.height)))?;
    let mut descriptors = Vec::with_capacity(found.len() * DESCRIPTOR_LEN);
    for d in found.descriptors.chunks_exact(DESCRIPTOR_LEN) {
        descriptors.extend(root_sift_u8(d));
    }
    Ok(Sift {
        width: image.width as u32,
        height: image.height as u32,
        keypoints: found
            .keypoints
            .iter()
            .map(|k| Keypoint { x: k.x, y: k.y, size: k.size, angle: k.angle, response: k.response, octave: k.octave })
            .collect(),
        descriptors,
    })
}

/// OpenCV's final keypoint order, as indices into `keypoints`:
/// `KeyPointsFilter::removeDuplicatedSorted` (sort by x, y, then size,
/// angle, response, octave, some descending, and drop neighbours equal in
/// x, y, size and angle), then `retainBest(n)` (every keypoint at least as
/// strong as the n-th strongest; `n == 0` keeps all). kornia-imgproc does
/// the same, so both backends return their keypoints in one order.
pub(crate) fn final_order(keypoints: &[Keypoint], n: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..keypoints.len()).collect();
    order.sort_by(|&a, &b| {
        let (p, q) = (&keypoints[a], &keypoints[b]);
        p.x.total_cmp(&q.x)
            .then(p.y.total_cmp(&q.y))
            .then(q.size.total_cmp(&p.size))
            .then(p.angle.total_cmp(&q.angle))
            .then(q.response.total_cmp(&p.response))
            .then(q.octave.cmp(&p.octave))
            .then(a.cmp(&b))
    });
    let same = |a: &Keypoint, b: &Keypoint| a.x == b.x && a.y == b.y && a.size == b.size && a.angle == b.angle;
    let mut kept: Vec<usize> = Vec::with_capacity(order.len());
    for i in order {
        if kept.last().is_some_and(|&p| same(&keypoints[p], &keypoints[i])) {
            continue;
        }
        kept.push(i);
    }
    if n == 0 || kept.len() <= n {
        return kept;
    }
    let mut by_response = kept.clone();
    by_response.sort_by(|&a, &b| keypoints[b].response.total_cmp(&keypoints[a].response).then(a.cmp(&b)));
    let cutoff = keypoints[by_response[n - 1]].response;
    kept.into_iter().filter(|&i| keypoints[i].response >= cutoff).collect()
}

/// RootSIFT (Arandjelovic & Zisserman, CVPR 2012): the square root of the
/// L1-normalised descriptor, so that dot products compare Hellinger kernels;
/// the result has unit L2 norm and entries in [0, 1], quantised to u8.
pub fn root_sift_u8(descriptor: &[f32]) -> [u8; DESCRIPTOR_LEN] {
    let l1: f32 = descriptor.iter().map(|v| v.abs()).sum();
    let mut out = [0u8; DESCRIPTOR_LEN];
    if l1 > 0.0 {
        for (o, v) in out.iter_mut().zip(descriptor) {
            *o = ((v.abs() / l1).sqrt() * 255.0).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// The value the GPU sees for a stored byte (`unpack4x8unorm`).
pub fn dequantize(byte: u8) -> f32 {
    byte as f32 / 255.0
}
