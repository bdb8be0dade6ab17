//! A model as the pipeline uses it: the backbone, the relative-pose head
//! where the file has one, the metadata the trainer wrote and the
//! fingerprint maps record, all from one read of the file. This is the only
//! module that knows all of them.

use super::head_weights::HeadWeights;
use super::preprocess::Preprocess;
use super::synthetic;
use super::tensor::{parse_safetensors, read_safetensors, Metadata, TensorMap};
use super::weights::BackboneWeights;
use crate::error::{Error, Result};
use crate::gpu::conv::ConvHost;
use crate::hash::hash64;
use std::path::Path;

/// Prefix of a weights argument that asks for the deterministic synthetic
/// weights instead of a file: `synthetic:resnet34` or `synthetic:resnet18:SEED`.
pub const SYNTHETIC_PREFIX: &str = "synthetic:";

/// Seed of `synthetic:ARCH` without one (the parity fixtures' seed).
const DEFAULT_SYNTHETIC_SEED: u64 = 7;

/// Width of the synthetic head's hidden layer (the paper's FC_i).
const SYNTHETIC_HEAD_HIDDEN: usize = 1024;

/// A loaded model.
#[derive(Clone, Debug)]
pub struct Model {
    pub backbone: BackboneWeights,
    pub head: Option<HeadWeights>,
    /// The preprocessing the file asks for (`pairloc.resize`, `pairloc.crop`,
    /// written by `weights-tools/train.py`).
    pub preprocess: Option<Preprocess>,
    /// The scenes the model was trained on (`pairloc.train_scenes`, comma
    /// separated); scenes outside it test generalisation.
    pub train_scenes: Option<Vec<String>>,
    /// [`fingerprint`] of the weights as loaded.
    pub fingerprint: String,
}

impl Model {
    /// From a safetensors path, or a `synthetic:ARCH[:SEED]` spec (random but
    /// deterministic weights, with a synthetic head: right for timing and for
    /// trying the pipeline, meaningless as descriptors).
    pub fn load(spec: &str) -> Result<Self> {
        let (map, metadata) = read_spec(spec)?;
        Self::from_tensors(spec, &map, &metadata)
    }

    /// From the bytes of a safetensors file (a browser's download or file
    /// input); `name` names it in errors.
    pub fn from_safetensors_bytes(name: &str, bytes: &[u8]) -> Result<Self> {
        let (map, metadata) = parse_safetensors(bytes).map_err(|e| match e {
            Error::Invalid(reason) => Error::WeightsFile { path: name.into(), reason },
            other => other,
        })?;
        Self::from_tensors(name, &map, &metadata)
    }

    fn from_tensors(spec: &str, map: &TensorMap, metadata: &Metadata) -> Result<Self> {
        let backbone = BackboneWeights::from_tensors(map).map_err(|e| in_file(spec, e))?;
        let head = if HeadWeights::present(map) { Some(HeadWeights::from_tensors(map).map_err(|e| in_file(spec, e))?) } else { None };
        let fingerprint = fingerprint(&backbone, head.as_ref());
        Ok(Model { backbone, head, preprocess: preprocess_of(metadata), train_scenes: train_scenes_of(metadata), fingerprint })
    }

    /// The file's preprocessing, each size overridable, else the default.
    pub fn preprocess_or(&self, resize: Option<usize>, crop: Option<usize>) -> Preprocess {
        let preferred = self.preprocess.unwrap_or_default();
        Preprocess { resize: resize.unwrap_or(preferred.resize), crop: crop.unwrap_or(preferred.crop) }
    }

    /// The head, or an error naming the model (`spec`) that has none.
    pub fn require_head(&self, spec: &str) -> Result<&HeadWeights> {
        self.head.as_ref().ok_or_else(|| Error::Invalid(format!("{spec}: no relative-pose head (head.* tensors)")))
    }
}

/// The backbone alone, for callers that only encode.
pub fn load_backbone(spec: &str) -> Result<BackboneWeights> {
    Model::load(spec).map(|m| m.backbone)
}

fn preprocess_of(meta: &Metadata) -> Option<Preprocess> {
    let get = |k: &str| meta.get(k)?.parse::<usize>().ok();
    Some(Preprocess { resize: get("pairloc.resize")?, crop: get("pairloc.crop")? })
}

fn train_scenes_of(meta: &Metadata) -> Option<Vec<String>> {
    let list = meta.get("pairloc.train_scenes")?;
    Some(list.split(',').map(str::trim).filter(|s| !s.is_empty()).map(String::from).collect())
}

fn in_file(spec: &str, e: Error) -> Error {
    match e {
        Error::Tensor { name, reason } if !spec.starts_with(SYNTHETIC_PREFIX) => {
            Error::WeightsFile { path: spec.into(), reason: format!("tensor `{name}`: {reason}") }
        }
        other => other,
    }
}

fn read_spec(spec: &str) -> Result<(TensorMap, Metadata)> {
    let Some(rest) = spec.strip_prefix(SYNTHETIC_PREFIX) else {
        return read_safetensors(Path::new(spec));
    };
    let mut parts = rest.split(':');
    let arch = parts.next().unwrap_or("");
    let blocks = synthetic::block_counts(arch)
        .ok_or_else(|| Error::Invalid(format!("unknown synthetic architecture {arch:?} (resnet18 or resnet34)")))?;
    let seed = match parts.next() {
        Some(s) => s.parse::<u64>().map_err(|_| Error::Invalid(format!("bad synthetic seed {s:?}")))?,
        None => DEFAULT_SYNTHETIC_SEED,
    };
    let mut map = synthetic::resnet_state_dict(blocks, seed);
    map.extend(synthetic::head_state_dict(512, SYNTHETIC_HEAD_HIDDEN, seed));
    Ok((map, Metadata::new()))
}

/// A stable fingerprint of a model as loaded (BatchNorm folded): the hash of
/// every layer's weights and biases in order, as 16 hex digits. Maps record
/// it and refuse other weights.
pub fn fingerprint(backbone: &BackboneWeights, head: Option<&HeadWeights>) -> String {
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
        combined.extend(hash64(bytemuck::cast_slice(&l.weights)).to_le_bytes());
        combined.extend(hash64(bytemuck::cast_slice(&l.bias)).to_le_bytes());
    }
    format!("{:016x}", hash64(&combined))
}
