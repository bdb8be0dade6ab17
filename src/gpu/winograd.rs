//! Winograd F(2x2, 3x3) convolution (`shaders/winograd.wgsl` plus the conv
//! kernel's grouped GEMM), for 3x3 stride-1 pad-1 layers on adapters that
//! run the subgroup conv kernel: 16 GEMMs over the transformed tiles do 2.25x
//! fewer multiply-adds than the direct convolution.

use super::conv::{padded4, ConvGeometry, ConvHost, ConvKernel, ConvLayer, Epilogue};
use super::{bind_buffers, split_blocks, ActivationShape, Dispatch, Gpu, ELEMENTWISE_LANES, ELEMENTWISE_ROWS};
use crate::error::Result;

/// `winograd.wgsl` as compiled, with the host's constants.
pub fn shader_source() -> String {
    let [lanes, rows] = super::elementwise_constants();
    super::wgsl::assemble(&[lanes, rows, ("FLAG_RELU", super::conv::FLAG_RELU), ("FLAG_RESIDUAL", super::conv::FLAG_RESIDUAL)], &[include_str!("../../shaders/winograd.wgsl")])
}


/// Whether a convolution has Winograd F(2x2, 3x3)'s shape.
pub fn eligible(g: &ConvGeometry) -> bool {
    g.kernel == 3 && g.stride == 1 && g.pad == 1
}

/// Filter taps per (input, output) channel pair that one block of output
/// rows fetches: Winograd's GEMMs read 16 transformed filters, the direct
/// 3x3 convolution 9 taps.
const WINOGRAD_TAPS: u32 = 16;
const DIRECT_TAPS: u32 = 9;

/// Whether Winograd is the cheaper form of an eligible layer on `input`
/// (stride 1: the output has its pixels): the form whose blocks fetch
/// fewer weights, taps x blocks. Where the blocks are full this is the
/// multiply-add ratio, and Winograd wins; where the output is a few
/// pixels, each form runs one or two blocks bound by their weight
/// fetches, and the direct form fetches 9/16 as many.
/// Measured on llvmpipe (LLVM 15, 256 bits, the 2-core AVX-512 Xeon,
/// 2026-12-22; device time of each launch, fastest of 15, ResNet18 batch 1):
///
/// | layer (output) | Winograd (3 launches) | direct | taps x blocks, W / D |
/// |---|---|---|---|
/// | layer4, 2x2 | 7.1 ms | 3.8 ms | 16 / 9 |
/// | layer3, 4x4 | 1.6 | 1.0 | 16 / 9 |
/// | layer2, 8x8 | 0.57 | 0.55 | 16 / 27 |
/// | layer1, 16x16 | 0.53 | 0.45 | 48 / 99 |
/// | layer4, 7x7 | 7.35 | 10.3 | 16 / 27 |
/// | layer3, 14x14 | 4.4 | 5.75 | 48 / 81 |
///
/// The rule errs (by 0.08 ms) only on the 16x16 layer of 64 channels,
/// where neither form is fetch-bound; the 64x64 forward of the bundled
/// model went from 33.3 to 22 ms, the 224 one is unchanged (all Winograd).
pub fn pays(conv: &ConvKernel, input: ActivationShape) -> bool {
    let (th, tw) = tiles(input);
    let tiles = (input.n * th * tw) as u32;
    WINOGRAD_TAPS * conv.blocks(tiles) < DIRECT_TAPS * conv.blocks(input.pixels() as u32)
}

/// Output tiles of 2x2 pixels of an activation.
pub fn tiles(shape: ActivationShape) -> (usize, usize) {
    (shape.h.div_ceil(2), shape.w.div_ceil(2))
}

/// `U = G g G^T` for every (out, in) channel pair, laid out as 16 grouped
/// GEMMs of the conv kernel: `[xi][in padded][out padded]`.
fn transform_filters(host: &ConvHost) -> Vec<f32> {
    let g = host.geometry;
    let (ci4, co4) = (padded4(g.in_channels), padded4(g.out_channels));
    let mut out = vec![0.0f32; 16 * ci4 * co4];
    let tap = |kh: usize, kw: usize, i: usize, o: usize| host.weights[((kh * 3 + kw) * ci4 + i) * co4 + o] as f64;
    // G applied to 3 values.
    let gt = |a: f64, b: f64, c: f64| [a, (a + b + c) / 2.0, (a - b + c) / 2.0, c];
    for i in 0..g.in_channels {
        for o in 0..g.out_channels {
            let cols = [0, 1, 2].map(|kh| gt(tap(kh, 0, i, o), tap(kh, 1, i, o), tap(kh, 2, i, o)));
            for j in 0..4 {
                let u = gt(cols[0][j], cols[1][j], cols[2][j]);
                for (row, value) in u.iter().enumerate() {
                    out[((row * 4 + j) * ci4 + i) * co4 + o] = *value as f32;
                }
            }
        }
    }
    out
}

