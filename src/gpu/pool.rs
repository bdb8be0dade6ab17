//! Max pool and global average pool (`shaders/pool.wgsl`).

use super::{bind_buffers, split_blocks, ActivationShape, Dispatch, Gpu, ELEMENTWISE_LANES, ELEMENTWISE_ROWS};
use crate::error::{Error, Result};

/// `pool.wgsl` as compiled, with the host's constants.
pub fn shader_source() -> String {
    let [lanes, rows] = super::elementwise_constants();
    super::wgsl::assemble(&[lanes, rows], &[include_str!("../../shaders/pool.wgsl")])
}


#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct PoolParams {
    batch: u32,
    in_h: u32,
    in_w: u32,
    c4: u32,
    out_h: u32,
    out_w: u32,
    kernel: u32,
    stride: u32,
    pad: u32,
    _unused: [u32; 3],
}

/// Geometry of a max pool.
#[derive(Clone, Copy, Debug)]
pub struct MaxPoolGeometry {
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
}

impl MaxPoolGeometry {
    pub fn output_size(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        if self.pad * 2 > self.kernel {
            return Err(Error::Invalid("max pool padding must be at most half the kernel".into()));
        }
        let span = |x: usize| (x + 2 * self.pad).checked_sub(self.kernel).map(|d| d / self.stride + 1);
        match (span(h), span(w)) {
            (Some(oh), Some(ow)) => Ok((oh, ow)),
            _ => Err(Error::Invalid(format!("input {h}x{w} is smaller than the {k}x{k} pool", k = self.kernel))),
        }
    }
}

pub struct PoolKernels {
    max_pool: wgpu::ComputePipeline,
    global_avg_pool: wgpu::ComputePipeline,
}

impl PoolKernels {
    pub fn new(gpu: &Gpu) -> Self {
        let module = gpu.shader("pool.wgsl", &shader_source());
        PoolKernels {
            max_pool: gpu.pipeline(&module, "max_pool"),
            global_avg_pool: gpu.pipeline(&module, "global_avg_pool"),
        }
    }

    pub fn max_pool(
        &self,
        gpu: &Gpu,
        geometry: MaxPoolGeometry,
        input: (&wgpu::Buffer, ActivationShape),
        output: &wgpu::Buffer,
    ) -> Result<(Dispatch, ActivationShape)> {
        let (input, shape) = input;
        let (oh, ow) = geometry.output_size(shape.h, shape.w)?;
        let out_shape = ActivationShape { h: oh, w: ow, ..shape };
        let params = PoolParams {
            batch: shape.n as u32,
            in_h: shape.h as u32,
            in_w: shape.w as u32,
            c4: shape.c4() as u32,
            out_h: oh as u32,
            out_w: ow as u32,
            kernel: geometry.kernel as u32,
            stride: geometry.stride as u32,
            pad: geometry.pad as u32,
            _unused: [0; 3],
        };
        let uniform = gpu.uniform("max pool params", &params);
        let bind_group = bind_buffers(gpu, &self.max_pool, &[input, output, &uniform]);
        let (y, z) = split_blocks((out_shape.pixels() as u32).div_ceil(ELEMENTWISE_ROWS));
        let workgroups = [(shape.c4() as u32).div_ceil(ELEMENTWISE_LANES), y, z];
        Ok((Dispatch { pipeline: self.max_pool.clone(), bind_group, workgroups }, out_shape))
    }

    /// Output: `[n][c4]` vec4s, the mean over all pixels of each image.
    pub fn global_avg_pool(
        &self,
        gpu: &Gpu,
        input: (&wgpu::Buffer, ActivationShape),
        output: &wgpu::Buffer,
    ) -> Result<(Dispatch, ActivationShape)> {
        let (input, shape) = input;
        let params = PoolParams {
            batch: shape.n as u32,
            in_h: shape.h as u32,
            in_w: shape.w as u32,
            c4: shape.c4() as u32,
            out_h: 1,
            out_w: 1,
            kernel: 0,
            stride: 1,
            pad: 0,
            _unused: [0; 3],
        };
        let uniform = gpu.uniform("avg pool params", &params);
        let bind_group = bind_buffers(gpu, &self.global_avg_pool, &[input, output, &uniform]);
        let workgroups = [(shape.c4() as u32).div_ceil(ELEMENTWISE_LANES), shape.n as u32, 1];
        let out_shape = ActivationShape { n: shape.n, h: 1, w: 1, c: shape.c };
        Ok((Dispatch { pipeline: self.global_avg_pool.clone(), bind_group, workgroups }, out_shape))
    }
}
