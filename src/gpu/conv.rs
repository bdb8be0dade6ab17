//! Convolution with fused bias, residual add and ReLU (`shaders/conv.wgsl`).

use super::wgsl::assemble;
use super::{split_blocks, ActivationShape, ConvVariant, Dispatch, Gpu};
use crate::error::{Error, Result};

/// Geometry of one convolution; channel counts as the model has them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeometry {
    pub in_channels: usize,
    pub out_channels: usize,
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
}

impl ConvGeometry {
    pub fn output_size(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        let span = |x: usize| (x + 2 * self.pad).checked_sub(self.kernel).map(|d| d / self.stride + 1);
        match (span(h), span(w)) {
            (Some(oh), Some(ow)) => Ok((oh, ow)),
            _ => Err(Error::Invalid(format!(
                "input {h}x{w} is smaller than a {k}x{k} kernel with padding {p}",
                k = self.kernel,
                p = self.pad
            ))),
        }
    }

    /// Multiply-adds per output pixel.
    pub fn macs_per_pixel(&self) -> u64 {
        (self.kernel * self.kernel * self.in_channels * self.out_channels) as u64
    }
}

/// Rounds a channel count up to whole vec4s.
pub fn padded4(c: usize) -> usize {
    c.div_ceil(4) * 4
}

/// A convolution's weights on the host, already in the kernel's layout:
/// `[kh][kw][in_c padded to 4][out_c padded to 4]`, bias `[out_c padded]`.
#[derive(Clone, Debug)]
pub struct ConvHost {
    pub geometry: ConvGeometry,
    /// Independent GEMMs sharing the geometry (16 for a Winograd
    /// convolution), their weights one after another.
    pub groups: usize,
    pub weights: Vec<f32>,
    pub bias: Vec<f32>,
}

impl ConvHost {
    /// From PyTorch's `[out][in][kh][kw]` weight and a per-output-channel bias.
    pub fn from_oihw(geometry: ConvGeometry, weight: &[f32], bias: &[f32]) -> Self {
        let ConvGeometry { in_channels: ci, out_channels: co, kernel: k, .. } = geometry;
        assert_eq!(weight.len(), co * ci * k * k, "weight length");
        assert_eq!(bias.len(), co, "bias length");
        let (ci4, co4) = (padded4(ci), padded4(co));
        let mut weights = vec![0.0f32; k * k * ci4 * co4];
        // Destination order (tap, in, out), so that writes are sequential.
        for kh in 0..k {
            for kw in 0..k {
                for i in 0..ci {
                    let row = &mut weights[((kh * k + kw) * ci4 + i) * co4..][..co];
                    for (o, dst) in row.iter_mut().enumerate() {
                        *dst = weight[((o * ci + i) * k + kh) * k + kw];
                    }
                }
            }
        }
        let mut padded_bias = vec![0.0f32; co4];
        padded_bias[..co].copy_from_slice(bias);
        ConvHost { geometry, groups: 1, weights, bias: padded_bias }
    }
}

/// A convolution's weights on the device.
pub struct ConvLayer {
    pub geometry: ConvGeometry,
    pub groups: usize,
    /// `[K rows][out_c4 vec4 columns]` as an rgba32float texture.
    weights: wgpu::TextureView,
    bias: wgpu::Buffer,
}

impl ConvLayer {
    pub fn upload(gpu: &Gpu, name: &str, host: &ConvHost) -> Result<Self> {
        Ok(ConvLayer {
            geometry: host.geometry,
            groups: host.groups,
            weights: weight_texture(gpu, name, host)?,
            bias: gpu.storage_init(name, &host.bias)?,
        })
    }
}

