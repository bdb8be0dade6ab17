//! The descriptor network: a BasicBlock ResNet up to global average pooling,
//! every layer a WGSL kernel. Per input shape the engine builds a plan once
//! (buffers, bind groups, dispatch list); a forward is then one upload, one
//! compute pass, one submission and one readback.

use super::weights::{BackboneWeights, BlockWeights};
use crate::error::{Error, Result};
use crate::gpu::conv::{ConvGeometry, ConvHost, ConvKernel, ConvLayer, Epilogue};
use crate::gpu::pool::{MaxPoolGeometry, PoolKernels};
use crate::gpu::winograd::{self, WinogradKernels, WinogradLayer};
use crate::gpu::ConvVariant;
use crate::gpu::{nchw_to_nhwc4, submit, ActivationShape, Dispatch, Gpu};
use std::collections::HashMap;
use std::sync::Arc;

const STEM_POOL: MaxPoolGeometry = MaxPoolGeometry { kernel: 3, stride: 2, pad: 1 };
/// Plans kept for distinct input shapes before the cache is cleared.
const MAX_PLANS: usize = 8;
/// Activation buffers a BasicBlock needs alive at once: input, hidden,
/// shortcut, output.
const ACTIVATION_SLOTS: usize = 4;

/// Environment variable: `0` turns the Winograd path off (for comparisons).
pub const WINOGRAD_ENV: &str = "PAIRLOC_WINOGRAD";
/// Environment variable: `0` runs the stem as the 7x7 stride-2 convolution
/// it is instead of its space-to-depth form (`super::stem`; comparisons).
pub const STEM_S2D_ENV: &str = "PAIRLOC_STEM_S2D";

/// A convolution as the adapter runs it: a Winograd-eligible layer keeps
/// its direct form too, which runs where the input is small enough that
/// Winograd does not pay ([`winograd::pays`]: each plan chooses).
enum Layer {
    Direct(ConvLayer),
    Winograd { winograd: WinogradLayer, direct: ConvLayer },
}

impl Layer {
    fn geometry(&self) -> ConvGeometry {
        match self {
            Layer::Direct(l) => l.geometry,
            Layer::Winograd { winograd, .. } => winograd.geometry,
        }
    }
}

struct BlockLayers {
    conv1: Layer,
    conv2: Layer,
    downsample: Option<Layer>,
}

/// Buffers and recorded dispatches for one input shape.
struct Plan {
    input: wgpu::Buffer,
    input_shape: ActivationShape,
    readback: wgpu::Buffer,
    descriptors: wgpu::Buffer,
    descriptor_floats: usize,
    dispatches: Vec<Dispatch>,
    /// Keeps the activation buffers alive as long as the bind groups.
    _activations: Vec<wgpu::Buffer>,
}

/// A forward recorded by [`Engine::record_forward`].
pub struct RecordedForward<'a> {
    pub dispatches: &'a [Dispatch],
    /// The batch's descriptors: one row of `row_floats` floats per image
    /// (the descriptor, then zeros up to whole vec4s).
    pub descriptors: &'a wgpu::Buffer,
    pub row_floats: usize,
}

/// ResNet descriptor engine on one GPU device.
pub struct Engine {
    gpu: Arc<Gpu>,
    conv: ConvKernel,
    pool: PoolKernels,
    winograd: WinogradKernels,
    stem: Layer,
    /// The stem runs on the input's space-to-depth (`super::stem`).
    stem_s2d: bool,
    /// The network's stem, as the weights define it (its multiply-adds are
    /// the ones reported, whichever form runs).
    stem_geometry: ConvGeometry,
    stages: Vec<Vec<BlockLayers>>,
    descriptor_len: usize,
    plans: HashMap<(usize, usize, usize), Plan>,
}

