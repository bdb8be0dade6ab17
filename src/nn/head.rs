//! The relative-pose head: for (map image, query) descriptor pairs,
//! concatenated map first, `FC_i` (2D -> hidden, optional BatchNorm folded at
//! load, ReLU), then `FC_t` (-> 3) and `FC_r` (-> 4), in WGSL. The fully
//! connected layers run as 1x1 convolutions over a batch of 1x1 "images" (one
//! per pair) through the same implicit-GEMM kernel as the backbone; `FC_t`
//! and `FC_r` are one 7-output layer.
//! Its weights: [`super::head_weights`].

use super::head_weights::HeadWeights;
use crate::error::{Error, Result};
use crate::geometry::{Rot, Vec3};
use crate::gpu::conv::{ConvKernel, ConvLayer, Epilogue};
use crate::gpu::{bind_buffers, submit, ActivationShape, Dispatch, Gpu};
use nalgebra::{Quaternion, UnitQuaternion};
use std::sync::Arc;

/// A predicted relative pose: `dR = R_map^T R_query` as a unit quaternion
/// with `w >= 0`, and the unit direction of `C_query - C_map` (world frame).
/// Non-finite where the network's output had no direction (zero length).
#[derive(Clone, Copy, Debug)]
pub struct RelativePose {
    pub rotation: Rot,
    pub translation: Vec3,
}

impl RelativePose {
    /// From the raw 7 outputs `[t_x, t_y, t_z, q_w, q_x, q_y, q_z]`.
    pub fn from_raw(raw: &[f32; 7]) -> Self {
        let t = Vec3::new(raw[0] as f64, raw[1] as f64, raw[2] as f64);
        let q = Quaternion::new(raw[3] as f64, raw[4] as f64, raw[5] as f64, raw[6] as f64);
        let q = if q.w < 0.0 { -q } else { q };
        RelativePose { rotation: UnitQuaternion::from_quaternion(q), translation: t / t.norm() }
    }
}

struct HeadPlan {
    input: wgpu::Buffer,
    input_shape: ActivationShape,
    output: wgpu::Buffer,
    readback: wgpu::Buffer,
    dispatches: Vec<crate::gpu::Dispatch>,
    _hidden: wgpu::Buffer,
}

/// The head on the GPU.
pub struct Head {
    gpu: Arc<Gpu>,
    conv: ConvKernel,
    fc_i: ConvLayer,
    fc_out: ConvLayer,
    descriptor_len: usize,
    gather: wgpu::ComputePipeline,
    plan: Option<(usize, HeadPlan)>,
}

/// Invocations per workgroup of `head_input.wgsl` (vec4s of one pair).
const GATHER_WORKGROUP: u32 = 64;

/// `head_input.wgsl` as compiled, with the host's constants.
pub fn gather_source() -> String {
    crate::gpu::wgsl::assemble(&[("GATHER_WORKGROUP", GATHER_WORKGROUP)], &[include_str!("../../shaders/head_input.wgsl")])
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GatherParams {
    pairs: u32,
    per_query: u32,
    dim: u32,
    map_rows: u32,
    query_stride: u32,
    out_c4: u32,
    _pad: [u32; 2],
}

/// Where [`Head::record_from_hits`] finds its inputs on the device.
pub struct DeviceRows<'a> {
    /// Retrieval's top-N output: `queries x per_query` (score, index) pairs.
    pub hits: &'a wgpu::Buffer,
    pub per_query: usize,
    /// The map's raw descriptors, `map_rows` rows of D floats.
    pub map: &'a wgpu::Buffer,
    pub map_rows: usize,
    /// The queries' raw descriptors, one row of `query_stride` floats each
    /// (D of them used).
    pub queries: &'a wgpu::Buffer,
    pub query_stride: usize,
}

impl Head {
    pub fn new(gpu: Arc<Gpu>, weights: &HeadWeights) -> Result<Self> {
        let [fc_i, fc_out] = weights.layers();
        Ok(Head {
            conv: ConvKernel::new(&gpu),
            fc_i: ConvLayer::upload(&gpu, "head.fc_i", fc_i)?,
            fc_out: ConvLayer::upload(&gpu, "head.fc_t+fc_r", fc_out)?,
            descriptor_len: weights.descriptor_len,
            gather: gpu.pipeline(&gpu.shader("head_input.wgsl", &gather_source()), "gather_pairs"),
            plan: None,
            gpu,
        })
    }

    pub fn descriptor_len(&self) -> usize {
        self.descriptor_len
    }

