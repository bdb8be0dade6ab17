//! The model shipped in `models/` (README, "Bundled model"): it loads, its
//! file names its preprocessing and training scenes, and `pairloc demo` with
//! it beats the retrieval-only baseline on both median errors, as the README
//! reports.

mod common;

use common::*;
use pairloc::nn::synthetic::resnet_state_dict;
use pairloc::nn::model::Model;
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
    let model = Model::load(spec).unwrap();
    let prep = model.preprocess.unwrap();
    assert_eq!((prep.resize, prep.crop), (72, 64));
    assert_eq!(model.train_scenes.unwrap(), ["room0", "room1", "room3"]);
    let plain = dir.join("plain.safetensors");
    write_safetensors(&resnet_state_dict([2, 2, 2, 2], 1), safetensors::Dtype::F32, &plain);
    let plain = Model::load(plain.to_str().unwrap()).unwrap();
    assert!(plain.train_scenes.is_none() && plain.preprocess.is_none());
}

#[test]
fn bundled_model_loads_with_its_head_and_preprocessing() {
    let model = Model::load(BUNDLED).unwrap();
    assert_eq!(model.backbone.descriptor_len(), 512);
    assert!(model.head.is_some(), "the bundled model has no relative-pose head");
    let prep = model.preprocess.expect("the bundled model names its preprocessing");
    assert!(prep.crop <= prep.resize);
    let scenes = model.train_scenes.expect("the bundled model names its training scenes");
    assert!(!scenes.iter().any(|s| s == "room4"), "room4 is the held-out room: {scenes:?}");
}

/// (median m, median deg) of a scene's pairloc or retrieval-only errors.
fn medians(stats: &serde_json::Value) -> (f64, f64) {
    (stats["median_translation_m"].as_f64().unwrap(), stats["median_rotation_deg"].as_f64().unwrap())
}

/// `pairloc demo` with the bundled model (README, "Demo"): on every room,
/// the one never trained on included, hybrid relative poses beat both the
/// learned ones and the retrieval-only baseline on both medians; overall
/// within 0.03 m / 0.2 deg and room4 within 0.10 m, better than fusion of
/// the same pairs; learned beats retrieval overall.
#[test]
fn demo_hybrid_beats_learned_and_retrieval_on_every_room() {
    let dir = temp_dir("demo");
    let report_path = dir.join("report.json");
    // The render (8 500 frames) and the map's features are cached across
    // runs of this test, as the demo caches them for users; a clean target
    // (CI) renders afresh. Delete the folder after changing the renderer.
    let cache = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("demo-cache");
    let out = Command::new(env!("CARGO_BIN_EXE_pairloc"))
        .args(["demo", "--cache"])
        .arg(&cache)
        .arg("--report")
        .arg(&report_path)
        .env("XDG_RUNTIME_DIR", std::env::var("XDG_RUNTIME_DIR").unwrap_or_else(|_| "/tmp".into()))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("not in the model's training data (mapped only): room4"), "{stdout}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report_path).unwrap()).unwrap();
    let (learned, hybrid) = (&report["learned"], &report["hybrid"]);
    let scenes = |r: &serde_json::Value| r["scenes"].as_array().unwrap().iter().chain([&r["overall"]]).cloned().collect::<Vec<_>>();
    for (l, h) in scenes(learned).iter().zip(scenes(hybrid)) {
        assert_eq!(l["scene"], h["scene"]);
        let (ht, hr) = medians(&h["pairloc"]);
        let (lt, lr) = medians(&l["pairloc"]);
        let (bt, br) = medians(&h["retrieval_baseline"]);
        assert!(ht < lt && hr < lr && ht < bt && hr < br, "{}: hybrid {ht} m / {hr} deg, learned {lt} / {lr}, top-1 {bt} / {br}:\n{stdout}", h["scene"]);
    }
    // Each report names the stages that ran, with their mean ms per image:
    // the geometric ones in hybrid mode only.
    let stages = |r: &serde_json::Value| -> Vec<(String, f64)> {
        r["stage_ms"].as_array().unwrap().iter().map(|s| (s["stage"].as_str().unwrap().to_string(), s["ms"].as_f64().unwrap())).collect()
    };
    let (learned_stages, hybrid_stages) = (stages(learned), stages(hybrid));
    for stage in ["features", "matching", "ransac", "solve"] {
        assert!(hybrid_stages.iter().any(|(s, ms)| s == stage && *ms > 0.0), "hybrid stages {hybrid_stages:?}");
        assert!(!learned_stages.iter().any(|(s, _)| s == stage), "learned stages {learned_stages:?}");
    }
    assert!(learned_stages.iter().any(|(s, ms)| s == "gpu submission" && *ms > 0.0), "learned stages {learned_stages:?}");
    // The pose from every match (issue 20's goal: 0.03 m / 0.2 deg overall,
    // room4 within 0.10 m; measured 0.0054 / 0.093 and 0.0070 m), and
    // better than the paper's fusion of the same run's pairs (0.047 / 0.166).
    let (t, r) = medians(&hybrid["overall"]["pairloc"]);
    assert!(t <= 0.03 && r <= 0.2, "overall hybrid {t} m / {r} deg:\n{stdout}");
    let (ft, fr) = medians(&hybrid["overall"]["fusion"]);
    assert!(t < ft && r < fr, "all matches {t} m / {r} deg, fusion {ft} / {fr}:\n{stdout}");
    let room4 = hybrid["scenes"].as_array().unwrap().iter().find(|s| s["scene"] == "room4").expect("room4 in the report");
    assert!(medians(&room4["pairloc"]).0 <= 0.10, "room4 {:?}:\n{stdout}", medians(&room4["pairloc"]));
    let (lt, lr) = medians(&learned["overall"]["pairloc"]);
    let (bt, br) = medians(&learned["overall"]["retrieval_baseline"]);
    assert!(lt < bt && lr < br, "learned {lt} m / {lr} deg vs top-1 retrieval {bt} m / {br} deg:\n{stdout}");
}
