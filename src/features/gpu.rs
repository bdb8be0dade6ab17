//! SIFT on the GPU: OpenCV's detector and descriptor in WGSL, the same
//! recipe as kornia-imgproc's CPU SIFT (the reference, [`super::Backend::Cpu`]).
//!
//! ```text
//! grey ─→ [2x up] ─→ base blur ─→ per octave: 5 blurs (rows, columns + DoG)
//!      ─→ extrema, refined (atomic append)  ─→ orientation histograms
//!      ─→ halve layer 3 into the next octave's base
//!   (one submission; counts and oriented keypoints read back)
//! host: OpenCV's order and duplicate removal, keep the strongest N
//!   ─→ descriptors of the kept ones, RootSIFT u8 (second submission)
//! ```
//!
//! Shaders: `sift_scale_space.wgsl`, `sift_blur.wgsl` (one module per
//! set of taps), `sift_keypoints.wgsl`,
//! `sift_orientation.wgsl`, `sift_descriptors.wgsl` (types shared in
//! `sift_types.wgsl`). Every plane (the layers, the DoGs) is an
//! rgba32float texture of four pixels of a row a texel, an octave's
//! layers and its DoGs each one array texture: on llvmpipe a texel fetch
//! of four pixels costs what a storage load of one f32 does, and a texel
//! store a fraction of four f32 stores. An image is thus limited by a
//! plane against the adapter's 2D texture size, not by the pyramid.
//!
//! The buffers and bind groups of one image size are kept (a [`Plan`]), so
//! a stream of same-sized images (a map, a camera) pays for them once.

use super::{FeatureOptions, Keypoint, Sift, DESCRIPTOR_LEN, EDGE_THRESHOLD, OCTAVE_LAYERS, SIGMA};
use crate::error::{Error, Result};
use crate::gpu::profile::{profile, KernelTime};
use crate::gpu::{bind_numbered, bind_resources, Dispatch, Gpu, Launch};
use std::sync::Arc;

/// Pixels of a row per workgroup of the image kernels.
const IMAGE_WORKGROUP: u32 = 64;
/// Outputs of a blur invocation along the blur's direction (the WGSL
/// holds them in four vec4s, so 16).
const BLUR_BLOCK: u32 = 16;
/// Pixels of a column one invocation of the extrema kernel tests, its
/// patches sliding down a row at a time.
const EXTREMA_ROWS: u32 = 8;
/// Rows of a texel column one invocation of the gradients kernel takes,
/// sliding down (three texel fetches a row instead of five).
const GRADIENT_ROWS: u32 = 8;
const _: () = assert!(4 * EXTREMA_ROWS <= 32, "sift_keypoints.wgsl marks an invocation's extrema as 4 bits a row of one u32");
/// Keypoints per workgroup of the orientation and descriptor kernels.
const KEYPOINT_WORKGROUP: u32 = 64;
/// u32 words of one descriptor on the device (bytes packed four to a word).
const DESCRIPTOR_WORDS: usize = DESCRIPTOR_LEN / 4;
/// Oriented keypoints read back with the counts (the rest, if more, in a
/// second readback): 32 bytes each, so 256 KiB; textured 640x480 images
/// give a few thousand.
const PREFETCH: usize = 8192;

const SIFT_TYPES: &str = include_str!("../../shaders/sift_types.wgsl");

/// What a blur's column pass writes (`Plane::column_writes`, bits): the
/// layer (all but the top one, which nothing reads but its DoG), the DoG
/// against the layer below (all but the base).
const COLUMN_WRITES_LAYER: u32 = 1;
const COLUMN_WRITES_DOG: u32 = 2;

