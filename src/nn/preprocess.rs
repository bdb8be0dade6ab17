//! Image preparation as torchvision evaluates ImageNet models on PIL images:
//! `Resize(256)` (short side, bilinear with antialiasing), `CenterCrop(224)`,
//! `ToTensor()`, `Normalize(mean, std)`.
//!
//! The resize reimplements Pillow's `ImagingResample` for 8-bit images: a
//! triangle filter widened by the downscale factor, coefficients in 22-bit
//! fixed point, a horizontal pass into an 8-bit image and a vertical pass,
//! each rounded and clipped. On PNG input it reproduces PIL's pixels exactly
//! (tested against torchvision's tensors).

use crate::error::{Error, Result};
use std::path::Path;

pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Sizes of the preprocessing: the short side is resized to `resize`, then
/// the centre `crop` x `crop` is taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Preprocess {
    pub resize: usize,
    pub crop: usize,
}

impl Default for Preprocess {
    fn default() -> Self {
        Preprocess { resize: 256, crop: 224 }
    }
}

/// An 8-bit RGB image, row-major, 3 bytes a pixel.
#[derive(Clone, Debug)]
pub struct Rgb8 {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

/// Decodes PNG or JPEG (by content, not extension) to RGB.
pub fn decode(bytes: &[u8]) -> std::result::Result<Rgb8, String> {
    let img = image::load_from_memory(bytes).map_err(|e| e.to_string())?;
    let rgb = img.to_rgb8();
    let (width, height) = (rgb.width() as usize, rgb.height() as usize);
    if width == 0 || height == 0 {
        return Err("image has no pixels".into());
    }
    Ok(Rgb8 { width, height, pixels: rgb.into_raw() })
}

pub fn load(path: &Path) -> Result<Rgb8> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode(&bytes).map_err(|reason| Error::Image { path: path.to_path_buf(), reason })
}

impl Preprocess {
    pub fn validate(&self) -> Result<()> {
        if self.crop == 0 || self.crop > self.resize {
            return Err(Error::Invalid(format!(
                "crop size {} must be between 1 and the resize size {}",
                self.crop, self.resize
            )));
        }
        Ok(())
    }

    /// torchvision's output size for `Resize(resize)`: the short side becomes
    /// `resize`, the long side `int(resize * long / short)`.
    pub fn resized_size(&self, width: usize, height: usize) -> (usize, usize) {
        let (short, long) = if width <= height { (width, height) } else { (height, width) };
        let new_long = ((self.resize * long) as f64 / short as f64) as usize;
        if width <= height {
            (self.resize, new_long)
        } else {
            (new_long, self.resize)
        }
    }

    /// The image as a normalised CHW float tensor of `3 x crop x crop`.
    pub fn tensor(&self, img: &Rgb8) -> Result<Vec<f32>> {
        self.validate()?;
        let (w, h) = self.resized_size(img.width, img.height);
        let resized = resize_bilinear_antialias(img, w, h);
        let (top, left) = (center_offset(h, self.crop), center_offset(w, self.crop));
        Ok(to_normalized_chw(&resized, left, top, self.crop, self.crop))
    }
}

/// `int(round((size - crop) / 2))` with Python's round-half-to-even.
fn center_offset(size: usize, crop: usize) -> usize {
    let twice = size - crop;
    let half = twice / 2;
    if twice % 2 == 1 && half % 2 == 1 {
        half + 1
    } else {
        half
    }
}

/// ToTensor then Normalize, on the window `[left, left+cw) x [top, top+ch)`.
fn to_normalized_chw(img: &Rgb8, left: usize, top: usize, cw: usize, ch: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; 3 * cw * ch];
    for c in 0..3 {
        for y in 0..ch {
            for x in 0..cw {
                let v = img.pixels[((top + y) * img.width + left + x) * 3 + c] as f32 / 255.0;
                out[(c * ch + y) * cw + x] = (v - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            }
        }
    }
    out
}

const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Per output index: the first input index, and the fixed-point weights.
struct Coefficients {
    bounds: Vec<(usize, usize)>,
    weights: Vec<Vec<i32>>,
}