    /// Raw outputs `[t; 3, q; 4]` for `pairs` rows of `[map descriptor,
    /// query descriptor]` (each row 2D floats), all in one submission.
    pub fn predict_raw(&mut self, rows: &[f32], pairs: usize) -> Result<Vec<[f32; 7]>> {
        let width = 2 * self.descriptor_len;
        if rows.len() != pairs * width || pairs == 0 {
            return Err(Error::Invalid(format!("head input holds {} floats, expected {pairs} pairs x {width}", rows.len())));
        }
        self.ensure_plan(pairs)?;
        let plan = &self.plan.as_ref().expect("ensure_plan built it").1;
        let shape = plan.input_shape;
        // Rows of features are an NCHW batch of 1x1 images as they stand.
        let padded = crate::gpu::nchw_to_nhwc4(rows, shape);
        self.gpu.queue.write_buffer(&plan.input, 0, bytemuck::cast_slice(&padded));
        let bytes = (pairs * 8 * 4) as u64;
        submit(&self.gpu, &plan.dispatches, |enc| enc.copy_buffer_to_buffer(&plan.output, 0, &plan.readback, 0, bytes));
        Ok(raw_outputs(&self.gpu.read_f32(&plan.readback, pairs * 8)?))
    }

    /// Records the head on every retrieved pair without leaving the device:
    /// the pairs' rows gathered from `rows` (a "no hit" slot gives zeros),
    /// then both layers. Returns the dispatches and the output buffer,
    /// `queries x per_query` pixels of 8 floats (`[t; 3, q; 4]`, padding),
    /// for [`raw_outputs`].
    pub fn record_from_hits(&mut self, rows: DeviceRows<'_>, queries: usize) -> Result<(Vec<Dispatch>, &wgpu::Buffer)> {
        let d = self.descriptor_len;
        let pairs = queries * rows.per_query;
        if pairs == 0 || pairs > crate::gpu::MAX_WORKGROUPS_PER_DIM as usize || rows.query_stride < d {
            return Err(Error::Invalid(format!("{pairs} head pairs with {}-float query rows", rows.query_stride)));
        }
        self.ensure_plan(pairs)?;
        let plan = &self.plan.as_ref().expect("ensure_plan built it").1;
        let out_c4 = plan.input_shape.c4();
        let params = GatherParams {
            pairs: pairs as u32,
            per_query: rows.per_query as u32,
            dim: d as u32,
            map_rows: rows.map_rows as u32,
            query_stride: rows.query_stride as u32,
            out_c4: out_c4 as u32,
            _pad: [0; 2],
        };
        let uniform = self.gpu.uniform("gather params", &params);
        let bind_group = bind_buffers(&self.gpu, &self.gather, &[rows.hits, rows.map, rows.queries, &plan.input, &uniform]);
        let gather = Dispatch {
            pipeline: self.gather.clone(),
            bind_group,
            workgroups: [(out_c4 as u32).div_ceil(GATHER_WORKGROUP), pairs as u32, 1],
        };
        let mut dispatches = vec![gather];
        dispatches.extend(plan.dispatches.iter().cloned());
        Ok((dispatches, &plan.output))
    }

    /// Relative poses of the query against each map descriptor.
    pub fn predict(&mut self, map_descriptors: &[&[f32]], query: &[f32]) -> Result<Vec<RelativePose>> {
        let d = self.descriptor_len;
        if query.len() != d || map_descriptors.iter().any(|m| m.len() != d) {
            return Err(Error::Invalid(format!("head expects {d}-d descriptors")));
        }
        let rows: Vec<f32> = map_descriptors.iter().flat_map(|m| m.iter().chain(query).copied()).collect();
        Ok(self.predict_raw(&rows, map_descriptors.len())?.iter().map(RelativePose::from_raw).collect())
    }

    /// Builds the plan for `pairs` pairs where the last one was for another count.
    fn ensure_plan(&mut self, pairs: usize) -> Result<()> {
        if self.plan.as_ref().map(|p| p.0) != Some(pairs) {
            self.plan = Some((pairs, self.build_plan(pairs)?));
        }
        Ok(())
    }

    fn build_plan(&self, pairs: usize) -> Result<HeadPlan> {
        let gpu = &self.gpu;
        let input_shape = ActivationShape { n: pairs, h: 1, w: 1, c: 2 * self.descriptor_len };
        let hidden_shape = ActivationShape { c: self.fc_i.geometry.out_channels, ..input_shape };
        let out_shape = ActivationShape { c: 7, ..input_shape };
        let input = gpu.storage("head input", input_shape.bytes())?;
        let hidden = gpu.storage("head hidden", hidden_shape.bytes())?;
        let output = gpu.storage("head output", out_shape.bytes())?;
        let relu = Epilogue { relu: true, residual: None };
        let plain = Epilogue { relu: false, residual: None };
        let (d1, _) = self.conv.dispatch(gpu, &self.fc_i, (&input, input_shape), &hidden, relu)?;
        let (d2, _) = self.conv.dispatch(gpu, &self.fc_out, (&hidden, hidden_shape), &output, plain)?;
        let readback = gpu.readback_buffer(out_shape.bytes());
        Ok(HeadPlan { input, input_shape, output, readback, dispatches: vec![d1, d2], _hidden: hidden })
    }
}

/// The head's output pixels (8 floats each, as read back) as raw 7-vectors.
pub fn raw_outputs(pixels: &[f32]) -> Vec<[f32; 7]> {
    pixels.chunks_exact(8).map(|c| [c[0], c[1], c[2], c[3], c[4], c[5], c[6]]).collect()
}
