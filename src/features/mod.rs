//! Local features for geometric relative poses.
//!
//! ```text
//! RGB image ─→ grey (ITU-R 601, 0..255 f32, as OpenCV)
//!           ─→ SIFT (kornia-imgproc, OpenCV-compatible; small images upsampled 2x first)
//!           ─→ strongest `max_keypoints` by response
//!           ─→ RootSIFT (L1-normalise, square root: unit L2) ─→ u8 (x 255, rounded)
//! ```
//!
//! Descriptors are kept as u8 (128 bytes a keypoint): the GPU matcher
//! ([`crate::matching`]) unpacks them with `unpack4x8unorm`, so the map's
//! features move to the device at a quarter of the f32 size, and the CPU
//! reference sees exactly the same values.

use crate::error::{Error, Result};
use crate::nn::preprocess::Rgb8;
use kornia_imgproc::features::{sift_detect_and_compute, FirstOctave, SiftConfig, SiftWorkspace};

/// Bytes (and dimensions) of one descriptor.
pub const DESCRIPTOR_LEN: usize = 128;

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
}

impl Default for FeatureOptions {
    fn default() -> Self {
        FeatureOptions { max_keypoints: 1024, contrast_threshold: 0.001, upsample_below: 480 }
    }
}

/// A reusable extractor: holds SIFT's scratch planes between images.
pub struct Extractor {
    options: FeatureOptions,
    workspace: SiftWorkspace,
}

impl Extractor {
    pub fn new(options: FeatureOptions) -> Self {
        Extractor { options, workspace: SiftWorkspace::new() }
    }

    pub fn options(&self) -> FeatureOptions {
        self.options
    }

    /// SIFT keypoints and RootSIFT u8 descriptors of `image`. A textureless
    /// image gives an empty set, not an error.
    pub fn extract(&mut self, image: &Gray) -> Result<Features> {
        let config = SiftConfig {
            n_features: self.options.max_keypoints,
            contrast_threshold: self.options.contrast_threshold,
            ..SiftConfig::default()
        };
        let short_side = image.width.min(image.height);
        let first = if short_side < self.options.upsample_below { FirstOctave::Double } else { FirstOctave::Native };
        let found = sift_detect_and_compute(&mut self.workspace, &image.pixels, image.width, image.height, &config, first, usize::MAX, false)
            .map_err(|e| Error::Invalid(format!("SIFT on a {}x{} image: {e}", image.width, image.height)))?;
        let mut descriptors = Vec::with_capacity(found.len() * DESCRIPTOR_LEN);
        for d in found.descriptors.chunks_exact(DESCRIPTOR_LEN) {
            descriptors.extend(root_sift_u8(d));
        }
        Ok(Features {
            width: image.width as u32,
            height: image.height as u32,
            keypoints: found.keypoints.iter().map(|k| [k.x, k.y]).collect(),
            descriptors,
        })
    }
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