/// Pillow's `precompute_coeffs` with the bilinear (triangle) filter, and
/// `normalize_coeffs_8bpc`.
fn coefficients(in_size: usize, out_size: usize) -> Coefficients {
    let scale = in_size as f64 / out_size as f64;
    let filter_scale = scale.max(1.0);
    let support = filter_scale; // the triangle's support is 1
    let mut bounds = Vec::with_capacity(out_size);
    let mut weights = Vec::with_capacity(out_size);
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        let xmin = ((center - support + 0.5) as i64).max(0) as usize; // C truncation
        let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
        let count = xmax.saturating_sub(xmin);
        let raw: Vec<f64> = (0..count)
            .map(|x| {
                let t = ((x + xmin) as f64 - center + 0.5) * (1.0 / filter_scale);
                (1.0 - t.abs()).max(0.0)
            })
            .collect();
        let total: f64 = raw.iter().sum();
        let fixed = raw
            .iter()
            .map(|&w| {
                let w = if total != 0.0 { w / total } else { w };
                let s = w * (1u32 << PRECISION_BITS) as f64;
                if s < 0.0 { (s - 0.5) as i32 } else { (s + 0.5) as i32 }
            })
            .collect();
        bounds.push((xmin, count));
        weights.push(fixed);
    }
    Coefficients { bounds, weights }
}

fn clip8(acc: i64) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Pillow's `Image.resize(size, BILINEAR)` for RGB images.
pub fn resize_bilinear_antialias(img: &Rgb8, out_w: usize, out_h: usize) -> Rgb8 {
    let horizontal = coefficients(img.width, out_w);
    let vertical = coefficients(img.height, out_h);
    let round = 1i64 << (PRECISION_BITS - 1);
    // Pillow skips a pass whose size does not change.
    let tmp = if out_w != img.width {
        // Only the rows the vertical pass will read.
        let first = vertical.bounds.first().map_or(0, |b| b.0);
        let last = vertical.bounds.last().map_or(0, |b| b.0 + b.1);
        let rows = last - first;
        let mut pixels = vec![0u8; rows * out_w * 3];
        for y in 0..rows {
            let src = &img.pixels[(y + first) * img.width * 3..];
            for (x, ((xmin, _), k)) in horizontal.bounds.iter().zip(&horizontal.weights).enumerate() {
                for c in 0..3 {
                    let acc = k.iter().enumerate().fold(round, |a, (i, &w)| a + src[(xmin + i) * 3 + c] as i64 * w as i64);
                    pixels[(y * out_w + x) * 3 + c] = clip8(acc);
                }
            }
        }
        (Rgb8 { width: out_w, height: rows, pixels }, first)
    } else {
        (img.clone(), 0)
    };
    let (src, first) = tmp;
    if out_h == img.height {
        return src;
    }
    let mut pixels = vec![0u8; out_h * out_w * 3];
    for (y, ((ymin, _), k)) in vertical.bounds.iter().zip(&vertical.weights).enumerate() {
        for x in 0..out_w {
            for c in 0..3 {
                let acc = k
                    .iter()
                    .enumerate()
                    .fold(round, |a, (i, &w)| a + src.pixels[((ymin - first + i) * out_w + x) * 3 + c] as i64 * w as i64);
                pixels[(y * out_w + x) * 3 + c] = clip8(acc);
            }
        }
    }
    Rgb8 { width: out_w, height: out_h, pixels }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn center_offset_rounds_half_to_even() {
        // Python: int(round(33 / 2)) = 16, int(round(35 / 2)) = 18
        assert_eq!(center_offset(257, 224), 16);
        assert_eq!(center_offset(259, 224), 18);
        assert_eq!(center_offset(256, 224), 16);
    }

    #[test]
    fn resized_size_follows_torchvision() {
        let p = Preprocess::default();
        assert_eq!(p.resized_size(640, 480), (341, 256));
        assert_eq!(p.resized_size(480, 640), (256, 341));
        assert_eq!(p.resized_size(300, 300), (256, 256));
    }

    #[test]
    fn identity_resize_keeps_pixels() {
        let img = Rgb8 { width: 5, height: 3, pixels: (0..45).map(|v| v as u8 * 5).collect() };
        let out = resize_bilinear_antialias(&img, 5, 3);
        assert_eq!(out.pixels, img.pixels);
    }

    #[test]
    fn constant_image_stays_constant() {
        let img = Rgb8 { width: 37, height: 23, pixels: vec![77; 37 * 23 * 3] };
        let out = resize_bilinear_antialias(&img, 11, 60);
        assert!(out.pixels.iter().all(|&v| v == 77));
    }
}
