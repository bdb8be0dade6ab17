//! GPU plumbing: the device, buffers, pipelines, and the recorded dispatches
//! that kernels turn into. One forward is a list of [`Dispatch`]es recorded
//! into one compute pass and one submission.

pub mod conv;
pub mod device;
pub mod pool;
pub mod profile;
pub mod readback;
pub mod winograd;
pub mod wgsl;

pub use device::{ConvVariant, Gpu, ADAPTER_ENV};
pub use readback::{block_on, readbacks};

use crate::error::{Error, Result};
use wgpu::util::DeviceExt;

/// Grid dimensions hold at most this many workgroups each.
pub const MAX_WORKGROUPS_PER_DIM: u32 = 65_535;

/// Workgroup shape of the elementwise kernels (pooling, Winograd
/// transforms): vec4s of channels along x, pixels (or tiles) along y.
pub const ELEMENTWISE_LANES: u32 = 16;
pub const ELEMENTWISE_ROWS: u32 = 4;

/// The elementwise kernels' shape as WGSL constants `LANES` and `ROWS`.
pub fn elementwise_constants() -> [(&'static str, u32); 2] {
    [("LANES", ELEMENTWISE_LANES), ("ROWS", ELEMENTWISE_ROWS)]
}

/// One recorded kernel launch: pipeline, its bind group and the grid
/// (cloning shares the device objects).
#[derive(Clone)]
pub struct Dispatch {
    pub pipeline: wgpu::ComputePipeline,
    pub bind_group: wgpu::BindGroup,
    pub workgroups: [u32; 3],
}

impl Dispatch {
    pub fn record(&self, pass: &mut wgpu::ComputePass<'_>) {
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.bind_group, &[]);
        let [x, y, z] = self.workgroups;
        pass.dispatch_workgroups(x, y, z);
    }
}

/// A launch whose grid is known at recording, or one whose grid an
/// earlier kernel of the same submission writes (three u32 at `offset` of
/// `grid`, a buffer with INDIRECT usage): sizes the host would otherwise
/// have to read back.
#[derive(Clone)]
pub enum Launch {
    Direct(Dispatch),
    Indirect { pipeline: wgpu::ComputePipeline, bind_group: wgpu::BindGroup, grid: wgpu::Buffer, offset: u64 },
}

impl Launch {
    pub fn record(&self, pass: &mut wgpu::ComputePass<'_>) {
        match self {
            Launch::Direct(d) => d.record(pass),
            Launch::Indirect { pipeline, bind_group, grid, offset } => {
                pass.set_pipeline(pipeline);
                pass.set_bind_group(0, bind_group, &[]);
                pass.dispatch_workgroups_indirect(grid, *offset);
            }
        }
    }
}

/// Spreads `blocks` workgroups over y and z so neither exceeds the limit;
/// kernels rebuild the block index as `z * num_workgroups.y + y` and skip the
/// overhang.
pub fn split_blocks(blocks: u32) -> (u32, u32) {
    let y = blocks.clamp(1, MAX_WORKGROUPS_PER_DIM);
    (y, blocks.div_ceil(y).max(1))
}

/// Records the dispatches into one compute pass and submits them.
pub fn submit<'a>(gpu: &Gpu, dispatches: impl IntoIterator<Item = &'a Dispatch>, after: impl FnOnce(&mut wgpu::CommandEncoder)) {
    let mut encoder = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("pairloc") });
    {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("forward"), timestamp_writes: None });
        dispatches.into_iter().for_each(|d| d.record(&mut pass));
    }
    after(&mut encoder);
    gpu.queue.submit([encoder.finish()]);
}

impl Gpu {
    /// Compiles a WGSL module once. In release builds naga's bounds checks
    /// are left out: every index the kernels form is clamped or guarded in
    /// the shader itself, and the checks cost a branch per load on
    /// llvmpipe. Debug builds, and release builds with
    /// `$PAIRLOC_SHADER_BOUNDS_CHECKS` set (CI runs the kernel tests so
    /// once), keep them, so that an index the guards miss reads zero there
    /// and fails the kernel tests instead of reading out of bounds.
    pub fn shader(&self, label: &str, source: &str) -> wgpu::ShaderModule {
        let desc = wgpu::ShaderModuleDescriptor { label: Some(label), source: wgpu::ShaderSource::Wgsl(source.into()) };
        if self.bounds_checks {
            return self.device.create_shader_module(desc);
        }
        // SAFETY: the kernels guard or clamp every storage index they form
        // (see the WGSL), so disabling naga's bounds checks cannot read out
        // of bounds; loops are bounded by uniform parameters. The kernel
        // tests run with the checks on as well (scripts/test.sh).
        unsafe { self.device.create_shader_module_trusted(desc, wgpu::ShaderRuntimeChecks::unchecked()) }
    }

