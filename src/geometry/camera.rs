//! Cameras: pinhole intrinsics in OpenCV's pixel convention (the centre of
//! pixel (0, 0) is at (0, 0)), the size they were given for, and a lens
//! distortion that keypoints are undone from before any two-view solver sees
//! them.

use super::{Pose, Vec3};
use crate::error::{Error, Result};
use std::path::Path;

/// Pinhole intrinsics (pixels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The focal length in pixels, the mean of `fx` and `fy`: the one
    /// scale of a pixel that error thresholds and scale comparisons read.
    pub fn focal_px(&self) -> f64 {
        0.5 * (self.fx + self.fy)
    }

    /// The intrinsic matrix `K`.
    pub fn matrix(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// 7-Scenes' focal length (525 px at 640 x 480), scaled to the size,
    /// principal point at the image centre.
    pub fn default_for(width: u32, height: u32) -> Self {
        let f = 525.0 * width as f64 / 640.0;
        Intrinsics { fx: f, fy: f, cx: (width as f64 - 1.0) / 2.0, cy: (height as f64 - 1.0) / 2.0 }
    }

    /// Pixel of a world point seen from `pose`, with its depth; `None` behind.
    pub fn project(&self, pose: &Pose, point: &Vec3) -> Option<(f64, f64, f64)> {
        let cam = pose.rotation.inverse() * (point - pose.center);
        (cam.z > 1e-6).then(|| (self.fx * cam.x / cam.z + self.cx, self.fy * cam.y / cam.z + self.cy, cam.z))
    }

    /// The same camera for an image resized by `(sx, sy)`: pixel centres
    /// map as `x' = (x + 0.5) s - 0.5`.
    pub fn scaled(&self, sx: f64, sy: f64) -> Self {
        Intrinsics { fx: self.fx * sx, fy: self.fy * sy, cx: (self.cx + 0.5) * sx - 0.5, cy: (self.cy + 0.5) * sy - 0.5 }
    }

    pub fn is_valid(&self) -> bool {
        [self.fx, self.fy, self.cx, self.cy].iter().all(|v| v.is_finite()) && self.fx > 0.0 && self.fy > 0.0
    }
}

/// Radial-tangential lens distortion (OpenCV's first five terms, `k3` = 0),
/// applied to normalised coordinates. COLMAP's SIMPLE_RADIAL, RADIAL and
/// OPENCV models are special cases.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
}

impl Distortion {
    pub fn is_zero(&self) -> bool {
        *self == Distortion::default()
    }

    fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        let dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (x * radial + dx, y * radial + dy)
    }

    /// Inverts [`Distortion::apply`] by fixed-point iteration (as OpenCV's
    /// `undistortPoints`); converges for the mild distortion of photo lenses.
    fn undo(&self, xd: f64, yd: f64) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (fx, fy) = self.apply(x, y);
            x -= fx - xd;
            y -= fy - yd;
        }
        (x, y)
    }
}

/// A camera: intrinsics for images of `size` (or for whatever size the
/// image has, when `None`), and its distortion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub size: Option<(u32, u32)>,
    pub distortion: Distortion,
}

/// Relative difference of aspect ratios above which an image is not the
/// camera's resized (a crop or another camera): 1 %.
const ASPECT_TOLERANCE: f64 = 0.01;

impl Camera {
    pub fn pinhole(intrinsics: Intrinsics, size: Option<(u32, u32)>) -> Self {
        Camera { intrinsics, size, distortion: Distortion::default() }
    }

    /// The original 7-Scenes RGB camera as DSAC* and ACE take it: f = 525,
    /// c = (320, 240) at 640 x 480 (585 is its depth camera's).
    pub fn seven_scenes() -> Self {
        Camera::pinhole(Intrinsics { fx: 525.0, fy: 525.0, cx: 320.0, cy: 240.0 }, Some((640, 480)))
    }

