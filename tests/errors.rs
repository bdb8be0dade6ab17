//! Bad input gives a clear error naming the file or tensor, never a panic.

mod common;

use common::*;
use pairloc::nn::preprocess;
use pairloc::nn::synthetic::resnet_state_dict;
use pairloc::nn::tensor::HostTensor;
use pairloc::nn::model::load_backbone;
use pairloc::nn::weights::BackboneWeights;
use pairloc::Error;
use std::process::Command;

const RESNET34: [usize; 4] = [3, 4, 6, 3];

fn message(e: Error) -> String {
    e.to_string()
}

#[test]
fn truncated_weight_file_names_the_file() {
    let dir = temp_dir("truncated");
    let path = dir.join("w.safetensors");
    write_safetensors(&resnet_state_dict([2, 2, 2, 2], 1), safetensors::Dtype::F32, &path);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let msg = message(load_backbone(path.to_str().unwrap()).unwrap_err());
    assert!(msg.contains("w.safetensors") && msg.contains("not a valid safetensors file"), "{msg}");
}

#[test]
fn missing_tensor_is_named() {
    let mut map = resnet_state_dict(RESNET34, 1);
    map.remove("layer3.2.bn1.running_var");
    let msg = message(BackboneWeights::from_tensors(&map).unwrap_err());
    assert!(msg.contains("layer3.2.bn1.running_var") && msg.contains("missing"), "{msg}");
}

#[test]
fn wrong_shape_is_named() {
    let mut map = resnet_state_dict(RESNET34, 1);
    map.insert("layer2.1.bn2.weight".into(), HostTensor { shape: vec![64], data: vec![1.0; 64] });
    let msg = message(BackboneWeights::from_tensors(&map).unwrap_err());
    assert!(msg.contains("layer2.1.bn2.weight") && msg.contains("[64]") && msg.contains("[128]"), "{msg}");
}

#[test]
fn non_finite_value_is_named() {
    let mut map = resnet_state_dict(RESNET34, 1);
    map.get_mut("layer4.0.conv1.weight").unwrap().data[17] = f32::NAN;
    let msg = message(BackboneWeights::from_tensors(&map).unwrap_err());
    assert!(msg.contains("layer4.0.conv1.weight") && msg.contains("NaN") && msg.contains("17"), "{msg}");
}

#[test]
fn missing_weight_file_names_the_file() {
    let msg = message(load_backbone("/nonexistent/w.safetensors").unwrap_err());
    assert!(msg.contains("/nonexistent/w.safetensors"), "{msg}");
}

#[test]
fn half_precision_files_load_to_the_same_network() {
    let dir = temp_dir("half");
    let map = resnet_state_dict([2, 2, 2, 2], 3);
    let reference = BackboneWeights::from_tensors(&map).unwrap();
    for dtype in [safetensors::Dtype::F32, safetensors::Dtype::F16, safetensors::Dtype::BF16] {
        let path = dir.join(format!("{dtype:?}.safetensors"));
        write_safetensors(&map, dtype, &path);
        let loaded = load_backbone(path.to_str().unwrap()).unwrap();
        assert_eq!(loaded.block_counts(), vec![2, 2, 2, 2]);
        // Rounding each weight to 11 (f16) or 8 (bf16) significant bits.
        let tolerance = match dtype {
            safetensors::Dtype::F32 => 0.0,
            safetensors::Dtype::F16 => 2e-3,
            _ => 1.6e-2,
        };
        let err = max_rel_err(&loaded.stem.weights, &reference.stem.weights);
        assert!(err <= tolerance, "{dtype:?}: stem weights differ by {err}");
    }
}

#[test]
fn corrupt_image_names_the_file() {
    let dir = temp_dir("corrupt");
    let path = dir.join("broken.png");
    let png = std::fs::read(fixture("images/chelsea.png")).unwrap();
    std::fs::write(&path, &png[..png.len() / 3]).unwrap();
    let msg = message(preprocess::load(&path).unwrap_err());
    assert!(msg.contains("broken.png"), "{msg}");
    std::fs::write(dir.join("text.jpg"), b"not an image").unwrap();
    let msg = message(preprocess::load(&dir.join("text.jpg")).unwrap_err());
    assert!(msg.contains("text.jpg"), "{msg}");
}