/// The constants every SIFT module is assembled with.
fn shader_constants() -> [(&'static str, u32); 8] {
    [
        ("IMAGE_WORKGROUP", IMAGE_WORKGROUP),
        ("BLUR_BLOCK", BLUR_BLOCK),
        ("KEYPOINT_WORKGROUP", KEYPOINT_WORKGROUP),
        ("EXTREMA_ROWS", EXTREMA_ROWS),
        ("GRADIENT_ROWS", GRADIENT_ROWS),
        ("OCTAVE_LAYERS", OCTAVE_LAYERS as u32),
        ("COLUMN_WRITES_LAYER", COLUMN_WRITES_LAYER),
        ("COLUMN_WRITES_DOG", COLUMN_WRITES_DOG),
    ]
}

/// The WGSL modules as compiled: constants, the shared types, the kernels
/// (the blurs: [`blur_sources`]).
pub fn shader_sources() -> [String; 5] {
    let assemble = |kernel: &str| crate::gpu::wgsl::assemble(&shader_constants(), &[SIFT_TYPES, kernel]);
    [
        assemble(include_str!("../../shaders/sift_scale_space.wgsl")),
        assemble(include_str!("../../shaders/sift_keypoints.wgsl")),
        assemble(include_str!("../../shaders/sift_gradients.wgsl")),
        assemble(include_str!("../../shaders/sift_orientation.wgsl")),
        assemble(include_str!("../../shaders/sift_descriptors.wgsl")),
    ]
}

/// Every blur module SIFT compiles (an image's own and an upsampled one's),
/// with its sigma.
pub fn blur_sources() -> Vec<(f64, String)> {
    let mut sigmas = blur_sigmas(false);
    sigmas.push(blur_sigmas(true)[0]);
    sigmas.into_iter().map(|s| (s, blur_source(&gaussian_taps(s)))).collect()
}

/// `sift_blur.wgsl` for one set of taps: their count as TAP_COUNT, the
/// taps as a `TAPS` array of f32 literals (Rust's shortest round-trip
/// digits with the `f` suffix, so each parses back to the same f32).
pub fn blur_source(taps: &[f32]) -> String {
    // sift_blur.wgsl's reflection holds for radii under the smallest
    // plane's side (an octave under 16 pixels ends the pyramid).
    assert!(taps.len() % 2 == 1 && taps.len() / 2 < 16, "SIFT blur of {} taps", taps.len());
    let window = RowWindow::of(taps.len());
    let mut constants = shader_constants().to_vec();
    constants.extend([
        ("TAP_COUNT", taps.len() as u32),
        ("RADIUS", window.radius),
        ("ALIGN", window.align),
        ("WINDOW", window.pixels),
        ("WINDOW_TEXELS", window.texels),
        ("BLOCK_TEXELS", BLUR_BLOCK / 4),
    ]);
    let literals: Vec<String> = taps.iter().map(|t| format!("{t:?}f")).collect();
    let taps = format!("const TAPS = array<f32, {}>({});\n", taps.len(), literals.join(", "));
    crate::gpu::wgsl::assemble(&constants, &[SIFT_TYPES, &taps, include_str!("../../shaders/sift_blur.wgsl")])
}

/// The pixels a row block of the blur reads (sift_blur.wgsl): RADIUS
/// before its BLUR_BLOCK outputs to RADIUS after. Blocks start on texels
/// (BLUR_BLOCK is a multiple of 4), so the window's first pixel is
/// `align` pixels into its first texel, whatever the block.
struct RowWindow {
    radius: u32,
    align: u32,
    pixels: u32,
    /// Texels from the one holding the first pixel to the one holding the last.
    texels: u32,
}

const _: () = assert!(BLUR_BLOCK % 4 == 0, "row blocks start on texels of four pixels");

impl RowWindow {
    fn of(taps: usize) -> RowWindow {
        let radius = (taps / 2) as u32;
        let align = (4 - radius % 4) % 4;
        let pixels = BLUR_BLOCK + 2 * radius;
        RowWindow { radius, align, pixels, texels: (align + pixels).div_ceil(4) }
    }

    /// The row blocks `blur_rows` takes: those whose window lies inside a
    /// row of `width` pixels, texels included; the rest are
    /// `blur_rows_border`'s.
    fn interior_blocks(&self, width: usize) -> (u32, u32) {
        let (radius, block) = (self.radius as usize, BLUR_BLOCK as usize);
        let first = (radius + self.align as usize).div_ceil(block);
        // Block b's last pixel read is b * block + block - 1 + radius.
        let end = if width >= block + radius { (width - block - radius) / block + 1 } else { 0 };
        (first as u32, end.max(first) as u32)
    }
}

// Twins of the WGSL structs (same fields, same order).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct PlaneParams {
    width: u32,
    height: u32,
    column_writes: u32,
    interior_first: u32,
    interior_end: u32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct OctaveParams {
    width: u32,
    height: u32,
    index: u32,
    raw_first: u32,
    raw_capacity: u32,
    oriented_capacity: u32,
    threshold: f32,
    contrast: f32,
    edge: f32,
    sigma: f32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct OrientedKeypoint {
    x: f32,
    y: f32,
    size: f32,
    response: f32,
    angle: f32,
    octave: i32,
    layer: u32,
    octave_index: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct Task {
    x: f32,
    y: f32,
    scale: f32,
    angle: f32,
    out: u32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct DescribeParams {
    width: u32,
    height: u32,
    first: u32,
    count: u32,
}

/// Bytes of one raw keypoint on the device (`RawKeypoint`: 8 words).
const RAW_BYTES: u64 = 32;

struct Kernels {
    /// One pair of blur passes per set of taps, made as plans need them.
    blurs: Vec<Blur>,
    halve: wgpu::ComputePipeline,
    upsample: wgpu::ComputePipeline,
    extrema: wgpu::ComputePipeline,
    gradients: wgpu::ComputePipeline,
    orientation_grid: wgpu::ComputePipeline,
    orientation: wgpu::ComputePipeline,
    describe: wgpu::ComputePipeline,
}

/// The passes of one Gaussian blur, its taps in the code: the rows
/// inside, the rows' ends, the columns.
struct Blur {
    taps: Vec<f32>,
    rows: wgpu::ComputePipeline,
    row_ends: wgpu::ComputePipeline,
    columns: wgpu::ComputePipeline,
}

impl Kernels {
    fn new(gpu: &Gpu) -> Kernels {
        let [scale_space, keypoints, gradients, orientation, descriptors] = shader_sources();
        let scale_space = gpu.shader("sift_scale_space.wgsl", &scale_space);
        let keypoints = gpu.shader("sift_keypoints.wgsl", &keypoints);
        let gradients = gpu.shader("sift_gradients.wgsl", &gradients);
        let orientation = gpu.shader("sift_orientation.wgsl", &orientation);
        let descriptors = gpu.shader("sift_descriptors.wgsl", &descriptors);
        Kernels {
            blurs: Vec::new(),
            halve: gpu.pipeline(&scale_space, "halve"),
            upsample: gpu.pipeline(&scale_space, "upsample"),
            extrema: gpu.pipeline(&keypoints, "extrema"),
            gradients: gpu.pipeline(&gradients, "gradients_of_layers"),
            orientation_grid: gpu.pipeline(&orientation, "orientation_grid"),
            orientation: gpu.pipeline(&orientation, "orientation"),
            describe: gpu.pipeline(&descriptors, "describe"),
        }
    }

    /// Compiles the blurs of these taps unless an earlier plan did (an
    /// upsampled image adds one: its base blur differs).
    fn make_blurs(&mut self, gpu: &Gpu, taps: &[Vec<f32>]) {
        for t in taps {
            if self.blurs.iter().all(|b| &b.taps != t) {
                let module = gpu.shader("sift_blur.wgsl", &blur_source(t));
                self.blurs.push(Blur {
                    taps: t.clone(),
                    rows: gpu.pipeline(&module, "blur_rows"),
                    row_ends: gpu.pipeline(&module, "blur_rows_border"),
                    columns: gpu.pipeline(&module, "blur_columns"),
                });
            }
        }
    }

    fn blur(&self, taps: &[f32]) -> &Blur {
        self.blurs.iter().find(|b| b.taps == taps).expect("make_blurs compiled every plan's blurs")
    }
}

/// One octave's planes and launches.
struct OctavePlan {
    width: u32,
    height: u32,
    /// Gaussian layers 0..=OCTAVE_LAYERS + 1 as the kernels read them, one
    /// plane each (the top blur, layer OCTAVE_LAYERS + 2, writes only its
    /// DoG).
    gauss: Vec<wgpu::TextureView>,
    /// The descriptor dispatch of each layer keypoints are found in
    /// (1..=OCTAVE_LAYERS), in that order, reading its gradients.
    describe: Vec<DescribeLayer>,
}

/// One Gaussian layer's descriptor dispatch: `params` holds its range of
/// the tasks, `bind` binds that layer.
struct DescribeLayer {
    params: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

/// Everything one image size needs, built once per size (and again,
/// larger, when an image overflows a keypoint list).
struct Plan {
    width: usize,
    height: usize,
    /// Whether octave 0 is the image upsampled 2x.
    doubled: bool,
    capacity: Capacity,
    input: Input,
    octaves: Vec<OctavePlan>,
    counts: wgpu::Buffer,
    oriented: wgpu::Buffer,
    readback: wgpu::Buffer,
    tasks: wgpu::Buffer,
    descriptors: wgpu::Buffer,
    /// The descriptors' readback, as large as `descriptors`.
    describe_readback: wgpu::Buffer,
    /// The detection's launches, each named for [`GpuSift::profile`].
    detect: Vec<(&'static str, Launch)>,
    /// Buffers and textures only the recorded launches read (the layers,
    /// the DoGs): held here so that their life is the plan's.
    _held: Vec<wgpu::Buffer>,
    _textures: Vec<wgpu::Texture>,
}

/// Where the image goes: the texture the base blur reads, or, for an
/// image upsampled first, the buffer the upsampling reads.
enum Input {
    Texture(wgpu::Texture),
    Buffer(wgpu::Buffer),
}

impl Input {
    fn upload(&self, gpu: &Gpu, pixels: &[f32], width: usize) {
        match self {
            Input::Buffer(buffer) => gpu.queue.write_buffer(buffer, 0, bytemuck::cast_slice(pixels)),
            Input::Texture(texture) => {
                let stride = 4 * texels(width);
                let padded: Vec<f32>;
                let rows = if stride == width {
                    pixels
                } else {
                    // The last texel of a row repeats the row's last pixel
                    // (nothing reads it).
                    padded = pixels.chunks_exact(width).flat_map(|row| row.iter().copied().chain(std::iter::repeat_n(row[width - 1], stride - width))).collect();
                    &padded
                };
                let layout = wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(4 * stride as u32), rows_per_image: None };
                gpu.queue.write_texture(texture.as_image_copy(), bytemuck::cast_slice(rows), layout, texture.size());
            }
        }
    }
}

/// The grid of a line of `invocations` (sift_types.wgsl's `line_index`):
/// workgroups of IMAGE_WORKGROUP along x, in rows of at most the dispatch
/// limit (a small image's octaves are a fraction of a workgroup a row, so
/// a workgroup a row left most of their lanes idle).
fn line_grid(invocations: u32) -> [u32; 3] {
    let groups = invocations.div_ceil(IMAGE_WORKGROUP);
    let x = groups.clamp(1, crate::gpu::MAX_WORKGROUPS_PER_DIM);
    [x, groups.div_ceil(x), 1]
}

/// Texels of a row of a plane: four pixels each.
fn texels(width: usize) -> usize {
    width.div_ceil(4)
}

/// A plane as the blurs read and write it: rgba32float, four pixels of a
/// row a texel.
fn plane_texture(gpu: &Gpu, label: &str, width: usize, height: usize) -> Result<wgpu::Texture> {
    planes_texture(gpu, label, width, height, 1)
}

/// `layers` such planes in one array texture.
fn planes_texture(gpu: &Gpu, label: &str, width: usize, height: usize, layers: usize) -> Result<wgpu::Texture> {
    array_texture(gpu, label, (width, height), texels(width), layers)
}

/// The gradients of `layers` planes (sift_gradients.wgsl): rgba32float,
/// two pixels of a row a texel, (magnitude, direction) each.
fn gradients_texture(gpu: &Gpu, width: usize, height: usize, layers: usize) -> Result<wgpu::Texture> {
    array_texture(gpu, "sift gradients", (width, height), 2 * texels(width), layers)
}

/// An rgba32float array texture of `texels` x `size.1` for a plane of
/// `size` pixels.
fn array_texture(gpu: &Gpu, label: &str, size: (usize, usize), texels: usize, layers: usize) -> Result<wgpu::Texture> {
    let ((width, height), limit) = (size, gpu.limits.max_texture_dimension_2d as usize);
    if texels > limit || height > limit {
        return Err(Error::Invalid(format!("SIFT on a {width}x{height} plane: {} adapter allows 2D textures of {limit} texels a side, and a row takes {texels}", gpu.info.name)));
    }
    Ok(gpu.device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d { width: texels as u32, height: height as u32, depth_or_array_layers: layers as u32 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::STORAGE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    }))
}

/// Room for keypoints: raw ones per octave, and oriented ones of the image
/// (every oriented keypoint can be described, so the descriptor lists have
/// the same room).
#[derive(Clone, Debug, PartialEq)]
struct Capacity {
    raw: Vec<u32>,
    oriented: u32,
}

impl Capacity {
    /// A sixteenth of each octave's pixels: far above what textured photos
    /// give (a few thousand keypoints at 640x480); an overflow only costs
    /// a second run.
    fn for_sizes(sizes: &[(usize, usize)]) -> Capacity {
        let raw: Vec<u32> = sizes.iter().map(|&(w, h)| ((w * h / 16) as u32).max(1024)).collect();
        let oriented = raw.iter().sum::<u32>() / 2 + 1024;
        Capacity { raw, oriented }
    }
}

/// The octave sizes SIFT visits for a base of `width x height` (OpenCV's
/// count: round(log2(short side)) - 2, plus one for an upsampled base; an
/// octave under 16 pixels a side ends the pyramid, as in kornia-imgproc).
fn octave_sizes(width: usize, height: usize, doubled: bool) -> Vec<(usize, usize)> {
    let v = (width.min(height) as f64).log2() - 2.0;
    let count = (v.round_ties_even() as i64 + doubled as i64).max(1) as usize;
    let mut sizes = Vec::new();
    let (mut w, mut h) = (width, height);
    while sizes.len() < count && w >= 16 && h >= 16 {
        sizes.push((w, h));
        (w, h) = (w / 2, h / 2);
    }
    sizes
}

/// OpenCV's `getGaussianKernel` size for a sigma (8 sigma + 1, odd).
fn gaussian_size(sigma: f64) -> usize {
    ((sigma * 8.0 + 1.0).round_ties_even() as usize) | 1
}

/// OpenCV's `getGaussianKernel(n, sigma, CV_32F)` for sigma > 0: exp(-x^2 /
/// 2 sigma^2) normalised to sum 1, computed in f64 and narrowed.
fn gaussian_taps(sigma: f64) -> Vec<f32> {
    let n = gaussian_size(sigma);
    let half = (n / 2) as f64;
    let values: Vec<f64> = (0..n).map(|i| (-((i as f64 - half).powi(2)) / (2.0 * sigma * sigma)).exp()).collect();
    let sum: f64 = values.iter().sum();
    values.iter().map(|v| (v / sum) as f32).collect()
}

/// The blur of each layer: the base's (from the 0.5 assumed in the input,
/// 1.0 once upsampled, to SIGMA), then the increments that take layer i-1
/// to SIGMA * 2^(i / OCTAVE_LAYERS) (OpenCV's `buildGaussianPyramid`).
fn blur_sigmas(doubled: bool) -> Vec<f64> {
    let assumed: f64 = if doubled { 1.0 } else { 0.5 };
    let mut sigmas = vec![(SIGMA * SIGMA - assumed * assumed).max(0.01).sqrt()];
    let k = 2f64.powf(1.0 / OCTAVE_LAYERS as f64);
    for i in 1..OCTAVE_LAYERS + 3 {
        let previous = k.powf(i as f64 - 1.0) * SIGMA;
        let total = previous * k;
        sigmas.push((total * total - previous * previous).sqrt());
    }
    sigmas
}

/// SIFT's detector and descriptor on a device.
pub struct GpuSift {
    gpu: Arc<Gpu>,
    options: FeatureOptions,
    kernels: Kernels,
    plan: Option<Plan>,
    /// Oriented keypoints read back with the counts ([`PREFETCH`]).
    prefetch: usize,
}

impl GpuSift {
    pub fn new(gpu: Arc<Gpu>, options: FeatureOptions) -> GpuSift {
        let kernels = Kernels::new(&gpu);
        GpuSift { gpu, options, kernels, plan: None, prefetch: PREFETCH }
    }

    /// Keypoints (the strongest `max_keypoints`, in OpenCV's order) and
    /// RootSIFT u8 descriptors of a grey image (0..255, row-major). A blank
    /// or tiny image gives none.
    pub fn detect(&mut self, pixels: &[f32], width: usize, height: usize) -> Result<Sift> {
        crate::gpu::block_on(self.detect_async(pixels, width, height))
    }

    /// [`GpuSift::detect`], awaiting the device (a browser's readbacks).
    pub async fn detect_async(&mut self, pixels: &[f32], width: usize, height: usize) -> Result<Sift> {
        if width == 0 || height == 0 || pixels.len() != width * height {
            return Err(Error::Invalid(format!("SIFT on a {width}x{height} image with {} pixels", pixels.len())));
        }
        let doubled = width.min(height) < self.options.upsample_below;
        let sizes = if doubled { octave_sizes(2 * width, 2 * height, true) } else { octave_sizes(width, height, false) };
        if sizes.is_empty() {
            return Ok(Sift { width: width as u32, height: height as u32, ..Sift::default() });
        }
        // The first octave is the largest plane: said in the image's terms,
        // before any plane is made.
        let ((w0, h0), limit) = (sizes[0], self.gpu.limits.max_texture_dimension_2d as usize);
        if texels(w0) > limit || h0 > limit {
            let upsampled = if doubled { " (upsampled 2x: its short side is under upsample_below)" } else { "" };
            return Err(Error::Frame(format!(
                "SIFT on a {width}x{height} image: its first octave is {w0}x{h0}{upsampled}, {} texels by {h0}, and {} allows 2D textures of {limit} texels a side",
                texels(w0),
                self.gpu.info.name
            )));
        }
        if !self.plan.as_ref().is_some_and(|p| p.width == width && p.height == height) {
            self.plan = None;
            self.plan = Some(self.build_plan(width, height, doubled, &sizes, Capacity::for_sizes(&sizes))?);
        }
        let mut runs = 0;
        let oriented = loop {
            let plan = self.plan.as_ref().expect("a plan was just made");
            plan.input.upload(&self.gpu, pixels, width);
            let (counts, oriented) = self.run_detect(plan).await?;
            runs += 1;
            match grown(plan, &counts) {
                // A run grows the lists to the counts it saw: the second run
                // stores every extremum, and so may orient more of them than
                // the first could; a third overflow means counts that never
                // settle.
                Some(_) if runs >= MAX_RUNS || !plausible(&counts, &sizes) => {
                    return Err(Error::Gpu(format!("SIFT keypoint counts {counts:?} after {runs} runs on a {width}x{height} image: the device returned what the kernels cannot write")));
                }
                Some(bigger) => {
                    self.plan = None;
                    self.plan = Some(self.build_plan(width, height, doubled, &sizes, bigger)?);
                }
                None => break oriented,
            }
        };
        let (keypoints, order) = self.kept(&oriented);
        let descriptors = self.describe(&oriented, &order).await?;
        Ok(Sift { width: width as u32, height: height as u32, keypoints: order.iter().map(|&i| keypoints[i]).collect(), descriptors })
    }

    /// The oriented keypoints in the image's pixels, and the indices of
    /// the ones kept, in OpenCV's order.
    fn kept(&self, oriented: &[OrientedKeypoint]) -> (Vec<Keypoint>, Vec<usize>) {
        let doubled = self.plan.as_ref().expect("detection made a plan").doubled;
        let keypoints: Vec<Keypoint> = oriented.iter().map(|k| image_keypoint(k, doubled)).collect();
        let order = super::final_order(&keypoints, self.options.max_keypoints);
        (keypoints, order)
    }

    fn build_plan(&mut self, width: usize, height: usize, doubled: bool, sizes: &[(usize, usize)], capacity: Capacity) -> Result<Plan> {
        let taps: Vec<Vec<f32>> = blur_sigmas(doubled).into_iter().map(gaussian_taps).collect();
        self.kernels.make_blurs(&self.gpu, &taps);
        let gpu = &*self.gpu;
        let k = &self.kernels;
        let layers = OCTAVE_LAYERS + 3;
        let blurs: Vec<&Blur> = taps.iter().map(|t| k.blur(t)).collect();
        let (bw, bh) = sizes[0];
        let mut textures = Vec::new();
        let mut texture = |label: &str, w: usize, h: usize| -> Result<wgpu::TextureView> {
            let t = plane_texture(gpu, label, w, h)?;
            let view = t.create_view(&wgpu::TextureViewDescriptor::default());
            textures.push(t);
            Ok(view)
        };
        let input = if doubled { Input::Buffer(gpu.storage("sift input", (width * height * 4) as u64)?) } else { Input::Texture(plane_texture(gpu, "sift input", width, height)?) };
        // The row pass's output, which its column pass reads; the largest
        // octave's size serves every octave.
        let rows_out = texture("sift row pass", bw, bh)?;
        // Bound where a column pass reads no layer below and writes no DoG
        // (the base), or writes no layer (the top one): two, as a texture
        // may not be both read and written in a dispatch.
        let (unused_read, unused_write) = (texture("sift unused", 4, 1)?, texture("sift unused", 4, 1)?);
        let raw_total: u64 = capacity.raw.iter().map(|&c| c as u64).sum();
        let raw = gpu.storage("sift raw keypoints", raw_total * RAW_BYTES)?;
        let counts = gpu.storage("sift counts", 4 * (1 + sizes.len() as u64))?;
        let oriented = gpu.storage("sift oriented keypoints", capacity.oriented as u64 * RAW_BYTES)?;
        let grid = gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("sift orientation grids"),
            size: (12 * sizes.len() as u64).next_multiple_of(16),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::INDIRECT,
            mapped_at_creation: false,
        });
        let tasks = gpu.storage("sift descriptor tasks", capacity.oriented as u64 * std::mem::size_of::<Task>() as u64)?;
        let descriptors = gpu.storage("sift descriptors", capacity.oriented as u64 * DESCRIPTOR_LEN as u64)?;
        let describe_readback = gpu.readback_buffer(descriptors.size().next_multiple_of(16));
        let readback = gpu.readback_buffer(4 * (1 + sizes.len() as u64) + (self.prefetch as u64).min(capacity.oriented as u64) * RAW_BYTES + 16);

        let mut detect = Vec::new();
        // Invocations over a row's texels, rows over y.
        let texel_grid = |w: usize, h: usize| [(texels(w) as u32).div_ceil(IMAGE_WORKGROUP), h as u32, 1];
        let column_blocks = |w: usize, h: usize| line_grid(texels(w) as u32 * (h as u32).div_ceil(BLUR_BLOCK));
        let plane_uniform = |params: PlaneParams| gpu.uniform("sift plane", &params);
        let plain = |w: usize, h: usize| PlaneParams { width: w as u32, height: h as u32, column_writes: 0, interior_first: 0, interior_end: 0, _pad: [0; 3] };
        // Row pass then column pass from `from`: the layer (`to`) and the
        // DoG against the layer below (`dog`: that layer and the DoG's
        // plane), each where given.
        let blur = |detect: &mut Vec<(&'static str, Launch)>, from: &wgpu::TextureView, w: usize, h: usize, kernel: &Blur, to: Option<&wgpu::TextureView>, dog: Option<(&wgpu::TextureView, &wgpu::TextureView)>| {
            let (first, end) = RowWindow::of(kernel.taps.len()).interior_blocks(w);
            let blocks = (w as u32).div_ceil(BLUR_BLOCK);
            let rows = plane_uniform(PlaneParams { interior_first: first, interior_end: end, ..plain(w, h) });
            let row_bindings = || vec![(0, wgpu::BindingResource::TextureView(from)), (1, wgpu::BindingResource::TextureView(&rows_out)), (2, rows.as_entire_binding())];
            detect.push((
                "blur rows",
                Launch::Direct(Dispatch { bind_group: bind_resources(gpu, &kernel.rows, row_bindings()), pipeline: kernel.rows.clone(), workgroups: line_grid((end - first) * h as u32) }),
            ));
            detect.push((
                "blur row ends",
                Launch::Direct(Dispatch {
                    bind_group: bind_resources(gpu, &kernel.row_ends, row_bindings()),
                    pipeline: kernel.row_ends.clone(),
                    workgroups: line_grid((first + blocks - end) * h as u32),
                }),
            ));
            let writes = to.map_or(0, |_| COLUMN_WRITES_LAYER) | dog.map_or(0, |_| COLUMN_WRITES_DOG);
            let columns = plane_uniform(PlaneParams { column_writes: writes, ..plain(w, h) });
            let (previous, dog) = dog.unwrap_or((&unused_read, &unused_write));
            let bindings = vec![
                (0, wgpu::BindingResource::TextureView(&rows_out)),
                (1, wgpu::BindingResource::TextureView(to.unwrap_or(&unused_write))),
                (2, columns.as_entire_binding()),
                (4, wgpu::BindingResource::TextureView(previous)),
                (5, wgpu::BindingResource::TextureView(dog)),
            ];
            detect.push((
                "blur columns, DoG",
                Launch::Direct(Dispatch { bind_group: bind_resources(gpu, &kernel.columns, bindings), pipeline: kernel.columns.clone(), workgroups: column_blocks(w, h) }),
            ));
        };

        let mut octaves: Vec<OctavePlan> = Vec::with_capacity(sizes.len());
        let mut array_textures = Vec::new();
        // One view of each layer of an array texture.
        let layer_views = |t: &wgpu::Texture| -> Vec<wgpu::TextureView> {
            (0..t.depth_or_array_layers())
                .map(|i| t.create_view(&wgpu::TextureViewDescriptor { dimension: Some(wgpu::TextureViewDimension::D2), base_array_layer: i, array_layer_count: Some(1), ..Default::default() }))
                .collect()
        };
        let mut raw_first = 0u32;
        for (o, &(w, h)) in sizes.iter().enumerate() {
            // Layers 0..=OCTAVE_LAYERS + 1 (the top one, OCTAVE_LAYERS + 2,
            // is only a DoG) and the DoGs, each an array texture: the
            // orientations and the extrema read a keypoint's layer by index.
            let gauss_layers = planes_texture(gpu, "sift gaussian layers", w, h, layers - 1)?;
            let gauss = layer_views(&gauss_layers);
            let keypoint_layers = gauss_layers.create_view(&wgpu::TextureViewDescriptor {
                dimension: Some(wgpu::TextureViewDimension::D2Array),
                base_array_layer: 1,
                array_layer_count: Some(OCTAVE_LAYERS as u32),
                ..Default::default()
            });
            // Their gradients, which the orientations and descriptors read.
            let gradient_layers = gradients_texture(gpu, w, h, OCTAVE_LAYERS)?;
            let gradients = layer_views(&gradient_layers);
            let keypoint_gradients = gradient_layers.create_view(&wgpu::TextureViewDescriptor { dimension: Some(wgpu::TextureViewDimension::D2Array), ..Default::default() });
            let dogs = planes_texture(gpu, "sift dog layers", w, h, layers - 1)?;
            let dog = layer_views(&dogs);
            let dog_layers = dogs.create_view(&wgpu::TextureViewDescriptor { dimension: Some(wgpu::TextureViewDimension::D2Array), ..Default::default() });
            // The octave's base.
            if o == 0 {
                let from = match &input {
                    Input::Buffer(grey) => {
                        let up = texture("sift upsampled", w, h)?;
                        let params = plane_uniform(plain(w, h));
                        let bindings = vec![(0, grey.as_entire_binding()), (1, wgpu::BindingResource::TextureView(&up)), (2, params.as_entire_binding())];
                        detect.push(("upsample", Launch::Direct(Dispatch { bind_group: bind_resources(gpu, &k.upsample, bindings), pipeline: k.upsample.clone(), workgroups: texel_grid(w, h) })));
                        up
                    }
                    Input::Texture(t) => t.create_view(&wgpu::TextureViewDescriptor::default()),
                };
                blur(&mut detect, &from, w, h, blurs[0], Some(&gauss[0]), None);
            } else {
                let below = &octaves[o - 1];
                let params = plane_uniform(plain(w, h));
                let bindings = vec![(3, wgpu::BindingResource::TextureView(&below.gauss[OCTAVE_LAYERS])), (1, wgpu::BindingResource::TextureView(&gauss[0])), (2, params.as_entire_binding())];
                detect.push(("halve", Launch::Direct(Dispatch { bind_group: bind_resources(gpu, &k.halve, bindings), pipeline: k.halve.clone(), workgroups: texel_grid(w, h) })));
            }
            for i in 1..layers {
                // The top layer is never read: its blur writes the DoG alone.
                blur(&mut detect, &gauss[i - 1], w, h, blurs[i], gauss.get(i), Some((&gauss[i - 1], &dog[i - 1])));
            }
            let octave = gpu.uniform(
                "sift octave",
                &OctaveParams {
                    width: w as u32,
                    height: h as u32,
                    index: o as u32,
                    raw_first,
                    raw_capacity: capacity.raw[o],
                    oriented_capacity: capacity.oriented,
                    threshold: (0.5 * self.options.contrast_threshold / OCTAVE_LAYERS as f64 * 255.0).floor() as f32,
                    contrast: self.options.contrast_threshold as f32,
                    edge: EDGE_THRESHOLD as f32,
                    sigma: SIGMA as f32,
                    _pad: [0; 2],
                },
            );
            let plane = plane_uniform(plain(w, h));
            let bindings = vec![(0, wgpu::BindingResource::TextureView(&keypoint_layers)), (1, wgpu::BindingResource::TextureView(&keypoint_gradients)), (2, plane.as_entire_binding())];
            detect.push((
                "gradients",
                Launch::Direct(Dispatch {
                    bind_group: bind_resources(gpu, &k.gradients, bindings),
                    pipeline: k.gradients.clone(),
                    workgroups: line_grid(texels(w) as u32 * (h as u32).div_ceil(GRADIENT_ROWS) * OCTAVE_LAYERS as u32),
                }),
            ));
            let extrema = vec![(0, wgpu::BindingResource::TextureView(&dog_layers)), (5, raw.as_entire_binding()), (6, counts.as_entire_binding()), (7, octave.as_entire_binding())];
            let extrema_grid = line_grid(texels(w) as u32 * (h as u32).div_ceil(EXTREMA_ROWS));
            detect.push(("extrema", Launch::Direct(Dispatch { bind_group: bind_resources(gpu, &k.extrema, extrema), pipeline: k.extrema.clone(), workgroups: extrema_grid })));
            detect.push((
                "orientation grid",
                Launch::Direct(Dispatch {
                    bind_group: bind_numbered(gpu, &k.orientation_grid, &[(4, &counts), (6, &octave), (7, &grid)]),
                    pipeline: k.orientation_grid.clone(),
                    workgroups: [1, 1, 1],
                }),
            ));
            detect.push((
                "orientation",
                Launch::Indirect {
                    bind_group: bind_resources(
                        gpu,
                        &k.orientation,
                        vec![
                            (0, wgpu::BindingResource::TextureView(&keypoint_gradients)),
                            (3, raw.as_entire_binding()),
                            (4, counts.as_entire_binding()),
                            (5, oriented.as_entire_binding()),
                            (6, octave.as_entire_binding()),
                        ],
                    ),
                    pipeline: k.orientation.clone(),
                    grid: grid.clone(),
                    offset: 12 * o as u64,
                },
            ));
            let describe = (1..=OCTAVE_LAYERS)
                .map(|layer| {
                    let params = gpu.device.create_buffer(&wgpu::BufferDescriptor {
                        label: Some("sift describe"),
                        size: std::mem::size_of::<DescribeParams>() as u64,
                        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                        mapped_at_creation: false,
                    });
                    let bind = bind_resources(gpu, &k.describe, vec![(0, wgpu::BindingResource::TextureView(&gradients[layer - 1])), (1, tasks.as_entire_binding()), (2, descriptors.as_entire_binding()), (3, params.as_entire_binding())]);
                    DescribeLayer { params, bind }
                })
                .collect();
            raw_first += capacity.raw[o];
            array_textures.extend([gauss_layers, gradient_layers, dogs]);
            octaves.push(OctavePlan { width: w as u32, height: h as u32, gauss, describe });
        }
        textures.extend(array_textures);
        Ok(Plan { width, height, doubled, capacity, input, octaves, counts, oriented, readback, tasks, descriptors, describe_readback, detect, _held: vec![raw], _textures: textures })
    }

    /// Runs the scale space, the extrema and the orientations; returns the
    /// counts and the oriented keypoints (those that fit).
    async fn run_detect(&self, plan: &Plan) -> Result<(Vec<u32>, Vec<OrientedKeypoint>)> {
        let mut encoder = self.gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("sift detect") });
        encoder.clear_buffer(&plan.counts, 0, None);
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("sift detect"), timestamp_writes: None });
            for (_, launch) in &plan.detect {
                launch.record(&mut pass);
            }
        }
        self.read_detected(plan, encoder).await
    }

    /// Appends the copies of the counts and the first oriented keypoints
    /// to `encoder` (the detection's, or an empty one after it ran),
    /// submits it, and returns them with the rest of the oriented ones.
    async fn read_detected(&self, plan: &Plan, mut encoder: wgpu::CommandEncoder) -> Result<(Vec<u32>, Vec<OrientedKeypoint>)> {
        let gpu = &*self.gpu;
        let count_bytes = 4 * (1 + plan.octaves.len() as u64);
        let prefetch = self.prefetch.min(plan.capacity.oriented as usize);
        encoder.copy_buffer_to_buffer(&plan.counts, 0, &plan.readback, 0, count_bytes.next_multiple_of(16).min(plan.counts.size()));
        let count_words = count_bytes.next_multiple_of(16);
        encoder.copy_buffer_to_buffer(&plan.oriented, 0, &plan.readback, count_words, prefetch as u64 * RAW_BYTES);
        gpu.queue.submit([encoder.finish()]);
        let words = gpu.read_f32_async(&plan.readback, (count_words as usize + prefetch * RAW_BYTES as usize) / 4).await?;
        let counts: Vec<u32> = words[..1 + plan.octaves.len()].iter().map(|v| v.to_bits()).collect();
        let total = (counts[0] as usize).min(plan.capacity.oriented as usize);
        let mut oriented: Vec<OrientedKeypoint> = bytemuck::cast_slice(&words[count_words as usize / 4..])[..total.min(prefetch)].to_vec();
        if total > prefetch {
            let rest = gpu.download_async(&plan.oriented, total * RAW_BYTES as usize / 4).await?;
            oriented.extend_from_slice(&bytemuck::cast_slice::<f32, OrientedKeypoint>(&rest)[prefetch..total]);
        }
        Ok((counts, oriented))
    }

    /// Descriptors of `oriented[order[i]]` as row i, RootSIFT u8.
    async fn describe(&self, oriented: &[OrientedKeypoint], order: &[usize]) -> Result<Vec<u8>> {
        if order.is_empty() {
            return Ok(Vec::new());
        }
        let plan = self.plan.as_ref().expect("detect made a plan");
        let gpu = &*self.gpu;
        let bytes = (order.len() * DESCRIPTOR_LEN) as u64;
        let mut encoder = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("sift describe") });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("sift describe"), timestamp_writes: None });
            for launch in self.describe_launches(plan, oriented, order)? {
                launch.record(&mut pass);
            }
        }
        encoder.copy_buffer_to_buffer(&plan.descriptors, 0, &plan.describe_readback, 0, bytes.next_multiple_of(16).min(plan.descriptors.size()));
        gpu.queue.submit([encoder.finish()]);
        let words = gpu.read_f32_async(&plan.describe_readback, order.len() * DESCRIPTOR_WORDS).await?;
        Ok(words.iter().flat_map(|w| w.to_bits().to_le_bytes()).collect())
    }

    /// Writes the descriptor tasks of `oriented[order[i]]` (row i) and
    /// returns the launches that describe them, one per octave and
    /// Gaussian layer with any. A kept keypoint of no octave and layer the
    /// plan describes (the kernels write none) is an error: its row would
    /// keep another image's descriptor.
    fn describe_launches(&self, plan: &Plan, oriented: &[OrientedKeypoint], order: &[usize]) -> Result<Vec<Launch>> {
        let gpu = &*self.gpu;
        // Tasks grouped by octave and layer (one dispatch each): octave o's
        // layer l is range o * OCTAVE_LAYERS + l - 1.
        let mut tasks = Vec::with_capacity(order.len());
        let mut ranges = vec![(0u32, 0u32); plan.octaves.len() * OCTAVE_LAYERS];
        for (slot, range) in ranges.iter_mut().enumerate() {
            let (o, layer) = (slot / OCTAVE_LAYERS, (slot % OCTAVE_LAYERS + 1) as u32);
            range.0 = tasks.len() as u32;
            for (row, &i) in order.iter().enumerate() {
                let k = &oriented[i];
                if k.octave_index as usize != o || k.layer != layer {
                    continue;
                }
                // The descriptor turns the other way (OpenCV's 360 - angle).
                let mut angle = 360.0 - k.angle;
                if (angle - 360.0).abs() < f32::EPSILON {
                    angle = 0.0;
                }
                tasks.push(Task { x: k.x, y: k.y, scale: k.size * 0.5, angle, out: row as u32, _pad: [0; 3] });
            }
            // By size within the layer: a SIMD group of invocations
            // (8 on llvmpipe) walks the largest window among its
            // keypoints, so neighbours of one size waste no iterations.
            // Each task carries its output row: the result is the same.
            tasks[range.0 as usize..].sort_by(|a, b| b.scale.total_cmp(&a.scale));
            range.1 = tasks.len() as u32 - range.0;
        }
        if tasks.len() != order.len() {
            return Err(Error::Gpu(format!(
                "SIFT: {} of {} kept keypoints are in no octave and Gaussian layer 1..={OCTAVE_LAYERS} of the plan: the device returned what the kernels cannot write",
                order.len() - tasks.len(),
                order.len()
            )));
        }
        gpu.queue.write_buffer(&plan.tasks, 0, bytemuck::cast_slice(&tasks));
        let layers = plan.octaves.iter().flat_map(|octave| octave.describe.iter().map(move |layer| (octave, layer)));
        let mut launches = Vec::new();
        for ((octave, layer), &(first, count)) in layers.zip(&ranges) {
            let params = DescribeParams { width: octave.width, height: octave.height, first, count };
            gpu.queue.write_buffer(&layer.params, 0, bytemuck::bytes_of(&params));
            if count > 0 {
                launches.push(Launch::Direct(Dispatch { pipeline: self.kernels.describe.clone(), bind_group: layer.bind.clone(), workgroups: [count.div_ceil(KEYPOINT_WORKGROUP), 1, 1] }));
            }
        }
        Ok(launches)
    }

    /// Where an image's SIFT spends its device time, kernel by kernel
    /// ([`crate::gpu::profile`]): the detection's launches and the
    /// descriptors of the keypoints [`GpuSift::detect`] keeps, each timed
    /// apart; the host's step between them (sorting, keeping the strongest)
    /// is not in it. Native builds, on devices with timestamp queries.
    pub fn profile(&mut self, pixels: &[f32], width: usize, height: usize) -> Result<Vec<KernelTime>> {
        // A plain run first: the plan, sized for this image's keypoints,
        // and the order of the kept ones.
        self.detect(pixels, width, height)?;
        let Some(plan) = self.plan.as_ref().filter(|p| p.width == width && p.height == height) else {
            return Ok(Vec::new());
        };
        plan.input.upload(&self.gpu, pixels, width);
        let detect: Vec<(&'static str, &Launch)> = plan.detect.iter().map(|(name, launch)| (*name, launch)).collect();
        let mut times = profile(&self.gpu, &detect, |encoder| encoder.clear_buffer(&plan.counts, 0, None))?;
        // The timed run's keypoints, read back (not detected again).
        let encoder = self.gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("sift profile readback") });
        let (_, oriented) = crate::gpu::block_on(self.read_detected(plan, encoder))?;
        let (_, order) = self.kept(&oriented);
        let describe = self.describe_launches(plan, &oriented, &order)?;
        let named: Vec<(&'static str, &Launch)> = describe.iter().map(|launch| ("descriptors", launch)).collect();
        times.extend(profile(&self.gpu, &named, |_| {})?);
        Ok(times)
    }
}