    /// Intrinsics for an image of `width` x `height`: scaled from the
    /// camera's size, or an error when the aspect ratios disagree.
    pub fn for_image(&self, width: u32, height: u32) -> std::result::Result<Intrinsics, String> {
        let Some((w0, h0)) = self.size else { return Ok(self.intrinsics) };
        let (sx, sy) = (width as f64 / w0 as f64, height as f64 / h0 as f64);
        if ((sx - sy) / sx).abs() > ASPECT_TOLERANCE {
            return Err(format!("the image is {width}x{height} but its camera's intrinsics are for {w0}x{h0} (another aspect ratio)"));
        }
        Ok(self.intrinsics.scaled(sx, sy))
    }

    /// Undistorted pixel position (with the same pinhole intrinsics) of a
    /// keypoint seen with `k` (this camera's intrinsics at the image's size).
    pub fn undistort(&self, k: &Intrinsics, x: f64, y: f64) -> (f64, f64) {
        if self.distortion.is_zero() {
            return (x, y);
        }
        let (u, v) = self.distortion.undo((x - k.cx) / k.fx, (y - k.cy) / k.fy);
        (u * k.fx + k.cx, v * k.fy + k.cy)
    }

    /// [`Camera::undistort`] of every keypoint `(x, y)`.
    pub fn undistort_points(&self, k: &Intrinsics, points: &[[f32; 2]]) -> Vec<[f64; 2]> {
        points
            .iter()
            .map(|p| {
                let (x, y) = self.undistort(k, p[0] as f64, p[1] as f64);
                [x, y]
            })
            .collect()
    }

    /// Parses `--intrinsics`: `fx,fy,cx,cy` (for any image size, in its
    /// pixels), `fx,fy,cx,cy,width,height`, the preset `7scenes`, or a path
    /// to an `intrinsics.txt` file.
    pub fn parse_arg(text: &str) -> Result<Camera> {
        if text == "7scenes" || text == "seven-scenes" {
            return Ok(Camera::seven_scenes());
        }
        let fields: Vec<&str> = text.split(',').map(str::trim).collect();
        if fields.len() == 4 || fields.len() == 6 {
            if let Ok(values) = fields.iter().map(|f| f.parse::<f64>()).collect::<std::result::Result<Vec<f64>, _>>() {
                return camera_from_values(&values).map_err(|why| Error::Invalid(format!("--intrinsics {text:?}: {why}")));
            }
        }
        let path = Path::new(text);
        if path.is_file() {
            return read_intrinsics_txt(path);
        }
        Err(Error::Invalid(format!(
            "--intrinsics {text:?}: expected fx,fy,cx,cy[,width,height], the preset 7scenes, or an intrinsics.txt file"
        )))
    }
}

/// `fx fy cx cy [width height]` into a camera.
fn camera_from_values(v: &[f64]) -> std::result::Result<Camera, String> {
    let k = Intrinsics { fx: v[0], fy: v[1], cx: v[2], cy: v[3] };
    if !k.is_valid() {
        return Err("focal lengths must be positive and every value finite".into());
    }
    let size = match v.get(4..6) {
        Some([w, h]) if *w >= 1.0 && *h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0 && *w < 1e6 && *h < 1e6 => Some((*w as u32, *h as u32)),
        Some(_) => return Err("width and height must be positive whole numbers".into()),
        None => None,
    };
    Ok(Camera::pinhole(k, size))
}

/// The 7-Scenes-layout `intrinsics.txt` (what `pairloc synth` writes): one
/// line `fx fy cx cy width height` (the size may be left out).
pub fn read_intrinsics_txt(path: &Path) -> Result<Camera> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let (line_no, line) = text
        .lines()
        .enumerate()
        .find(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .ok_or_else(|| Error::parse(path, 1, "no intrinsics line (expected `fx fy cx cy width height`)"))?;
    let fields: Vec<&str> = line.split_whitespace().collect();
    if fields.len() != 4 && fields.len() != 6 {
        return Err(Error::parse(path, line_no + 1, format!("{} fields; expected `fx fy cx cy width height`", fields.len())));
    }
    // Parsed here, not with data::poses: geometry stays below the data formats.
    let values = fields
        .iter()
        .map(|f| f.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| Error::parse(path, line_no + 1, format!("{f:?} is not a finite number"))))
        .collect::<Result<Vec<f64>>>()?;
    camera_from_values(&values).map_err(|why| Error::parse(path, line_no + 1, why))
}