impl Engine {
    /// Uploads the (folded) weights and builds the pipelines.
    pub fn new(gpu: Arc<Gpu>, weights: &BackboneWeights) -> Result<Self> {
        // Winograd's GEMMs use the subgroup kernel's grouped mode.
        let use_winograd =
            gpu.conv_variant == ConvVariant::Subgroup && std::env::var(WINOGRAD_ENV).map_or(true, |v| v != "0");
        let upload = |name: &str, host: &ConvHost| -> Result<Layer> {
            if use_winograd && winograd::eligible(&host.geometry) {
                Ok(Layer::Winograd { winograd: WinogradLayer::upload(&gpu, name, host)?, direct: ConvLayer::upload(&gpu, name, host)? })
            } else {
                Ok(Layer::Direct(ConvLayer::upload(&gpu, name, host)?))
            }
        };
        let stem_s2d = super::stem::eligible(&weights.stem.geometry) && std::env::var(STEM_S2D_ENV).map_or(true, |v| v != "0");
        let s2d_weights = stem_s2d.then(|| super::stem::weights(&weights.stem));
        let stem = upload("conv1", s2d_weights.as_ref().unwrap_or(&weights.stem))?;
        let upload_block = |s: usize, b: usize, w: &BlockWeights| -> Result<BlockLayers> {
            let p = format!("layer{}.{b}", s + 1);
            Ok(BlockLayers {
                conv1: upload(&format!("{p}.conv1"), &w.conv1)?,
                conv2: upload(&format!("{p}.conv2"), &w.conv2)?,
                downsample: w.downsample.as_ref().map(|d| upload(&format!("{p}.downsample"), d)).transpose()?,
            })
        };
        // Blocks are laid out (Winograd filter transforms) and uploaded in
        // parallel: start-up is paid by every command-line run.
        let jobs = weights.stages.iter().enumerate().flat_map(|(s, blocks)| blocks.iter().enumerate().map(move |(b, w)| (s, b, w)));
        let mut uploaded = crate::par::map(jobs, |(s, b, w)| upload_block(s, b, w)).into_iter();
        let stages = weights
            .stages
            .iter()
            .map(|blocks| uploaded.by_ref().take(blocks.len()).collect::<Result<Vec<_>>>())
            .collect::<Result<Vec<_>>>()?;
        Ok(Engine {
            conv: ConvKernel::new(&gpu),
            winograd: WinogradKernels::new(&gpu),
            pool: PoolKernels::new(&gpu),
            stem,
            stem_s2d,
            stem_geometry: weights.stem.geometry,
            stages,
            descriptor_len: weights.descriptor_len(),
            plans: HashMap::new(),
            gpu,
        })
    }

    pub fn gpu(&self) -> &Arc<Gpu> {
        &self.gpu
    }

    /// Length of one descriptor (512 for resnet18/34).
    pub fn descriptor_len(&self) -> usize {
        self.descriptor_len
    }

    /// Multiply-adds of one forward of one `h` x `w` image (convolutions).
    pub fn macs_per_image(&self, h: usize, w: usize) -> Result<u64> {
        let mut total = 0u64;
        self.walk_shapes(ActivationShape { n: 1, h, w, c: 3 }, |layer, _, out| {
            let g = if std::ptr::eq(layer, &self.stem) { self.stem_geometry } else { layer.geometry() };
            total += g.macs_per_pixel() * (out.h * out.w) as u64;
        })?;
        Ok(total)
    }

    /// The largest batch whose activations fit one storage binding.
    pub fn max_batch(&self, h: usize, w: usize) -> Result<usize> {
        let mut largest = 0u64;
        // The forms do not depend on the batch, so one image's scratch scales with it.
        self.walk_shapes(ActivationShape { n: 1, h, w, c: 3 }, |layer, input, out| {
            let (v, m) = self.scratch_bytes(layer, input);
            largest = largest.max(out.bytes()).max(v).max(m)
        })?;
        let limit = self.gpu.limits.max_storage_buffer_binding_size.min(self.gpu.limits.max_buffer_size);
        Ok(((limit / largest.max(1)) as usize).max(1))
    }

    /// Descriptors of a batch of images given as NCHW floats (`n` x 3 x `h`
    /// x `w`, already normalised); returns `n` x [`Self::descriptor_len`]
    /// floats, row by row. Blocking: native builds (in a browser,
    /// [`Engine::embed_nchw_async`]).
    pub fn embed_nchw(&mut self, input: &[f32], n: usize, h: usize, w: usize) -> Result<Vec<f32>> {
        crate::gpu::block_on(self.embed_nchw_async(input, n, h, w))
    }

    /// [`Engine::embed_nchw`], awaiting each readback.
    pub async fn embed_nchw_async(&mut self, input: &[f32], n: usize, h: usize, w: usize) -> Result<Vec<f32>> {
        let per_image = 3 * h * w;
        if input.len() != n * per_image {
            return Err(Error::Invalid(format!("input holds {} floats, expected {n} x 3 x {h} x {w}", input.len())));
        }
        let chunk = self.max_batch(h, w)?;
        let mut out = Vec::with_capacity(n * self.descriptor_len);
        for images in input.chunks(chunk * per_image) {
            out.extend(self.forward(images, images.len() / per_image, h, w).await?);
        }
        Ok(out)
    }

