//! The relative-pose head's weights: `FC_i` (2D -> hidden, optional
//! BatchNorm folded at load), then `FC_t` (-> 3) and `FC_r` (-> 4), joined
//! into one 7-output layer, laid out for the conv kernel that runs them.
//!
//! Weight names (safetensors, in the backbone's file or their own):
//! `head.fc_i.weight [hidden, 2D]`, `head.fc_i.bias [hidden]`, optional
//! `head.bn_i.{weight,bias,running_mean,running_var} [hidden]`,
//! `head.fc_t.weight [3, hidden]`, `head.fc_t.bias [3]`,
//! `head.fc_r.weight [4, hidden]`, `head.fc_r.bias [4]`.

use super::tensor::{fold_batchnorm, shape_of, take, TensorMap};
use crate::error::{Error, Result};
use crate::gpu::conv::{ConvGeometry, ConvHost};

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
            fold_batchnorm(map, &name("bn_i"), &mut w, &mut b)?;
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

