//! The model shipped in `models/` (README, "Bundled model"): it loads, its
//! file names its preprocessing and training scenes, and `pairloc demo` with
//! it beats the retrieval-only baseline on both median errors, as the README
//! reports.

mod common;

use common::*;
use pairloc::nn::synthetic::resnet_state_dict;
use pairloc::nn::weights::{load_model, preferred_preprocess, trained_scenes};
use std::collections::HashMap;
use std::process::Command;

const BUNDLED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/pairloc-synth-r18.safetensors");

#[test]
fn model_metadata_gives_preprocessing_and_training_scenes() {
    let dir = temp_dir("metadata");
    let path = dir.join("m.safetensors");
    let meta = HashMap::from([
        ("pairloc.resize".to_string(), "72".to_string()),
        ("pairloc.crop".to_string(), "64".to_string()),
        ("pairloc.train_scenes".to_string(), "room0, room1,room3".to_string()),
    ]);
    write_safetensors_with_metadata(&resnet_state_dict([2, 2, 2, 2], 1), safetensors::Dtype::F32, &path, Some(meta));
    let spec = path.to_str().unwrap();
    let prep = preferred_preprocess(spec).unwrap();
    assert_eq!((prep.resize, prep.crop), (72, 64));
    assert_eq!(trained_scenes(spec).unwrap(), ["room0", "room1", "room3"]);
    let plain = dir.join("plain.safetensors");
    write_safetensors(&resnet_state_dict([2, 2, 2, 2], 1), safetensors::Dtype::F32, &plain);
    assert!(trained_scenes(plain.to_str().unwrap()).is_none() && preferred_preprocess(plain.to_str().unwrap()).is_none());
}

#[test]
fn bundled_model_loads_with_its_head_and_preprocessing() {
    let (backbone, head) = load_model(BUNDLED).unwrap();
    assert_eq!(backbone.descriptor_len(), 512);
    assert!(head.is_some(), "the bundled model has no relative-pose head");
    let prep = preferred_preprocess(BUNDLED).expect("the bundled model names its preprocessing");
    assert!(prep.crop <= prep.resize);
    let scenes = trained_scenes(BUNDLED).expect("the bundled model names its training scenes");
    assert!(!scenes.iter().any(|s| s == "room4"), "room4 is the held-out room: {scenes:?}");
}

/// (pairloc median m, deg, top-1 median m, deg) of a row of the demo's table.
fn medians(row: &str) -> (f64, f64, f64, f64) {
    let cells: Vec<&str> = row.split('|').collect();
    let pair = |cell: &str| {
        let v: Vec<f64> = cell.split_whitespace().filter_map(|w| w.parse().ok()).collect();
        (v[0], v[1])
    };
    let (t, r) = pair(cells[1]);
    let (bt, br) = pair(cells[2]);
    (t, r, bt, br)
}

#[test]
fn demo_beats_the_retrieval_baseline() {
    let dir = temp_dir("demo");
    let out = Command::new(env!("CARGO_BIN_EXE_pairloc"))
        .args(["demo", "--cache"])
        .arg(&dir)
        .env("XDG_RUNTIME_DIR", std::env::var("XDG_RUNTIME_DIR").unwrap_or_else(|_| "/tmp".into()))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let overall = stdout.lines().find(|l| l.starts_with("overall")).unwrap_or_else(|| panic!("no overall row:\n{stdout}"));
    let (t, r, bt, br) = medians(overall);
    assert!(t < bt && r < br, "pairloc {t} m / {r} deg vs top-1 retrieval {bt} m / {br} deg:\n{stdout}");
    assert!(stdout.contains("not in the model's training data (mapped only): room4"), "{stdout}");
}