/// A 3x3 convolution prepared for Winograd.
pub struct WinogradLayer {
    pub geometry: ConvGeometry,
    gemm: ConvLayer,
    bias: wgpu::Buffer,
}

impl WinogradLayer {
    pub fn upload(gpu: &Gpu, name: &str, host: &ConvHost) -> Result<Self> {
        let g = host.geometry;
        let gemm = ConvHost {
            geometry: ConvGeometry { kernel: 1, stride: 1, pad: 0, ..g },
            groups: 16,
            weights: transform_filters(host),
            bias: vec![0.0; padded4(g.out_channels)],
        };
        Ok(WinogradLayer { geometry: g, gemm: ConvLayer::upload(gpu, name, &gemm)?, bias: gpu.storage_init(name, &host.bias)? })
    }

    /// Bytes of the transformed input and of the GEMM output for `shape`.
    pub fn scratch_bytes(&self, shape: ActivationShape) -> (u64, u64) {
        let (th, tw) = tiles(shape);
        let tiles = (shape.n * th * tw) as u64;
        let v = 16 * tiles * (padded4(self.geometry.in_channels) * 4) as u64;
        let m = 16 * tiles * (padded4(self.geometry.out_channels) * 4) as u64;
        (v, m)
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct TransformParams {
    batch: u32,
    h: u32,
    w: u32,
    c4: u32,
    tiles_h: u32,
    tiles_w: u32,
    flags: u32,
    _pad: u32,
}

pub struct WinogradKernels {
    input: wgpu::ComputePipeline,
    output: wgpu::ComputePipeline,
}

impl WinogradKernels {
    pub fn new(gpu: &Gpu) -> Self {
        let module = gpu.shader("winograd.wgsl", &shader_source());
        WinogradKernels { input: gpu.pipeline(&module, "input_transform"), output: gpu.pipeline(&module, "output_transform") }
    }

    /// Records input transform, 16 GEMMs and output transform: three
    /// dispatches. `v` and `m` are scratch buffers of
    /// [`WinogradLayer::scratch_bytes`].
    #[allow(clippy::too_many_arguments)]
    pub fn dispatch(
        &self,
        gpu: &Gpu,
        conv: &ConvKernel,
        layer: &WinogradLayer,
        input: (&wgpu::Buffer, ActivationShape),
        scratch: (&wgpu::Buffer, &wgpu::Buffer),
        output: &wgpu::Buffer,
        epilogue: Epilogue<'_>,
    ) -> Result<(Vec<Dispatch>, ActivationShape)> {
        let (input, shape) = input;
        let (v, m) = scratch;
        let (th, tw) = tiles(shape);
        let tile_total = shape.n * th * tw;
        let out_shape = ActivationShape { c: layer.geometry.out_channels, ..shape };
        let params = |c4: usize, flags: u32| TransformParams {
            batch: shape.n as u32,
            h: shape.h as u32,
            w: shape.w as u32,
            c4: c4 as u32,
            tiles_h: th as u32,
            tiles_w: tw as u32,
            flags,
            _pad: 0,
        };
        let grid = |c4: usize| {
            let (y, z) = split_blocks((tile_total as u32).div_ceil(ELEMENTWISE_ROWS));
            [(c4 as u32).div_ceil(ELEMENTWISE_LANES), y, z]
        };
        let in_params = gpu.uniform("winograd input", &params(shape.c4(), 0));
        // Unused bindings 3 and 4 take any buffer.
        let in_group = bind_buffers(gpu, &self.input, &[input, v, &in_params]);
        let mut dispatches = vec![Dispatch { pipeline: self.input.clone(), bind_group: in_group, workgroups: grid(shape.c4()) }];

        let tile_shape = |c: usize| ActivationShape { n: 1, h: 1, w: tile_total, c };
        let plain = Epilogue { relu: false, residual: None };
        let (gemm, _) = conv.dispatch(gpu, &layer.gemm, (v, tile_shape(shape.c)), m, plain)?;
        dispatches.push(gemm);

        let flags = if epilogue.relu { super::conv::FLAG_RELU } else { 0 } | if epilogue.residual.is_some() { super::conv::FLAG_RESIDUAL } else { 0 };
        let out_params = gpu.uniform("winograd output", &params(out_shape.c4(), flags));
        let residual = epilogue.residual.unwrap_or(&layer.bias);
        let out_group = bind_buffers(gpu, &self.output, &[m, output, &out_params, &layer.bias, residual]);
        dispatches.push(Dispatch { pipeline: self.output.clone(), bind_group: out_group, workgroups: grid(out_shape.c4()) });
        Ok((dispatches, out_shape))
    }
}
