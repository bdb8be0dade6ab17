//! Deterministic stand-in weights for a torchvision ResNet, generated the same
//! way, bit for bit, by `weights-tools/make_fixtures.py`. They let the parity
//! tests run the real network against torchvision without shipping 87 MB of
//! weights or torch in CI.
//!
//! Each tensor has its own splitmix64 stream seeded with
//! `seed ^ fnv1a64(name)`; a value is `u * scale + offset` in f32, where
//! `u = (next >> 40) * 2^-23 - 1` is exact in f32, and `scale` and `offset`
//! are f64 values rounded to f32. Values are laid out in C order of PyTorch's
//! shape.

use super::tensor::{HostTensor, TensorMap};
use crate::hash::fnv1a64;
use crate::rng::SplitMix64;

/// `len` values `u * scale + offset` from the tensor's own stream.
pub fn tensor_values(seed: u64, name: &str, len: usize, scale: f64, offset: f64) -> Vec<f32> {
    let mut rng = SplitMix64(seed ^ fnv1a64(name.as_bytes()));
    let (scale, offset) = (scale as f32, offset as f32);
    (0..len).map(|_| rng.next_signed_unit() * scale + offset).collect()
}

/// Which BatchNorm a tensor belongs to decides its statistics: the last one of
/// a residual branch (`bn2`) is damped so the residual stream stays O(1)
/// through 16 blocks, as trained networks keep it.
fn insert_bn(map: &mut TensorMap, seed: u64, name: &str, channels: usize, damped: bool) {
    let gamma = if damped { (0.1, 0.3) } else { (0.25, 1.0) };
    let specs = [("weight", gamma), ("bias", (0.1, 0.0)), ("running_mean", (0.1, 0.0)), ("running_var", (0.25, 1.0))];
    for (field, (scale, offset)) in specs {
        let key = format!("{name}.{field}");
        let data = tensor_values(seed, &key, channels, scale, offset);
        map.insert(key, HostTensor { shape: vec![channels], data });
    }
}

/// Conv weights with the variance of Kaiming initialisation (uniform with
/// bound sqrt(6 / fan_in)).
fn insert_conv(map: &mut TensorMap, seed: u64, name: &str, out_c: usize, in_c: usize, k: usize) {
    let key = format!("{name}.weight");
    let fan_in = (in_c * k * k) as f64;
    let data = tensor_values(seed, &key, out_c * in_c * k * k, (6.0 / fan_in).sqrt(), 0.0);
    map.insert(key, HostTensor { shape: vec![out_c, in_c, k, k], data });
}

/// Block counts of torchvision's BasicBlock ResNets.
pub fn block_counts(arch: &str) -> Option<[usize; 4]> {
    match arch {
        "resnet18" => Some([2, 2, 2, 2]),
        "resnet34" => Some([3, 4, 6, 3]),
        _ => None,
    }
}

/// A full torchvision-named state dict (without `fc`) for `resnet18` or
/// `resnet34`.
pub fn resnet_state_dict(blocks: [usize; 4], seed: u64) -> TensorMap {
    let mut map = TensorMap::new();
    insert_conv(&mut map, seed, "conv1", 64, 3, 7);
    insert_bn(&mut map, seed, "bn1", 64, false);
    let mut in_c = 64;
    for (stage, &count) in blocks.iter().enumerate() {
        let width = 64 << stage;
        for b in 0..count {
            let p = format!("layer{}.{b}", stage + 1);
            let block_in = if b == 0 { in_c } else { width };
            insert_conv(&mut map, seed, &format!("{p}.conv1"), width, block_in, 3);
            insert_bn(&mut map, seed, &format!("{p}.bn1"), width, false);
            insert_conv(&mut map, seed, &format!("{p}.conv2"), width, width, 3);
            insert_bn(&mut map, seed, &format!("{p}.bn2"), width, true);
            if b == 0 && stage > 0 {
                insert_conv(&mut map, seed, &format!("{p}.downsample.0"), width, block_in, 1);
                insert_bn(&mut map, seed, &format!("{p}.downsample.1"), width, false);
            }
        }
        in_c = width;
    }
    map
}

/// A head state dict (`head.fc_i`, `head.bn_i`, `head.fc_t`, `head.fc_r`) for
/// `descriptor_len`-d descriptors and `hidden` units, Kaiming-scaled.
pub fn head_state_dict(descriptor_len: usize, hidden: usize, seed: u64) -> TensorMap {
    let mut map = TensorMap::new();
    let dense = |map: &mut TensorMap, name: &str, out: usize, inp: usize| {
        let key = format!("{name}.weight");
        let data = tensor_values(seed, &key, out * inp, (6.0 / inp as f64).sqrt(), 0.0);
        map.insert(key, HostTensor { shape: vec![out, inp], data });
        let key = format!("{name}.bias");
        let data = tensor_values(seed, &key, out, 0.1, 0.0);
        map.insert(key, HostTensor { shape: vec![out], data });
    };
    dense(&mut map, "head.fc_i", hidden, 2 * descriptor_len);
    dense(&mut map, "head.fc_t", 3, hidden);
    dense(&mut map, "head.fc_r", 4, hidden);
    insert_bn(&mut map, seed, "head.bn_i", hidden, false);
    map
}
