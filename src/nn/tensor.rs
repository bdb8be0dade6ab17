//! Host tensors as a state dict holds them, read from safetensors, checked
//! tensor by tensor (presence, shape, dtype, finiteness), and the one
//! BatchNorm folding that the backbone and the head share.

use crate::error::{Error, Result};
use std::collections::HashMap;
use std::path::Path;

/// A host tensor, converted to f32.
#[derive(Clone, Debug)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Tensors by name, as a state dict holds them.
pub type TensorMap = HashMap<String, HostTensor>;

/// String metadata of a safetensors file (`__metadata__`).
pub type Metadata = HashMap<String, String>;

/// BatchNorm's epsilon in torchvision's ResNet (and in the trainer's head).
pub const BN_EPS: f32 = 1e-5;

/// Every tensor of a safetensors file and its metadata, from one read.
/// f32, f16 and bf16 become f32; other dtypes are an error naming the
/// tensor; errors name the file.
pub fn read_safetensors(path: &Path) -> Result<(TensorMap, Metadata)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_safetensors(&bytes).map_err(|e| match e {
        Error::Invalid(reason) => Error::WeightsFile { path: path.to_path_buf(), reason },
        other => other,
    })
}

/// As [`read_safetensors`], from bytes in memory.
pub fn parse_safetensors(bytes: &[u8]) -> Result<(TensorMap, Metadata)> {
    let invalid = |e: safetensors::SafeTensorError| Error::Invalid(format!("not a valid safetensors file ({e})"));
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).map_err(invalid)?;
    let file = safetensors::SafeTensors::deserialize(bytes).map_err(invalid)?;
    let mut map = TensorMap::new();
    for (name, view) in file.tensors() {
        let data = to_f32(&name, view.dtype(), view.data())?;
        map.insert(name, HostTensor { shape: view.shape().to_vec(), data });
    }
    Ok((map, header.metadata().clone().unwrap_or_default()))
}

fn to_f32(name: &str, dtype: safetensors::Dtype, raw: &[u8]) -> Result<Vec<f32>> {
    use safetensors::Dtype;
    let words = |n: usize| raw.chunks_exact(n);
    Ok(match dtype {
        Dtype::F32 => words(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
        Dtype::F16 => words(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
        Dtype::BF16 => words(2).map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
        Dtype::I64 | Dtype::I32 if name.ends_with("num_batches_tracked") => Vec::new(),
        other => return Err(Error::tensor(name, format!("dtype {other:?} is not supported (use f32, f16 or bf16)"))),
    })
}

/// Takes a tensor that must exist with the given shape and only finite values.
pub fn take(map: &TensorMap, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
    let t = map.get(name).ok_or_else(|| Error::tensor(name, "missing"))?;
    if t.shape != shape {
        return Err(Error::tensor(name, format!("shape {:?}, expected {:?}", t.shape, shape)));
    }
    if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
        return Err(Error::tensor(name, format!("holds a non-finite value ({}) at flat index {i}", t.data[i])));
    }
    Ok(t.data.clone())
}

/// Shape of a tensor that must exist.
pub fn shape_of<'a>(map: &'a TensorMap, name: &str) -> Result<&'a [usize]> {
    map.get(name).map(|t| t.shape.as_slice()).ok_or_else(|| Error::tensor(name, "missing"))
}

/// BatchNorm `bn` (inference statistics) folded into the affine map before
/// it: a layer `y = W x + b` followed by BN becomes `y = (s W) x + b'` with
/// `s = gamma / sqrt(var + eps)` and `b' = (b - mean) s + beta`, evaluated
/// in that order so that folded weights (and the fingerprints maps record)
/// stay bit for bit what they were. `weights` is row-major with one row of
/// `weights.len() / channels` per output channel.
pub fn fold_batchnorm(map: &TensorMap, bn: &str, weights: &mut [f32], bias: &mut [f32]) -> Result<()> {
    let channels = bias.len();
    let gamma = take(map, &format!("{bn}.weight"), &[channels])?;
    let beta = take(map, &format!("{bn}.bias"), &[channels])?;
    let mean = take(map, &format!("{bn}.running_mean"), &[channels])?;
    let var = take(map, &format!("{bn}.running_var"), &[channels])?;
    if let Some(i) = var.iter().position(|&v| v < 0.0) {
        return Err(Error::tensor(&format!("{bn}.running_var"), format!("negative variance at index {i}")));
    }
    let per_out = weights.len() / channels.max(1);
    for o in 0..channels {
        let scale = gamma[o] / (var[o] + BN_EPS).sqrt();
        weights[o * per_out..(o + 1) * per_out].iter_mut().for_each(|w| *w *= scale);
        bias[o] = (bias[o] - mean[o]) * scale + beta[o];
    }
    Ok(())
}
