//! The relative-pose head: for (map image, query) descriptor pairs,
//! concatenated map first, `FC_i` (2D -> hidden, optional BatchNorm folded at
//! load, ReLU), then `FC_t` (-> 3) and `FC_r` (-> 4), in WGSL. The fully
//! connected layers run as 1x1 convolutions over a batch of 1x1 "images" (one
//! per pair) through the same implicit-GEMM kernel as the backbone; `FC_t`
//! and `FC_r` are one 7-output layer.
//!
//! Weight names (safetensors, in the backbone's file or their own):
//! `head.fc_i.weight [hidden, 2D]`, `head.fc_i.bias [hidden]`, optional
//! `head.bn_i.{weight,bias,running_mean,running_var} [hidden]`,
//! `head.fc_t.weight [3, hidden]`, `head.fc_t.bias [3]`,
//! `head.fc_r.weight [4, hidden]`, `head.fc_r.bias [4]`.

use super::weights::{shape_of, take, TensorMap, BN_EPS};
use crate::error::{Error, Result};
use crate::geometry::{Rot, Vec3};
use crate::gpu::conv::{ConvGeometry, ConvHost, ConvKernel, ConvLayer, Epilogue};
use crate::gpu::{submit, ActivationShape, Gpu};
use nalgebra::{Quaternion, UnitQuaternion};
use std::sync::Arc;

pub const HEAD_PREFIX: &str = "head";

/// The head's weights, BatchNorm folded, laid out for the conv kernel.
#[derive(Clone, Debug)]
pub struct HeadWeights {
    pub descriptor_len: usize,
    pub hidden: usize,
    fc_i: ConvHost,
    fc_out: ConvHost,
}

impl HeadWeights {
    /// Whether a state dict holds a head.
    pub fn present(map: &TensorMap) -> bool {
        map.contains_key(&format!("{HEAD_PREFIX}.fc_i.weight"))
    }

    /// `FC_i` (BN folded) and the joint `FC_t`/`FC_r` layer.
    pub fn layers(&self) -> [&ConvHost; 2] {
        [&self.fc_i, &self.fc_out]
    }

    pub fn from_tensors(map: &TensorMap) -> Result<Self> {
        let name = |s: &str| format!("{HEAD_PREFIX}.{s}");
        let shape = shape_of(map, &name("fc_i.weight"))?.to_vec();
        if shape.len() != 2 || shape[1] % 2 != 0 || shape[0] == 0 || shape[1] == 0 {
            return Err(Error::tensor(&name("fc_i.weight"), format!("shape {shape:?}, expected [hidden, 2 x descriptor]")));
        }
        let (hidden, inputs) = (shape[0], shape[1]);
        let mut w = take(map, &name("fc_i.weight"), &[hidden, inputs])?;
        let mut b = take(map, &name("fc_i.bias"), &[hidden])?;
        if map.contains_key(&name("bn_i.weight")) {
            let gamma = take(map, &name("bn_i.weight"), &[hidden])?;
            let beta = take(map, &name("bn_i.bias"), &[hidden])?;
            let mean = take(map, &name("bn_i.running_mean"), &[hidden])?;
            let var = take(map, &name("bn_i.running_var"), &[hidden])?;
            for o in 0..hidden {
                let scale = gamma[o] / (var[o] + BN_EPS).sqrt();
                w[o * inputs..(o + 1) * inputs].iter_mut().for_each(|v| *v *= scale);
                b[o] = (b[o] - mean[o]) * scale + beta[o];
            }
        }
        let mut out_w = take(map, &name("fc_t.weight"), &[3, hidden])?;
        out_w.extend(take(map, &name("fc_r.weight"), &[4, hidden])?);
        let mut out_b = take(map, &name("fc_t.bias"), &[3])?;
        out_b.extend(take(map, &name("fc_r.bias"), &[4])?);
        let dense = |i: usize, o: usize| ConvGeometry { in_channels: i, out_channels: o, kernel: 1, stride: 1, pad: 0 };
        Ok(HeadWeights {
            descriptor_len: inputs / 2,
            hidden,
            fc_i: ConvHost::from_oihw(dense(inputs, hidden), &w, &b),
            fc_out: ConvHost::from_oihw(dense(hidden, 7), &out_w, &out_b),
        })
    }
}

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
    plan: Option<(usize, HeadPlan)>,
}

impl Head {
    pub fn new(gpu: Arc<Gpu>, weights: &HeadWeights) -> Result<Self> {
        Ok(Head {
            conv: ConvKernel::new(&gpu),
            fc_i: ConvLayer::upload(&gpu, "head.fc_i", &weights.fc_i)?,
            fc_out: ConvLayer::upload(&gpu, "head.fc_t+fc_r", &weights.fc_out)?,
            descriptor_len: weights.descriptor_len,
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
        if self.plan.as_ref().map(|p| p.0) != Some(pairs) {
            self.plan = Some((pairs, self.build_plan(pairs)?));
        }
        let plan = &self.plan.as_ref().expect("plan built above").1;
        let shape = plan.input_shape;
        // Rows of features are an NCHW batch of 1x1 images as they stand.
        let padded = crate::gpu::nchw_to_nhwc4(rows, shape);
        self.gpu.queue.write_buffer(&plan.input, 0, bytemuck::cast_slice(&padded));
        let bytes = (pairs * 8 * 4) as u64;
        submit(&self.gpu, &plan.dispatches, |enc| enc.copy_buffer_to_buffer(&plan.output, 0, &plan.readback, 0, bytes));
        let out = self.gpu.read_f32(&plan.readback, pairs * 8)?;
        Ok(out.chunks(8).map(|c| [c[0], c[1], c[2], c[3], c[4], c[5], c[6]]).collect())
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
