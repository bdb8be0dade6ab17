//! Weight files: safetensors with torchvision's key names, checked tensor by
//! tensor (presence, shape, dtype, finiteness) and folded for inference.

use crate::error::{Error, Result};
use crate::gpu::conv::{ConvGeometry, ConvHost};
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

/// BatchNorm's epsilon in torchvision's ResNet.
pub const BN_EPS: f32 = 1e-5;

/// Reads every tensor of a safetensors file, converting f32, f16 and bf16 to
/// f32. Other dtypes are an error naming the tensor.
pub fn read_safetensors(path: &Path) -> Result<TensorMap> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_safetensors(&bytes).map_err(|e| match e {
        Error::Invalid(reason) => Error::WeightsFile { path: path.to_path_buf(), reason },
        other => other,
    })
}

/// The string metadata of a safetensors model file (`__metadata__`), read
/// from its header only; `None` for synthetic weights or an unreadable file
/// (loading the weights reports those errors).
fn model_metadata(spec: &str) -> Option<serde_json::Map<String, serde_json::Value>> {
    if spec.starts_with(SYNTHETIC_PREFIX) {
        return None;
    }
    let mut f = std::fs::File::open(spec).ok()?;
    let mut len = [0u8; 8];
    std::io::Read::read_exact(&mut f, &mut len).ok()?;
    let n = u64::from_le_bytes(len).min(100 << 20) as usize;
    let mut header = vec![0u8; n];
    std::io::Read::read_exact(&mut f, &mut header).ok()?;
    let json: serde_json::Value = serde_json::from_slice(&header).ok()?;
    json.get("__metadata__")?.as_object().cloned()
}

/// The preprocessing a model file asks for in its metadata
/// (`pairloc.resize`, `pairloc.crop`, written by `weights-tools/train.py`).
pub fn preferred_preprocess(spec: &str) -> Option<super::preprocess::Preprocess> {
    let meta = model_metadata(spec)?;
    let get = |k: &str| meta.get(k)?.as_str()?.parse::<usize>().ok();
    Some(super::preprocess::Preprocess { resize: get("pairloc.resize")?, crop: get("pairloc.crop")? })
}

/// The scenes a model was trained on (`pairloc.train_scenes`, comma
/// separated), when its file says; scenes outside it test generalisation.
pub fn trained_scenes(spec: &str) -> Option<Vec<String>> {
    let meta = model_metadata(spec)?;
    let list = meta.get("pairloc.train_scenes")?.as_str()?;
    Some(list.split(',').map(str::trim).filter(|s| !s.is_empty()).map(String::from).collect())
}

/// As [`read_safetensors`], from bytes in memory.
pub fn parse_safetensors(bytes: &[u8]) -> Result<TensorMap> {
    let file = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| Error::Invalid(format!("not a valid safetensors file ({e})")))?;
    let mut map = TensorMap::new();
    for (name, view) in file.tensors() {
        let data = to_f32(&name, view.dtype(), view.data())?;
        map.insert(name, HostTensor { shape: view.shape().to_vec(), data });
    }
    Ok(map)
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

/// A convolution `prefix` (no bias) followed by BatchNorm `bn`, folded:
/// `w' = w * gamma / sqrt(var + eps)`, `b' = beta - mean * gamma / sqrt(var + eps)`.
pub fn conv_bn(map: &TensorMap, conv: &str, bn: &str, stride: usize, pad: usize) -> Result<ConvHost> {
    let wname = format!("{conv}.weight");
    let shape = shape_of(map, &wname)?;
    if shape.len() != 4 || shape[2] != shape[3] || shape.contains(&0) {
        return Err(Error::tensor(&wname, format!("shape {shape:?} is not a square [out, in, k, k] kernel")));
    }
    let (co, ci, k) = (shape[0], shape[1], shape[2]);
    let w = take(map, &wname, &[co, ci, k, k])?;
    let gamma = take(map, &format!("{bn}.weight"), &[co])?;
    let beta = take(map, &format!("{bn}.bias"), &[co])?;
    let mean = take(map, &format!("{bn}.running_mean"), &[co])?;
    let var = take(map, &format!("{bn}.running_var"), &[co])?;
    if let Some(i) = var.iter().position(|&v| v < 0.0) {
        return Err(Error::tensor(&format!("{bn}.running_var"), format!("negative variance at index {i}")));
    }
    let scale: Vec<f32> = gamma.iter().zip(&var).map(|(g, v)| g / (v + BN_EPS).sqrt()).collect();
    let per_out = ci * k * k;
    let folded: Vec<f32> = w.iter().enumerate().map(|(i, &x)| x * scale[i / per_out]).collect();
    let bias: Vec<f32> = (0..co).map(|o| beta[o] - mean[o] * scale[o]).collect();
    let geometry = ConvGeometry { in_channels: ci, out_channels: co, kernel: k, stride, pad };
    Ok(ConvHost::from_oihw(geometry, &folded, &bias))
}