    pub fn pipeline(&self, module: &wgpu::ShaderModule, entry: &str) -> wgpu::ComputePipeline {
        self.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: None,
            module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        })
    }

    /// A storage buffer of `bytes` bytes (rounded up to 16).
    pub fn storage(&self, label: &str, bytes: u64) -> Result<wgpu::Buffer> {
        self.check_binding(label, bytes)?;
        Ok(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.max(16).next_multiple_of(16),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        }))
    }

    pub fn storage_init(&self, label: &str, data: &[f32]) -> Result<wgpu::Buffer> {
        let bytes = (data.len() * 4) as u64;
        self.check_binding(label, bytes)?;
        let mut contents = bytemuck::cast_slice::<f32, u8>(data).to_vec();
        contents.resize(contents.len().max(16).next_multiple_of(16), 0);
        Ok(self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: &contents,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
        }))
    }

    pub fn uniform<T: bytemuck::Pod>(&self, label: &str, value: &T) -> wgpu::Buffer {
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::bytes_of(value),
            usage: wgpu::BufferUsages::UNIFORM,
        })
    }

    pub fn readback_buffer(&self, bytes: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: bytes.max(16).next_multiple_of(16),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    fn check_binding(&self, label: &str, bytes: u64) -> Result<()> {
        let limit = self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size);
        if bytes > limit {
            return Err(Error::Gpu(format!(
                "buffer `{label}` needs {} MiB, more than the {} MiB one binding may hold on {}; use a smaller batch or image size",
                bytes >> 20,
                limit >> 20,
                self.info.name
            )));
        }
        Ok(())
    }

    /// Copies `len` floats out of a storage buffer (tests and tools).
    pub fn download(&self, buffer: &wgpu::Buffer, len: usize) -> Result<Vec<f32>> {
        block_on(self.download_async(buffer, len))
    }

    /// [`Gpu::download`], awaiting the device.
    pub async fn download_async(&self, buffer: &wgpu::Buffer, len: usize) -> Result<Vec<f32>> {
        let bytes = ((len * 4) as u64).next_multiple_of(16);
        let staging = self.readback_buffer(bytes);
        let mut encoder = self.device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, bytes.min(buffer.size()));
        self.queue.submit([encoder.finish()]);
        self.read_f32_async(&staging, len).await
    }
}

/// Builds a bind group binding whole buffers at 0, 1, 2, ...
pub fn bind_buffers(gpu: &Gpu, pipeline: &wgpu::ComputePipeline, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry> = buffers
        .iter()
        .enumerate()
        .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
        .collect();
    gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout: &pipeline.get_bind_group_layout(0),
        entries: &entries,
    })
}

/// A bind group of `(binding, buffer)` pairs, for kernels of one module
/// that each use some of its bindings (numbers explicit).
pub fn bind_numbered(gpu: &Gpu, pipeline: &wgpu::ComputePipeline, buffers: &[(u32, &wgpu::Buffer)]) -> wgpu::BindGroup {
    let resources: Vec<(u32, wgpu::BindingResource)> = buffers.iter().map(|&(binding, b)| (binding, b.as_entire_binding())).collect();
    bind_resources(gpu, pipeline, resources)
}

/// [`bind_numbered`] with any binding resources: ranges of buffers, say.
pub fn bind_resources(gpu: &Gpu, pipeline: &wgpu::ComputePipeline, resources: Vec<(u32, wgpu::BindingResource)>) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry> = resources.into_iter().map(|(binding, resource)| wgpu::BindGroupEntry { binding, resource }).collect();
    gpu.device.create_bind_group(&wgpu::BindGroupDescriptor { label: None, layout: &pipeline.get_bind_group_layout(0), entries: &entries })
}

/// Shape of an NHWC activation; `c` is the real channel count, the buffer
/// holds `c` rounded up to whole vec4s (zeros in the padding).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ActivationShape {
    pub n: usize,
    pub h: usize,
    pub w: usize,
    pub c: usize,
}

impl ActivationShape {
    /// Number of vec4s per pixel.
    pub fn c4(&self) -> usize {
        self.c.div_ceil(4)
    }
    pub fn pixels(&self) -> usize {
        self.n * self.h * self.w
    }
    /// Floats the padded buffer holds.
    pub fn padded_len(&self) -> usize {
        self.pixels() * self.c4() * 4
    }
    pub fn bytes(&self) -> u64 {
        (self.padded_len() * 4) as u64
    }
}

/// NCHW floats (PyTorch's layout) to padded NHWC.
pub fn nchw_to_nhwc4(data: &[f32], shape: ActivationShape) -> Vec<f32> {
    let ActivationShape { n, h, w, c } = shape;
    let c4 = shape.c4() * 4;
    let mut out = vec![0.0f32; shape.padded_len()];
    for b in 0..n {
        for ch in 0..c {
            for y in 0..h {
                for x in 0..w {
                    out[((b * h + y) * w + x) * c4 + ch] = data[((b * c + ch) * h + y) * w + x];
                }
            }
        }
    }
    out
}

/// Padded NHWC back to NCHW.
pub fn nhwc4_to_nchw(data: &[f32], shape: ActivationShape) -> Vec<f32> {
    let ActivationShape { n, h, w, c } = shape;
    let c4 = shape.c4() * 4;
    let mut out = vec![0.0f32; n * c * h * w];
    for b in 0..n {
        for ch in 0..c {
            for y in 0..h {
                for x in 0..w {
                    out[((b * c + ch) * h + y) * w + x] = data[((b * h + y) * w + x) * c4 + ch];
                }
            }
        }
    }
    out
}
