// Types and constants that SIFT's kernels share (the scale space's
// `Plane`, the keypoint kernels' `Octave` and `RawKeypoint`), and
// OpenCV's fastAtan2. src/features/gpu.rs prepends this file to each; its
// Rust twins (the #[repr(C)] structs there) have the same fields in the
// same order.

// One plane's pass (the blurs, the halving, the upsampling).
struct Plane {
    width: u32,
    height: u32,
    // Blur column pass: COLUMN_WRITES_* bits (the layer, for the next blur
    // and the keypoint kernels; the DoG).
    column_writes: u32,
    // Blur row pass: the blocks of BLUR_BLOCK pixels whose window lies
    // inside the row (sift_blur.wgsl's `blur_rows`; the rest are
    // `blur_rows_border`'s).
    interior_first: u32,
    interior_end: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Texels of a row of `width` pixels (four pixels a texel).
fn row_texels(width: u32) -> u32 {
    return (width + 3u) / 4u;
}

// The index of an invocation in a line of them (`line_grid` in
// src/features/gpu.rs: rows of workgroups of at most the dispatch limit).
// IMAGE_WORKGROUP is prepended by the host.
fn line_index(gid: vec3<u32>, groups: vec3<u32>) -> u32 {
    return gid.y * groups.x * IMAGE_WORKGROUP + gid.x;
}

struct Octave {
    width: u32,
    height: u32,
    index: u32,          // octave number from 0 (the host undoes the 2x upsampling)
    raw_first: u32,      // this octave's region of `raw`
    raw_capacity: u32,
    oriented_capacity: u32,
    threshold: f32,      // |DoG| a candidate must exceed (0..255 units, OpenCV's floor)
    contrast: f32,       // contrast threshold (OpenCV's contrastThreshold)
    edge: f32,           // edge threshold (OpenCV's edgeThreshold)
    sigma: f32,          // blur of each octave's base (1.6)
    _pad0: u32,
    _pad1: u32,
}

struct RawKeypoint {
    x: f32,              // position in the octave's pixels, refined
    y: f32,
    size: f32,           // OpenCV's size (diameter) in the octave's pixels
    response: f32,       // |contrast| at the refined extremum
    octave: i32,         // OpenCV's packing: octave | layer << 8 | sub-layer << 16
    layer: i32,          // the DoG layer the refinement ended in (1..OCTAVE_LAYERS)
    column: i32,         // the pixel the refinement ended at
    row: i32,
}

struct OrientedKeypoint {
    x: f32,              // in the octave's pixels
    y: f32,
    size: f32,
    response: f32,
    angle: f32,          // degrees in [0, 360), OpenCV's KeyPoint::angle
    octave: i32,         // OpenCV's packing, as in RawKeypoint
    layer: u32,          // the Gaussian layer it was found in
    octave_index: u32,
}

// counts[0]: oriented keypoints of the image; counts[1 + o]: raw keypoints
// of octave o.
const ORIENTED_COUNT: u32 = 0u;
const IMG_BORDER: i32 = 5;
const MAX_INTERP_STEPS: i32 = 5;
const IMG_SCALE: f32 = 1.0 / 255.0;
const ORI_HIST_BINS: i32 = 36;
const ORI_RADIUS: f32 = 4.5;
const ORI_SIG_FCTR: f32 = 1.5;
const ORI_PEAK_RATIO: f32 = 0.8;

// OpenCV's fastAtan2 (degrees in [0, 360), about 0.3 deg off at most): the
// CPU reference bins gradients with it, so the GPU does too. Coefficients
// are kornia-imgproc's (f64 products narrowed to f32).
fn fast_atan2_deg(y: f32, x: f32) -> f32 {
    let ax = abs(x);
    let ay = abs(y);
    let c = min(ax, ay) / (max(ax, ay) + 2.220446049250313e-16);
    let c2 = c * c;
    var a = (((-2.539724588394165 * c2 + 8.914000511169434) * c2 - 18.66744613647461) * c2 + 57.28362274169922) * c;
    if (!(ax >= ay)) {
        a = 90.0 - a;
    }
    if (x < 0.0) {
        a = 180.0 - a;
    }
    if (y < 0.0) {
        a = 360.0 - a;
    }
    return a;
}