/// The capacity to run again with when a list overflowed.
/// Detection runs per image at most: the first, one with the extrema
/// lists grown to its counts, one with the oriented list grown to the
/// second's (more would only follow counts that never settle).
const MAX_RUNS: usize = 3;

/// Whether every octave's extremum count fits its pixels (three DoG
/// layers, one extremum per pixel at most).
fn plausible(counts: &[u32], sizes: &[(usize, usize)]) -> bool {
    sizes.iter().enumerate().all(|(o, &(w, h))| counts.get(1 + o).is_some_and(|&c| c as usize <= 3 * w * h))
}

fn grown(plan: &Plan, counts: &[u32]) -> Option<Capacity> {
    let mut capacity = plan.capacity.clone();
    for (o, room) in capacity.raw.iter_mut().enumerate() {
        if counts[1 + o] > *room {
            *room = counts[1 + o] + counts[1 + o] / 4;
        }
    }
    if counts[0] > capacity.oriented {
        capacity.oriented = counts[0] + counts[0] / 4;
    }
    (capacity != plan.capacity).then_some(capacity)
}

/// An oriented keypoint in the input image's pixels, with OpenCV's octave
/// field (for an upsampled base: octave -1 in the low byte).
fn image_keypoint(k: &OrientedKeypoint, doubled: bool) -> Keypoint {
    let scale = if doubled { 0.5 } else { 1.0 };
    let to_base = (1u32 << k.octave_index) as f32;
    let octave = if doubled { (k.octave & !255) | ((k.octave - 1) & 255) } else { k.octave };
    Keypoint { x: k.x * to_base * scale, y: k.y * to_base * scale, size: k.size * to_base * scale, angle: k.angle, response: k.response, octave }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn octaves_follow_opencv() {
        // 640x480: round(log2(480) - 2) = 7 octaves asked, and the pyramid
        // stops at 20x15, under 16 pixels a side.
        assert_eq!(octave_sizes(640, 480, false), [(640, 480), (320, 240), (160, 120), (80, 60), (40, 30)]);
        // 320x240 upsampled: round(log2(480) - 2) + 1 = 8 asked.
        assert_eq!(octave_sizes(640, 480, true).len(), 5);
        assert_eq!(octave_sizes(15, 300, false), []);
    }

    /// The row pass's split (sift_blur.wgsl): every block of every row is
    /// taken by exactly one entry point, the border's invocations map to
    /// the blocks outside the inside run as the kernel maps them, and an
    /// inside block reads only texels of the row and pixels inside it.
    #[test]
    fn row_blocks_split_into_inside_and_ends() {
        let block = BLUR_BLOCK as i64;
        for sigma in blur_sigmas(false).into_iter().chain(blur_sigmas(true)) {
            let window = RowWindow::of(gaussian_size(sigma));
            let (radius, align) = (window.radius as i64, window.align as i64);
            for width in 1..=700usize {
                let (first, end) = window.interior_blocks(width);
                let blocks = (width as u32).div_ceil(BLUR_BLOCK);
                let mut taken = vec![0; blocks as usize];
                for b in first..end {
                    taken[b as usize] += 1;
                    let x0 = b as i64 * block;
                    let first_texel = 4 * b as i64 - (radius + align) / 4;
                    let last_texel = first_texel + window.texels as i64 - 1;
                    assert!(first_texel >= 0 && last_texel < texels(width) as i64, "{width} px, {} taps: block {b} reads texels {first_texel}..={last_texel}", 2 * radius + 1);
                    assert!(x0 - radius >= 0 && x0 + block - 1 + radius < width as i64, "{width} px: block {b}'s window leaves the row");
                }
                for slot in 0..first + blocks - end {
                    let b = if slot >= first { end + slot - first } else { slot };
                    taken[b as usize] += 1;
                }
                assert!(taken.iter().all(|&n| n == 1), "{width} px, {} taps: blocks taken {taken:?}", 2 * radius + 1);
                // Blocks a whole window from both ends are inside.
                if width >= 64 {
                    assert!(first <= 1 && end as i64 >= (width as i64 - block - radius) / block, "{width} px: inside {first}..{end}");
                }
            }
        }
    }

    #[test]
    fn gaussian_taps_are_opencvs() {
        // getGaussianKernel(13, 1.52, CV_32F)'s size and symmetry, unit sum.
        let sigma = (1.6f64 * 1.6 - 0.25).sqrt();
        let taps = gaussian_taps(sigma);
        assert_eq!(taps.len(), 13);
        assert!((taps.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(taps.iter().zip(taps.iter().rev()).all(|(a, b)| a == b));
        assert_eq!(blur_sigmas(false).len(), 6);
        assert_eq!(gaussian_size(blur_sigmas(false)[5]), 27);
    }

    fn photo() -> (Vec<f32>, usize, usize) {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/sift/coffee.gray.png");
        let image = image::open(path).unwrap().to_luma8();
        (image.as_raw().iter().map(|&v| v as f32).collect(), image.width() as usize, image.height() as usize)
    }

    /// Lists far too small for the photo's keypoints (4 raw a octave, 4
    /// oriented): the extractor grows them, runs again, and gives exactly
    /// what roomy lists give; with a first readback of 100 keypoints, the
    /// rest come in a second one. Every keypoint kept (no cap).
    #[test]
    fn overflowing_lists_grow_and_give_the_same_keypoints() {
        let gpu = Arc::new(Gpu::new(None).expect("a Vulkan adapter"));
        let options = FeatureOptions { max_keypoints: 0, ..FeatureOptions::default() };
        let (pixels, w, h) = photo();
        let roomy = GpuSift::new(gpu.clone(), options).detect(&pixels, w, h).unwrap();
        assert!(roomy.keypoints.len() > 1000, "{} keypoints", roomy.keypoints.len());
        let mut cramped = GpuSift::new(gpu, options);
        cramped.prefetch = 100;
        let sizes = octave_sizes(2 * w, 2 * h, true);
        let tiny = Capacity { raw: vec![4; sizes.len()], oriented: 4 };
        cramped.plan = Some(cramped.build_plan(w, h, true, &sizes, tiny.clone()).unwrap());
        let again = cramped.detect(&pixels, w, h).unwrap();
        assert!(cramped.plan.as_ref().unwrap().capacity.oriented > tiny.oriented);
        assert_eq!(again, roomy);
    }
}