    async fn forward(&mut self, input: &[f32], n: usize, h: usize, w: usize) -> Result<Vec<f32>> {
        let (gpu, d) = (self.gpu.clone(), self.descriptor_len);
        let plan = self.upload(input, n, h, w)?;
        let bytes = (plan.descriptor_floats * 4) as u64;
        submit(&gpu, &plan.dispatches, |enc| enc.copy_buffer_to_buffer(&plan.descriptors, 0, &plan.readback, 0, bytes));
        let padded = gpu.read_f32_async(&plan.readback, plan.descriptor_floats).await?;
        Ok(padded.chunks(plan.descriptor_floats / n).flat_map(|row| row[..d].iter().copied()).collect())
    }

    /// Uploads a batch of `n` NCHW images (at most [`Engine::max_batch`])
    /// and records its forward for the caller's own submission, which may
    /// go on with the descriptors on the device (the GPU-resident query
    /// path: normalisation, retrieval and the head after it).
    pub fn record_forward(&mut self, input: &[f32], n: usize, h: usize, w: usize) -> Result<RecordedForward<'_>> {
        if input.len() != n * 3 * h * w || n == 0 {
            return Err(Error::Invalid(format!("input holds {} floats, expected {n} x 3 x {h} x {w}", input.len())));
        }
        let most = self.max_batch(h, w)?;
        if n > most {
            return Err(Error::Invalid(format!("a batch of {n} {h}x{w} images is more than one forward holds ({most})")));
        }
        let plan = self.upload(input, n, h, w)?;
        Ok(RecordedForward { dispatches: &plan.dispatches, descriptors: &plan.descriptors, row_floats: plan.descriptor_floats / n })
    }

    /// The plan for this shape (built on first use), its input uploaded.
    fn upload(&mut self, input: &[f32], n: usize, h: usize, w: usize) -> Result<&Plan> {
        if !self.plans.contains_key(&(n, h, w)) {
            if self.plans.len() >= MAX_PLANS {
                self.plans.clear();
            }
            let plan = self.build_plan(n, h, w)?;
            self.plans.insert((n, h, w), plan);
        }
        let plan = &self.plans[&(n, h, w)];
        let nhwc = if self.stem_s2d { super::stem::input(input, n, h, w) } else { nchw_to_nhwc4(input, plan.input_shape) };
        self.gpu.queue.write_buffer(&plan.input, 0, bytemuck::cast_slice(&nhwc));
        Ok(plan)
    }

    /// Calls `visit` with each convolution, its input and its output shape,
    /// in order.
    fn walk_shapes(&self, input: ActivationShape, mut visit: impl FnMut(&Layer, ActivationShape, ActivationShape)) -> Result<()> {
        let step = |layer: &Layer, s: ActivationShape| -> Result<ActivationShape> {
            let g = layer.geometry();
            let (h, w) = g.output_size(s.h, s.w)?;
            Ok(ActivationShape { h, w, c: g.out_channels, ..s })
        };
        let stem_input = self.stem_input_shape(input);
        let mut s = step(&self.stem, stem_input)?;
        visit(&self.stem, stem_input, s);
        let (h, w) = STEM_POOL.output_size(s.h, s.w)?;
        s = ActivationShape { h, w, ..s };
        for block in self.stages.iter().flatten() {
            let hidden = step(&block.conv1, s)?;
            visit(&block.conv1, s, hidden);
            if let Some(d) = &block.downsample {
                visit(d, s, step(d, s)?);
            }
            let out = step(&block.conv2, hidden)?;
            visit(&block.conv2, hidden, out);
            s = out;
        }
        Ok(())
    }

    /// What the stem reads for images of `image`'s shape: the images, or
    /// their space-to-depth.
    fn stem_input_shape(&self, image: ActivationShape) -> ActivationShape {
        if self.stem_s2d {
            super::stem::input_shape(image.n, image.h, image.w)
        } else {
            image
        }
    }

    /// The form of `layer` that runs on `input`, chosen on one image's
    /// shape whatever the batch: the two forms round differently, and a
    /// batch must give each image the descriptor it gets alone, bit for bit
    /// (`localize` over a folder, frame by frame from Python, and a resumed
    /// run all write the same records).
    fn form<'a>(&self, layer: &'a Layer, input: ActivationShape) -> Form<'a> {
        match layer {
            Layer::Direct(l) => Form::Direct(l),
            Layer::Winograd { winograd: w, .. } if winograd::pays(&self.conv, ActivationShape { n: 1, ..input }) => Form::Winograd(w),
            Layer::Winograd { direct, .. } => Form::Direct(direct),
        }
    }

    /// Winograd scratch (transformed input, GEMM output) `layer` needs on
    /// `input`; zero where it runs direct.
    fn scratch_bytes(&self, layer: &Layer, input: ActivationShape) -> (u64, u64) {
        match self.form(layer, input) {
            Form::Winograd(l) => l.scratch_bytes(input),
            Form::Direct(_) => (0, 0),
        }
    }

    /// Records one convolution, direct or Winograd.
    fn record(
        &self,
        layer: &Layer,
        input: (&wgpu::Buffer, ActivationShape),
        scratch: (&wgpu::Buffer, &wgpu::Buffer),
        output: &wgpu::Buffer,
        epilogue: Epilogue<'_>,
        dispatches: &mut Vec<Dispatch>,
    ) -> Result<ActivationShape> {
        match self.form(layer, input.1) {
            Form::Direct(l) => {
                let (d, shape) = self.conv.dispatch(&self.gpu, l, input, output, epilogue)?;
                dispatches.push(d);
                Ok(shape)
            }
            Form::Winograd(l) => {
                let (ds, shape) = self.winograd.dispatch(&self.gpu, &self.conv, l, input, scratch, output, epilogue)?;
                dispatches.extend(ds);
                Ok(shape)
            }
        }
    }

    fn build_plan(&self, n: usize, h: usize, w: usize) -> Result<Plan> {
        let gpu = &self.gpu;
        let input_shape = ActivationShape { n, h, w, c: 3 };
        let (mut largest, mut scratch_v, mut scratch_m) = (0u64, 16u64, 16u64);
        self.walk_shapes(input_shape, |layer, input, out| {
            largest = largest.max(out.bytes());
            let (v, m) = self.scratch_bytes(layer, input);
            scratch_v = scratch_v.max(v);
            scratch_m = scratch_m.max(m);
        })?;
        let stem_input = self.stem_input_shape(input_shape);
        let input = gpu.storage("input", stem_input.bytes())?;
        let mut slots = (0..ACTIVATION_SLOTS).map(|_| gpu.storage("activation", largest)).collect::<Result<Vec<_>>>()?;
        let v = gpu.storage("winograd input tiles", scratch_v)?;
        let m = gpu.storage("winograd output tiles", scratch_m)?;
        let scratch = (&v, &m);
        let mut busy = [false; ACTIVATION_SLOTS];
        let alloc = |busy: &mut [bool; ACTIVATION_SLOTS]| {
            let i = busy.iter().position(|b| !b).expect("a BasicBlock needs at most 4 live activations");
            busy[i] = true;
            i
        };
        let relu = Epilogue { relu: true, residual: None };
        let mut dispatches = Vec::new();

        let x = alloc(&mut busy);
        let shape = self.record(&self.stem, (&input, stem_input), scratch, &slots[x], relu, &mut dispatches)?;
        let pooled = alloc(&mut busy);
        let (d, mut shape) = self.pool.max_pool(gpu, STEM_POOL, (&slots[x], shape), &slots[pooled])?;
        dispatches.push(d);
        busy[x] = false;
        let mut x = pooled;

        for block in self.stages.iter().flatten() {
            let hidden = alloc(&mut busy);
            let hidden_shape = self.record(&block.conv1, (&slots[x], shape), scratch, &slots[hidden], relu, &mut dispatches)?;
            let shortcut = match &block.downsample {
                Some(down) => {
                    let s = alloc(&mut busy);
                    let plain = Epilogue { relu: false, residual: None };
                    self.record(down, (&slots[x], shape), scratch, &slots[s], plain, &mut dispatches)?;
                    s
                }
                None => x,
            };
            let out = alloc(&mut busy);
            let add = Epilogue { relu: true, residual: Some(&slots[shortcut]) };
            let out_shape = self.record(&block.conv2, (&slots[hidden], hidden_shape), scratch, &slots[out], add, &mut dispatches)?;
            busy[hidden] = false;
            busy[shortcut] = false;
            busy[x] = false;
            x = out;
            shape = out_shape;
        }

        let descriptor_floats = shape.n * shape.c4() * 4;
        let descriptors = gpu.storage("descriptors", (descriptor_floats * 4) as u64)?;
        dispatches.push(self.pool.global_avg_pool(gpu, (&slots[x], shape), &descriptors)?.0);
        let readback = gpu.readback_buffer((descriptor_floats * 4) as u64);
        slots.extend([v, m]);
        Ok(Plan { input, input_shape, readback, descriptors, descriptor_floats, dispatches, _activations: slots })
    }
}

/// A layer's form chosen for one input shape.
enum Form<'a> {
    Direct(&'a ConvLayer),
    Winograd(&'a WinogradLayer),
}