/// One BasicBlock: conv1-bn1-relu, conv2-bn2, plus the shortcut, relu.
#[derive(Clone, Debug)]
pub struct BlockWeights {
    pub conv1: ConvHost,
    pub conv2: ConvHost,
    pub downsample: Option<ConvHost>,
}

/// A torchvision BasicBlock ResNet (resnet18, resnet34) up to global average
/// pooling, BatchNorm folded.
#[derive(Clone, Debug)]
pub struct BackboneWeights {
    pub stem: ConvHost,
    /// `layer1` .. `layer4`, each a list of blocks.
    pub stages: Vec<Vec<BlockWeights>>,
}

impl BackboneWeights {
    pub fn load(path: &Path) -> Result<Self> {
        load_backbone(&path.to_string_lossy())
    }

    /// Builds the backbone from a state dict; the number of blocks per stage
    /// follows from the keys (`layer2.3.conv1.weight` means 4 blocks).
    pub fn from_tensors(map: &TensorMap) -> Result<Self> {
        let stem = conv_bn(map, "conv1", "bn1", 2, 3)?;
        if stem.geometry.kernel != 7 || stem.geometry.in_channels != 3 {
            return Err(Error::tensor("conv1.weight", "expected a 7x7 convolution over 3 (RGB) channels"));
        }
        let mut stages = Vec::new();
        let mut channels = stem.geometry.out_channels;
        for stage in 1..=4 {
            let count = (0..).take_while(|b| map.contains_key(&format!("layer{stage}.{b}.conv1.weight"))).count();
            if count == 0 {
                return Err(Error::tensor(&format!("layer{stage}.0.conv1.weight"), "missing (not a resnet18/34 state dict?)"));
            }
            if map.keys().any(|k| k.starts_with(&format!("layer{stage}.")) && k.contains(".conv3.")) {
                return Err(Error::tensor(&format!("layer{stage}.0.conv3.weight"), "bottleneck blocks (resnet50+) are not supported"));
            }
            // Blocks fold and lay out independently: one thread each.
            let blocks = std::thread::scope(|scope| {
                let handles: Vec<_> = (0..count).map(|b| scope.spawn(move || block(map, stage, b))).collect();
                handles.into_iter().map(|h| h.join().expect("weight folding does not panic")).collect::<Result<Vec<_>>>()
            })?;
            for (b, blk) in blocks.iter().enumerate() {
                check_chain(&format!("layer{stage}.{b}"), channels, &blk.conv1, &blk.conv2, blk.downsample.as_ref())?;
                channels = blk.conv2.geometry.out_channels;
            }
            stages.push(blocks);
        }
        Ok(BackboneWeights { stem, stages })
    }

    /// Width of the descriptor (channels after the last stage).
    pub fn descriptor_len(&self) -> usize {
        self.stages.last().and_then(|s| s.last()).map_or(0, |b| b.conv2.geometry.out_channels)
    }

    /// Block counts per stage: [3, 4, 6, 3] for resnet34.
    pub fn block_counts(&self) -> Vec<usize> {
        self.stages.iter().map(Vec::len).collect()
    }
}

/// Block `b` of `layer{stage}`, folded.
fn block(map: &TensorMap, stage: usize, b: usize) -> Result<BlockWeights> {
    let p = format!("layer{stage}.{b}");
    let stride = if stage > 1 && b == 0 { 2 } else { 1 };
    let conv1 = conv_bn(map, &format!("{p}.conv1"), &format!("{p}.bn1"), stride, 1)?;
    let conv2 = conv_bn(map, &format!("{p}.conv2"), &format!("{p}.bn2"), 1, 1)?;
    let has_shortcut = map.contains_key(&format!("{p}.downsample.0.weight"));
    let needs_shortcut = stride != 1 || conv1.geometry.in_channels != conv2.geometry.out_channels;
    if needs_shortcut && !has_shortcut {
        return Err(Error::tensor(&format!("{p}.downsample.0.weight"), "missing"));
    }
    let downsample = if has_shortcut {
        Some(conv_bn(map, &format!("{p}.downsample.0"), &format!("{p}.downsample.1"), stride, 0)?)
    } else {
        None
    };
    Ok(BlockWeights { conv1, conv2, downsample })
}

