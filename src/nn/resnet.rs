//! The descriptor network: a BasicBlock ResNet up to global average pooling,
//! every layer a WGSL kernel. Per input shape the engine builds a plan once
//! (buffers, bind groups, dispatch list); a forward is then one upload, one
//! compute pass, one submission and one readback.

use super::weights::{BackboneWeights, BlockWeights};
use crate::error::{Error, Result};
use crate::gpu::conv::{ConvKernel, ConvLayer, Epilogue};
use crate::gpu::pool::{MaxPoolGeometry, PoolKernels};
use crate::gpu::{nchw_to_nhwc4, submit, ActivationShape, Dispatch, Gpu};
use std::collections::HashMap;
use std::sync::Arc;

const STEM_POOL: MaxPoolGeometry = MaxPoolGeometry { kernel: 3, stride: 2, pad: 1 };
/// Plans kept for distinct input shapes before the cache is cleared.
const MAX_PLANS: usize = 8;
/// Activation buffers a BasicBlock needs alive at once: input, hidden,
/// shortcut, output.
const ACTIVATION_SLOTS: usize = 4;

struct BlockLayers {
    conv1: ConvLayer,
    conv2: ConvLayer,
    downsample: Option<ConvLayer>,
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

/// ResNet descriptor engine on one GPU device.
pub struct Engine {
    gpu: Arc<Gpu>,
    conv: ConvKernel,
    pool: PoolKernels,
    stem: ConvLayer,
    stages: Vec<Vec<BlockLayers>>,
    descriptor_len: usize,
    plans: HashMap<(usize, usize, usize), Plan>,
}

impl Engine {
    /// Uploads the (folded) weights and builds the pipelines.
    pub fn new(gpu: Arc<Gpu>, weights: &BackboneWeights) -> Result<Self> {
        let stem = ConvLayer::upload(&gpu, "conv1", &weights.stem)?;
        let stages = weights
            .stages
            .iter()
            .enumerate()
            .map(|(s, blocks)| blocks.iter().enumerate().map(|(b, w)| upload_block(&gpu, s, b, w)).collect())
            .collect::<Result<Vec<Vec<_>>>>()?;
        Ok(Engine {
            conv: ConvKernel::new(&gpu),
            pool: PoolKernels::new(&gpu),
            stem,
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
        self.walk_shapes(ActivationShape { n: 1, h, w, c: 3 }, |layer, out| {
            total += layer.geometry.macs_per_pixel() * (out.h * out.w) as u64;
        })?;
        Ok(total)
    }

    /// The largest batch whose activations fit one storage binding.
    pub fn max_batch(&self, h: usize, w: usize) -> Result<usize> {
        let mut largest = 0u64;
        self.walk_shapes(ActivationShape { n: 1, h, w, c: 3 }, |_, out| largest = largest.max(out.bytes()))?;
        let limit = self.gpu.limits.max_storage_buffer_binding_size.min(self.gpu.limits.max_buffer_size);
        Ok(((limit / largest.max(1)) as usize).max(1))
    }

    /// Descriptors of a batch of images given as NCHW floats (`n` x 3 x `h`
    /// x `w`, already normalised); returns `n` x [`Self::descriptor_len`]
    /// floats, row by row.
    pub fn embed_nchw(&mut self, input: &[f32], n: usize, h: usize, w: usize) -> Result<Vec<f32>> {
        let per_image = 3 * h * w;
        if input.len() != n * per_image {
            return Err(Error::Invalid(format!("input holds {} floats, expected {n} x 3 x {h} x {w}", input.len())));
        }
        let chunk = self.max_batch(h, w)?;
        let mut out = Vec::with_capacity(n * self.descriptor_len);
        for images in input.chunks(chunk * per_image) {
            out.extend(self.forward(images, images.len() / per_image, h, w)?);
        }
        Ok(out)
    }

    fn forward(&mut self, input: &[f32], n: usize, h: usize, w: usize) -> Result<Vec<f32>> {
        if !self.plans.contains_key(&(n, h, w)) {
            if self.plans.len() >= MAX_PLANS {
                self.plans.clear();
            }
            let plan = self.build_plan(n, h, w)?;
            self.plans.insert((n, h, w), plan);
        }
        let plan = &self.plans[&(n, h, w)];
        let nhwc = nchw_to_nhwc4(input, plan.input_shape);
        self.gpu.queue.write_buffer(&plan.input, 0, bytemuck::cast_slice(&nhwc));
        let bytes = (plan.descriptor_floats * 4) as u64;
        submit(&self.gpu, &plan.dispatches, |enc| enc.copy_buffer_to_buffer(&plan.descriptors, 0, &plan.readback, 0, bytes));
        let padded = self.gpu.read_f32(&plan.readback, plan.descriptor_floats)?;
        let stride = plan.descriptor_floats / n;
        Ok(padded.chunks(stride).flat_map(|row| row[..self.descriptor_len].iter().copied()).collect())
    }

    /// Calls `visit` with each convolution and its output shape, in order.
    fn walk_shapes(&self, input: ActivationShape, mut visit: impl FnMut(&ConvLayer, ActivationShape)) -> Result<()> {
        let step = |layer: &ConvLayer, s: ActivationShape| -> Result<ActivationShape> {
            let (h, w) = layer.geometry.output_size(s.h, s.w)?;
            Ok(ActivationShape { h, w, c: layer.geometry.out_channels, ..s })
        };
        let mut s = step(&self.stem, input)?;
        visit(&self.stem, s);
        let (h, w) = STEM_POOL.output_size(s.h, s.w)?;
        s = ActivationShape { h, w, ..s };
        for block in self.stages.iter().flatten() {
            let hidden = step(&block.conv1, s)?;
            visit(&block.conv1, hidden);
            if let Some(d) = &block.downsample {
                visit(d, step(d, s)?);
            }
            s = step(&block.conv2, hidden)?;
            visit(&block.conv2, s);
        }
        Ok(())
    }

    fn build_plan(&self, n: usize, h: usize, w: usize) -> Result<Plan> {
        let gpu = &self.gpu;
        let input_shape = ActivationShape { n, h, w, c: 3 };
        let mut largest = 0u64;
        self.walk_shapes(input_shape, |_, out| largest = largest.max(out.bytes()))?;
        let input = gpu.storage("input", input_shape.bytes())?;
        let slots = (0..ACTIVATION_SLOTS).map(|_| gpu.storage("activation", largest)).collect::<Result<Vec<_>>>()?;
        let mut busy = [false; ACTIVATION_SLOTS];
        let alloc = |busy: &mut [bool; ACTIVATION_SLOTS]| {
            let i = busy.iter().position(|b| !b).expect("a BasicBlock needs at most 4 live activations");
            busy[i] = true;
            i
        };
        let relu = Epilogue { relu: true, residual: None };
        let mut dispatches = Vec::new();

        let x = alloc(&mut busy);
        let (d, shape) = self.conv.dispatch(gpu, &self.stem, (&input, input_shape), &slots[x], relu)?;
        dispatches.push(d);
        let pooled = alloc(&mut busy);
        let (d, mut shape) = self.pool.max_pool(gpu, STEM_POOL, (&slots[x], shape), &slots[pooled])?;
        dispatches.push(d);
        busy[x] = false;
        let mut x = pooled;

        for block in self.stages.iter().flatten() {
            let hidden = alloc(&mut busy);
            let (d, hidden_shape) = self.conv.dispatch(gpu, &block.conv1, (&slots[x], shape), &slots[hidden], relu)?;
            dispatches.push(d);
            let shortcut = match &block.downsample {
                Some(down) => {
                    let s = alloc(&mut busy);
                    let plain = Epilogue { relu: false, residual: None };
                    dispatches.push(self.conv.dispatch(gpu, down, (&slots[x], shape), &slots[s], plain)?.0);
                    s
                }
                None => x,
            };
            let out = alloc(&mut busy);
            let add = Epilogue { relu: true, residual: Some(&slots[shortcut]) };
            let (d, out_shape) = self.conv.dispatch(gpu, &block.conv2, (&slots[hidden], hidden_shape), &slots[out], add)?;
            dispatches.push(d);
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
        Ok(Plan { input, input_shape, readback, descriptors, descriptor_floats, dispatches, _activations: slots })
    }
}

fn upload_block(gpu: &Gpu, stage: usize, block: usize, w: &BlockWeights) -> Result<BlockLayers> {
    let p = format!("layer{}.{block}", stage + 1);
    Ok(BlockLayers {
        conv1: ConvLayer::upload(gpu, &format!("{p}.conv1"), &w.conv1)?,
        conv2: ConvLayer::upload(gpu, &format!("{p}.conv2"), &w.conv2)?,
        downsample: w.downsample.as_ref().map(|d| ConvLayer::upload(gpu, &format!("{p}.downsample"), d)).transpose()?,
    })
}