fn pairloc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pairloc"))
}

#[test]
fn embed_fails_naming_a_bad_image_and_skips_it_on_request() {
    let dir = temp_dir("embed_cli");
    std::fs::write(dir.join("bad.png"), b"\x89PNG garbage").unwrap();
    let good = fixture("images/chelsea.png");
    let out = dir.join("d.npy");
    let args = |skip: bool| {
        let mut c = pairloc();
        c.args(["embed", "--weights", "synthetic:resnet18", "--out"]).arg(&out).arg(&good).arg(dir.join("bad.png")).arg(&good);
        if skip {
            c.arg("--skip-bad");
        }
        c.output().unwrap()
    };
    let failed = args(false);
    assert!(!failed.status.success());
    let stderr = String::from_utf8_lossy(&failed.stderr);
    assert!(stderr.contains("bad.png"), "{stderr}");
    assert!(!out.exists(), "nothing is written when an image fails without --skip-bad");

    let skipped = args(true);
    let stderr = String::from_utf8_lossy(&skipped.stderr);
    assert!(skipped.status.success(), "{stderr}");
    assert!(stderr.contains("skipped") && stderr.contains("bad.png"), "{stderr}");
    let (data, shape) = pairloc::data::npy::read_f32(&out).unwrap();
    assert_eq!(shape, vec![2, 512]);
    assert_eq!(data[..512], data[512..], "the same image twice gives the same row");
    let rows = std::fs::read_to_string(dir.join("d.rows.txt")).unwrap();
    assert_eq!(rows.lines().count(), 2);
}

#[test]
fn embed_list_writes_rows_in_input_order() {
    let dir = temp_dir("embed_list");
    let list = dir.join("list.txt");
    let names = ["coffee.png", "chelsea.png", "rocket.jpg"];
    let text: String = names.iter().map(|n| format!("{}\n", fixture(&format!("images/{n}")).display())).collect();
    std::fs::write(&list, format!("# photos\n{text}\n")).unwrap();
    let out = dir.join("d.npy");
    let run = pairloc()
        .args(["embed", "--weights", "synthetic:resnet34", "--batch", "2", "--out"])
        .arg(&out)
        .arg("--list")
        .arg(&list)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let (data, shape) = pairloc::data::npy::read_f32(&out).unwrap();
    assert_eq!(shape, vec![3, 512]);
    // Same weights as the torchvision fixture: rows follow the list's order.
    let (expected, _) = load_npy("resnet34_seed7.npy");
    for (row, name) in data.chunks(512).zip(names) {
        let i = ["chelsea.png", "coffee.png", "rocket.jpg"].iter().position(|n| *n == name).unwrap();
        assert!(cosine(row, &expected[i * 512..(i + 1) * 512]) > 0.99999, "{name}");
    }
}

#[test]
fn unknown_adapter_lists_the_available_ones() {
    let run = pairloc().args(["info", "--adapter", "no-such-gpu-xyz"]).output().unwrap();
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("no-such-gpu-xyz") && stderr.contains("available"), "{stderr}");
}

#[test]
fn no_vulkan_driver_says_how_to_install_lavapipe() {
    // Point the Vulkan loader at no driver at all.
    let run = pairloc()
        .args(["info"])
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .output()
        .unwrap();
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("no Vulkan adapter") && stderr.contains("mesa-vulkan-drivers"), "{stderr}");
}

#[test]
fn an_unknown_two_view_solver_names_the_choices() {
    let out = pairloc().args(["localize", "--two-view", "opencv", "--map", "m.map", "--weights", "synthetic:resnet18", "--out", "r.csv", "a.png"]).output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--two-view must be kornia or rust") && stderr.contains("opencv"), "{stderr}");
}

#[test]
fn an_unknown_bench_relpose_names_the_choices() {
    let out = pairloc().args(["bench", "--localize", "--relpose", "essential", "--weights", "synthetic:resnet18"]).output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--relpose must be learned, geometric or hybrid") && stderr.contains("essential"), "{stderr}");
}