fn check_chain(p: &str, channels: usize, conv1: &ConvHost, conv2: &ConvHost, down: Option<&ConvHost>) -> Result<()> {
    let mismatch = |name: &str, got: usize, want: usize| {
        Err(Error::tensor(name, format!("takes {got} input channels, but the layer before gives {want}")))
    };
    if conv1.geometry.in_channels != channels {
        return mismatch(&format!("{p}.conv1.weight"), conv1.geometry.in_channels, channels);
    }
    if conv2.geometry.in_channels != conv1.geometry.out_channels {
        return mismatch(&format!("{p}.conv2.weight"), conv2.geometry.in_channels, conv1.geometry.out_channels);
    }
    if conv1.geometry.kernel != 3 || conv2.geometry.kernel != 3 {
        return Err(Error::tensor(&format!("{p}.conv1.weight"), "BasicBlock convolutions must be 3x3"));
    }
    if let Some(d) = down {
        if d.geometry.in_channels != channels || d.geometry.out_channels != conv2.geometry.out_channels || d.geometry.kernel != 1 {
            return Err(Error::tensor(&format!("{p}.downsample.0.weight"), "must be a 1x1 convolution from the block's input to its output channels"));
        }
    } else if channels != conv2.geometry.out_channels {
        return mismatch(&format!("{p}.downsample.0.weight"), conv2.geometry.out_channels, channels);
    }
    Ok(())
}

/// Prefix of a weights argument that asks for the deterministic synthetic
/// weights instead of a file: `synthetic:resnet34` or `synthetic:resnet18:SEED`.
pub const SYNTHETIC_PREFIX: &str = "synthetic:";

/// Loads a backbone from a safetensors path, or from a `synthetic:ARCH[:SEED]`
/// spec (random but deterministic weights: right for timing and for trying
/// the pipeline, meaningless as descriptors).
pub fn load_backbone(spec: &str) -> Result<BackboneWeights> {
    load_model(spec).map(|(backbone, _)| backbone)
}

/// Backbone and, where the file has `head.*` tensors, the relative-pose head,
/// from one read of the file. `synthetic:` specs come with a synthetic head.
pub fn load_model(spec: &str) -> Result<(BackboneWeights, Option<super::head::HeadWeights>)> {
    use super::head::HeadWeights;
    let map = read_spec(spec)?;
    let backbone = BackboneWeights::from_tensors(&map).map_err(|e| in_file(spec, e))?;
    let head = if HeadWeights::present(&map) { Some(HeadWeights::from_tensors(&map).map_err(|e| in_file(spec, e))?) } else { None };
    Ok((backbone, head))
}

fn in_file(spec: &str, e: Error) -> Error {
    match e {
        Error::Tensor { name, reason } if !spec.starts_with(SYNTHETIC_PREFIX) => {
            Error::WeightsFile { path: spec.into(), reason: format!("tensor `{name}`: {reason}") }
        }
        other => other,
    }
}

fn read_spec(spec: &str) -> Result<TensorMap> {
    match spec.strip_prefix(SYNTHETIC_PREFIX) {
        Some(rest) => {
            let mut parts = rest.split(':');
            let arch = parts.next().unwrap_or("");
            let blocks = super::synthetic::block_counts(arch)
                .ok_or_else(|| Error::Invalid(format!("unknown synthetic architecture {arch:?} (resnet18 or resnet34)")))?;
            let seed = match parts.next() {
                Some(s) => s.parse::<u64>().map_err(|_| Error::Invalid(format!("bad synthetic seed {s:?}")))?,
                None => 7,
            };
            let mut map = super::synthetic::resnet_state_dict(blocks, seed);
            map.extend(super::synthetic::head_state_dict(512, 1024, seed));
            Ok(map)
        }
        None => read_safetensors(Path::new(spec)),
    }
}

/// A stable fingerprint of a model as loaded (BatchNorm folded): the hash of
/// every layer's weights and biases in order, as 16 hex digits. Maps record
/// it and refuse other weights.
pub fn fingerprint(backbone: &BackboneWeights, head: Option<&super::head::HeadWeights>) -> String {
    let mut layers: Vec<&ConvHost> = vec![&backbone.stem];
    for b in backbone.stages.iter().flatten() {
        layers.extend([&b.conv1, &b.conv2]);
        layers.extend(b.downsample.as_ref());
    }
    if let Some(h) = head {
        layers.extend(h.layers());
    }
    let mut combined = Vec::with_capacity(layers.len() * 16);
    for l in layers {
        combined.extend(crate::data::map_file::hash64(bytemuck::cast_slice(&l.weights)).to_le_bytes());
        combined.extend(crate::data::map_file::hash64(bytemuck::cast_slice(&l.bias)).to_le_bytes());
    }
    format!("{:016x}", crate::data::map_file::hash64(&combined))
}
