//! The backbone's weights: a torchvision BasicBlock ResNet state dict,
//! BatchNorm folded and laid out for the conv kernels.

use super::tensor::{fold_batchnorm, shape_of, take, TensorMap};
use crate::error::{Error, Result};
use crate::gpu::conv::{ConvGeometry, ConvHost};

/// A convolution `prefix` (no bias) followed by BatchNorm `bn`, folded:
/// [`fold_batchnorm`] with a zero bias.
pub fn conv_bn(map: &TensorMap, conv: &str, bn: &str, stride: usize, pad: usize) -> Result<ConvHost> {
    let wname = format!("{conv}.weight");
    let shape = shape_of(map, &wname)?;
    if shape.len() != 4 || shape[2] != shape[3] || shape.contains(&0) {
        return Err(Error::tensor(&wname, format!("shape {shape:?} is not a square [out, in, k, k] kernel")));
    }
    let (co, ci, k) = (shape[0], shape[1], shape[2]);
    let mut folded = take(map, &wname, &[co, ci, k, k])?;
    let mut bias = vec![0.0; co];
    fold_batchnorm(map, bn, &mut folded, &mut bias)?;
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
            let blocks = crate::par::map(0..count, |b| block(map, stage, b)).into_iter().collect::<Result<Vec<_>>>()?;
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