fn weight_texture(gpu: &Gpu, name: &str, host: &ConvHost) -> Result<wgpu::TextureView> {
    let g = host.geometry;
    let width = padded4(g.out_channels) / 4;
    // llvmpipe compiles a shader variant per texture "shape class"
    // (power-of-two sizes or not): one spare row keeps every weight texture
    // in the same class, so the kernel is compiled once, not three times.
    let rows = host.groups * g.kernel * g.kernel * padded4(g.in_channels);
    let height = if rows.is_power_of_two() { rows + 1 } else { rows };
    let max = gpu.limits.max_texture_dimension_2d as usize;
    if width > max || height > max {
        return Err(Error::Gpu(format!("`{name}`: a {height} x {width} weight texture exceeds the adapter's {max} texels")));
    }
    let size = wgpu::Extent3d { width: width as u32, height: height as u32, depth_or_array_layers: 1 };
    let texture = gpu.device.create_texture(&wgpu::TextureDescriptor {
        label: Some(name),
        size,
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    gpu.queue.write_texture(
        texture.as_image_copy(),
        bytemuck::cast_slice(&host.weights),
        wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(width as u32 * 16), rows_per_image: Some(rows as u32) },
        wgpu::Extent3d { height: rows as u32, ..size },
    );
    Ok(texture.create_view(&Default::default()))
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ConvParams {
    batch: u32,
    in_h: u32,
    in_w: u32,
    in_c4: u32,
    out_h: u32,
    out_w: u32,
    out_c4: u32,
    kernel_h: u32,
    kernel_w: u32,
    stride: u32,
    pad: u32,
    flags: u32,
    groups: u32,
    blocks_per_group: u32,
    group_input_stride: u32,
    group_output_stride: u32,
}

// Shapes of the three kernels, shared with the WGSL (`shader_constants`).
/// Uniform-input kernel: lanes per workgroup (one vec4 of output channels
/// each) and output pixels per workgroup (one accumulator each).
const UNIFORM_LANES: u32 = 16;
const UNIFORM_PIXELS: u32 = 4;
/// Subgroup kernel: the subgroup width it is written for (llvmpipe's 8) and
/// output pixels per workgroup; 24 measured best (conv_subgroup.wgsl;
/// `$PAIRLOC_SUBGROUP_PIXELS` sets another multiple of 8 to measure it).
pub const SUBGROUP_WIDTH: u32 = 8;
const SUBGROUP_PIXELS: u32 = 24;
pub const SUBGROUP_PIXELS_ENV: &str = "PAIRLOC_SUBGROUP_PIXELS";
/// A second subgroup pipeline with 16-pixel blocks for GEMMs of few output
/// pixels, where 24-pixel blocks would mostly compute padding: layer4's
/// Winograd GEMMs at batch 1 have 16 rows (a 24-pixel block wastes a third).
/// Criterion, llvmpipe, one run each way twice: layer4 Winograd 3x3 512-512
/// @7 9.4-12.3 ms with 16 against 14.0-15.9 ms with 24. `$PAIRLOC_SMALL_BLOCKS=0`
/// turns it off, for comparisons.
const SMALL_SUBGROUP_PIXELS: u32 = 16;
pub const SMALL_BLOCKS_ENV: &str = "PAIRLOC_SMALL_BLOCKS";
/// Per-pixel cost of a 16-pixel block relative to a 24-pixel one (fewer
/// multiply-adds per weight gathered): whole forwards measured 252 against
/// 228 ms (1.1), layer3's 49-row Winograd GEMMs no faster with 16 (so at
/// least 72 / 64 = 1.125 there); 1.2 keeps those on 24 and moves only rows
/// counts that 24 pads by a third or more.
const SMALL_BLOCK_COST: f64 = 1.2;

/// Output pixels per workgroup of the subgroup kernel: `SUBGROUP_PIXELS`,
/// or `$PAIRLOC_SUBGROUP_PIXELS` where it is a multiple of 8 from 8 to 64.
pub fn subgroup_pixels() -> Result<u32> {
    match std::env::var(SUBGROUP_PIXELS_ENV) {
        Ok(v) if !v.is_empty() => v
            .parse::<u32>()
            .ok()
            .filter(|p| (SUBGROUP_WIDTH..=64).contains(p) && p.is_multiple_of(SUBGROUP_WIDTH))
            .ok_or_else(|| Error::Invalid(format!("${SUBGROUP_PIXELS_ENV}={v:?}: a multiple of {SUBGROUP_WIDTH} from {SUBGROUP_WIDTH} to 64"))),
        _ => Ok(SUBGROUP_PIXELS),
    }
}
/// Tiled kernel: pixels x vec4s of output channels per workgroup, and the K
/// step in vec4s; each invocation accumulates 4 pixels.
const TILE_PIXELS: u32 = 64;
const TILE_CO4: u32 = 16;
const TILE_KV: u32 = 4;
const _: () = {
    assert!(SUBGROUP_PIXELS.is_multiple_of(SUBGROUP_WIDTH) && SMALL_SUBGROUP_PIXELS.is_multiple_of(SUBGROUP_WIDTH));
    // One vec4 per invocation stages each tile: TILE_CO4 x TILE_PIXELS / 4
    // invocations for TILE_PIXELS x TILE_KV input vec4s and
    // TILE_KV * 4 x TILE_CO4 weight vec4s.
    assert!(TILE_PIXELS.is_multiple_of(4));
    assert!(TILE_CO4 * (TILE_PIXELS / 4) == TILE_PIXELS * TILE_KV);
    assert!(TILE_CO4 * (TILE_PIXELS / 4) == TILE_KV * 4 * TILE_CO4);
};

pub const FLAG_RELU: u32 = 1;
pub const FLAG_RESIDUAL: u32 = 2;

/// Every constant the conv WGSL reads from the host.
fn shader_constants(subgroup_pixels: u32) -> [(&'static str, u32); 10] {
    [
        ("FLAG_RELU", FLAG_RELU),
        ("FLAG_RESIDUAL", FLAG_RESIDUAL),
        ("UNIFORM_LANES", UNIFORM_LANES),
        ("UNIFORM_PIXELS", UNIFORM_PIXELS),
        ("SUBGROUP_WIDTH", SUBGROUP_WIDTH),
        ("SUBGROUP_PIXELS", subgroup_pixels),
        ("SUBGROUP_ROWS", subgroup_pixels / SUBGROUP_WIDTH),
        ("TILE_PIXELS", TILE_PIXELS),
        ("TILE_CO4", TILE_CO4),
        ("TILE_KV", TILE_KV),
    ]
}

/// The conv WGSL as compiled: `conv.wgsl`, and for the subgroup variant
/// `conv_subgroup.wgsl` after it, with the host's constants.
pub fn shader_source(variant: ConvVariant, subgroup_pixels: u32) -> String {
    let common = include_str!("../../shaders/conv.wgsl");
    let constants = shader_constants(subgroup_pixels);
    match variant {
        ConvVariant::Subgroup => assemble(&constants, &[common, include_str!("../../shaders/conv_subgroup.wgsl")]),
        _ => assemble(&constants, &[common]),
    }
}

/// Epilogue fused into the convolution's store.
#[derive(Clone, Copy, Debug)]
pub struct Epilogue<'a> {
    pub relu: bool,
    /// Added before the ReLU; same shape as the output.
    pub residual: Option<&'a wgpu::Buffer>,
}

/// The convolution pipelines for the adapter's variant, built once.
pub struct ConvKernel {
    variant: ConvVariant,
    subgroup_pixels: u32,
    pipeline: wgpu::ComputePipeline,
    /// The subgroup kernel with SMALL_SUBGROUP_PIXELS-pixel blocks.
    small: Option<wgpu::ComputePipeline>,
}

impl ConvKernel {
    pub fn new(gpu: &Gpu) -> Self {
        // Subgroup operations only compile where the adapter has them.
        let subgroup_pixels = gpu.subgroup_pixels;
        let build = |pixels: u32| {
            let module = gpu.shader("conv", &shader_source(gpu.conv_variant, pixels));
            let entry = match gpu.conv_variant {
                ConvVariant::UniformInput => "conv_uniform_input",
                ConvVariant::Subgroup => "conv_subgroup",
                ConvVariant::Tiled => "conv_tiled",
            };
            gpu.pipeline(&module, entry)
        };
        let small_wanted = gpu.conv_variant == ConvVariant::Subgroup
            && subgroup_pixels > SMALL_SUBGROUP_PIXELS
            && std::env::var(SMALL_BLOCKS_ENV).map_or(true, |v| v != "0");
        ConvKernel { variant: gpu.conv_variant, subgroup_pixels, pipeline: build(subgroup_pixels), small: small_wanted.then(|| build(SMALL_SUBGROUP_PIXELS)) }
    }

    /// Pixels per block and the pipeline for a GEMM of `pixels` rows: the
    /// small blocks where their padded rows, weighted by their cost per
    /// row, come to less than the large blocks' padded rows.
    fn blocks_for(&self, pixels: u32) -> (u32, &wgpu::ComputePipeline) {
        let padded = |p: u32| (pixels.div_ceil(p) * p) as f64;
        match &self.small {
            Some(small) if padded(SMALL_SUBGROUP_PIXELS) * SMALL_BLOCK_COST < padded(self.subgroup_pixels) => (SMALL_SUBGROUP_PIXELS, small),
            _ => (self.subgroup_pixels, &self.pipeline),
        }
    }

    /// Blocks of output pixels (workgroups per group of output channels)
    /// that a convolution or GEMM of `pixels` output rows runs in. Each
    /// block fetches every weight of its channels once.
    pub fn blocks(&self, pixels: u32) -> u32 {
        pixels.div_ceil(self.blocks_for(pixels).0)
    }

    /// Records `output = epilogue(conv(input))`; returns the output's shape.
    /// A grouped layer reads and writes `groups` tensors of the shape, one
    /// after another.
    pub fn dispatch(
        &self,
        gpu: &Gpu,
        layer: &ConvLayer,
        input: (&wgpu::Buffer, ActivationShape),
        output: &wgpu::Buffer,
        epilogue: Epilogue<'_>,
    ) -> Result<(Dispatch, ActivationShape)> {
        let (input, shape) = input;
        let g = layer.geometry;
        if shape.c != g.in_channels {
            return Err(Error::Invalid(format!("convolution expects {} channels, got {}", g.in_channels, shape.c)));
        }
        let (oh, ow) = g.output_size(shape.h, shape.w)?;
        let out_shape = ActivationShape { n: shape.n, h: oh, w: ow, c: g.out_channels };
        if layer.groups != 1 && self.variant != ConvVariant::Subgroup {
            return Err(Error::Invalid("grouped convolutions need the subgroup kernel".into()));
        }
        let pixels = out_shape.pixels() as u32;
        let (block_pixels, pipeline) = self.blocks_for(pixels);
        let blocks_per_group = pixels.div_ceil(block_pixels);
        let params = ConvParams {
            batch: shape.n as u32,
            in_h: shape.h as u32,
            in_w: shape.w as u32,
            in_c4: shape.c4() as u32,
            out_h: oh as u32,
            out_w: ow as u32,
            out_c4: out_shape.c4() as u32,
            kernel_h: g.kernel as u32,
            kernel_w: g.kernel as u32,
            stride: g.stride as u32,
            pad: g.pad as u32,
            flags: if epilogue.relu { FLAG_RELU } else { 0 } | if epilogue.residual.is_some() { FLAG_RESIDUAL } else { 0 },
            groups: layer.groups as u32,
            blocks_per_group,
            group_input_stride: (shape.pixels() * shape.c4()) as u32,
            group_output_stride: (out_shape.pixels() * out_shape.c4()) as u32,
        };
        let uniform = gpu.uniform("conv params", &params);
        // Without a residual, the bias stands in for the unused binding.
        let residual = epilogue.residual.unwrap_or(&layer.bias);
        let bind_group = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("conv"),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: input.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::TextureView(&layer.weights) },
                wgpu::BindGroupEntry { binding: 2, resource: layer.bias.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 3, resource: residual.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 4, resource: output.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 5, resource: uniform.as_entire_binding() },
            ],
        });
        let co4 = out_shape.c4() as u32;
        let workgroups = match self.variant {
            ConvVariant::UniformInput => {
                let (y, z) = split_blocks(pixels.div_ceil(UNIFORM_PIXELS));
                [co4.div_ceil(UNIFORM_LANES), y, z]
            }
            ConvVariant::Subgroup => {
                let (x, z) = split_blocks(blocks_per_group * layer.groups as u32);
                [x, co4.div_ceil(SUBGROUP_WIDTH), z]
            }
            ConvVariant::Tiled => {
                let (y, z) = split_blocks(pixels.div_ceil(TILE_PIXELS));
                [co4.div_ceil(TILE_CO4), y, z]
            }
        };
        Ok((Dispatch { pipeline: pipeline.clone(), bind_group, workgroups }, out_shape))
    }
}
