//! The relative-pose head shader against a CPU reference (f64), on sizes
//! that are not multiples of the kernel's tiles.

mod common;

use common::*;
use pairloc::nn::head::{Head, RelativePose};
use pairloc::nn::head_weights::HeadWeights;
use pairloc::nn::synthetic::head_state_dict;
use pairloc::rng::SplitMix64;
use pairloc::nn::tensor::TensorMap;

/// f32 accumulation over up to 1024 + hidden terms against f64.
const HEAD_MAX_REL: f32 = 1e-5;

fn get<'a>(map: &'a TensorMap, name: &str) -> &'a [f32] {
    &map[name].data
}

/// Linear -> BatchNorm -> ReLU -> (Linear t, Linear r), as PyTorch computes it.
fn reference(map: &TensorMap, row: &[f32], hidden: usize) -> [f32; 7] {
    let inputs = row.len();
    let (w, b) = (get(map, "head.fc_i.weight"), get(map, "head.fc_i.bias"));
    let (g, beta, mean, var) = (
        get(map, "head.bn_i.weight"),
        get(map, "head.bn_i.bias"),
        get(map, "head.bn_i.running_mean"),
        get(map, "head.bn_i.running_var"),
    );
    let h: Vec<f64> = (0..hidden)
        .map(|o| {
            let z = b[o] as f64 + (0..inputs).map(|i| w[o * inputs + i] as f64 * row[i] as f64).sum::<f64>();
            let bn = (z - mean[o] as f64) / (var[o] as f64 + 1e-5).sqrt() * g[o] as f64 + beta[o] as f64;
            bn.max(0.0)
        })
        .collect();
    let dense = |name: &str, outs: usize| -> Vec<f64> {
        let (w, b) = (get(map, &format!("{name}.weight")), get(map, &format!("{name}.bias")));
        (0..outs).map(|o| b[o] as f64 + (0..hidden).map(|i| w[o * hidden + i] as f64 * h[i]).sum::<f64>()).collect()
    };
    let (t, r) = (dense("head.fc_t", 3), dense("head.fc_r", 4));
    [t[0], t[1], t[2], r[0], r[1], r[2], r[3]].map(|v| v as f32)
}

fn check(descriptor_len: usize, hidden: usize, pairs: usize) {
    let map = head_state_dict(descriptor_len, hidden, 11);
    let weights = HeadWeights::from_tensors(&map).unwrap();
    let mut head = Head::new(gpu(), &weights).unwrap();
    let mut rng = SplitMix64(5);
    let rows: Vec<f32> = (0..pairs * 2 * descriptor_len).map(|_| rng.next_signed_unit().abs() * 3.0).collect();
    let got = head.predict_raw(&rows, pairs).unwrap();
    let expected: Vec<[f32; 7]> = rows.chunks(2 * descriptor_len).map(|r| reference(&map, r, hidden)).collect();
    let (g, e): (Vec<f32>, Vec<f32>) = (got.iter().flatten().copied().collect(), expected.iter().flatten().copied().collect());
    let err = max_rel_err(&g, &e);
    assert!(err <= HEAD_MAX_REL, "D={descriptor_len} hidden={hidden} pairs={pairs}: max rel err {err:.3e}");
}

#[test]
fn head_matches_reference_at_paper_size() {
    check(512, 1024, 5);
}

#[test]
fn head_matches_reference_on_odd_sizes() {
    check(70, 100, 7);
    check(33, 13, 30);
}

#[test]
fn predictions_are_unit_with_non_negative_w() {
    let p = RelativePose::from_raw(&[3.0, 0.0, 4.0, -2.0, 0.0, 0.0, 0.0]);
    assert!((p.translation - pairloc::geometry::Vec3::new(0.6, 0.0, 0.8)).norm() < 1e-12);
    assert_eq!(pairloc::geometry::quat_to_wxyz(&p.rotation), [1.0, 0.0, 0.0, 0.0]);
    let q = p.rotation.quaternion();
    assert!(q.w >= 0.0 && (q.norm() - 1.0).abs() < 1e-12);
}

#[test]
fn head_weights_are_checked() {
    let mut map = head_state_dict(16, 8, 1);
    map.remove("head.fc_r.bias");
    let msg = HeadWeights::from_tensors(&map).unwrap_err().to_string();
    assert!(msg.contains("head.fc_r.bias"), "{msg}");
    let mut map = head_state_dict(16, 8, 1);
    map.get_mut("head.fc_t.weight").unwrap().shape = vec![3, 9];
    let msg = HeadWeights::from_tensors(&map).unwrap_err().to_string();
    assert!(msg.contains("head.fc_t.weight") && msg.contains("[3, 9]"), "{msg}");
}
