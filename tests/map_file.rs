//! Map files: round trip, damage, versions, other weights, `map build/add/info`.

mod common;

use common::*;
use pairloc::data::map_file::{Map, MapEntry, FORMAT_VERSION};
use pairloc::geometry::{Pose, Rot, Vec3};
use pairloc::nn::preprocess::Preprocess;
use pairloc::rng::SplitMix64;
use std::process::Command;

fn sample_map(n: usize) -> Map {
    let mut rng = SplitMix64(8);
    let mut map = Map::new(16, "0123456789abcdef", Preprocess { resize: 256, crop: 224 });
    for i in 0..n {
        let mut f = || rng.next_signed_unit() as f64;
        let rotation = Rot::from_quaternion(nalgebra::Quaternion::new(f(), f(), f(), f()));
        map.entries.push(MapEntry {
            path: format!("scene{}/seq-01/frame-{i:06}.color.png", i % 3).into(),
            scene: format!("scene{}", i % 3),
            pose: Pose::new(rotation, Vec3::new(f(), f(), f())),
            descriptor: (0..16).map(|_| rng.next_signed_unit()).collect(),
        });
    }
    map
}

#[test]
fn map_round_trips_exactly_and_writes_atomically() {
    let dir = temp_dir("map_rt");
    let map = sample_map(25);
    let path = dir.join("m.map");
    map.write(&path).unwrap();
    let back = Map::read(&path).unwrap();
    assert_eq!(back.entries.len(), 25);
    assert_eq!(back.descriptors(), map.descriptors());
    assert_eq!(back.scenes(), vec!["scene0", "scene1", "scene2"]);
    for (a, b) in back.entries.iter().zip(&map.entries) {
        assert_eq!(a.path, b.path);
        assert!((a.pose.center - b.pose.center).norm() == 0.0);
        assert!(a.pose.rotation.angle_to(&b.pose.rotation) < 1e-15);
    }
    assert!(std::fs::read_dir(&dir).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().ends_with(".partial")));
}

#[test]
fn damaged_truncated_and_newer_maps_are_clear_errors() {
    let bytes = sample_map(5).encode().unwrap();
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x40;
    assert!(Map::decode(&flipped).unwrap_err().contains("damaged"));
    assert!(Map::decode(&bytes[..bytes.len() - 20]).is_err());
    assert!(Map::decode(b"hello").unwrap_err().contains("not a pairloc map"));
    let mut newer = bytes.clone();
    newer[12..16].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    assert!(Map::decode(&newer).unwrap_err().contains("newer"));
}

#[test]
fn decoding_never_panics_on_mutated_bytes() {
    let bytes = sample_map(4).encode().unwrap();
    let mut rng = SplitMix64(3);
    for _ in 0..2000 {
        let mut m = bytes.clone();
        let cut = (rng.next_u64() as usize) % (m.len() + 1);
        m.truncate(cut.max(m.len() / 2));
        for _ in 0..1 + rng.next_u64() % 4 {
            let i = (rng.next_u64() as usize) % m.len();
            m[i] = rng.next_u64() as u8;
        }
        let _ = Map::decode(&m);
    }
}

fn pairloc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pairloc"))
}

#[test]
fn map_build_add_info_on_a_seven_scenes_sample() {
    let dir = temp_dir("map_cli");
    let map = dir.join("m.map");
    let dataset = fixture("datasets/seven_scenes");
    let run = |args: &[&str]| {
        let out = pairloc().args(args).output().unwrap();
        (out.status.success(), String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (d, m) = (dataset.to_str().unwrap(), map.to_str().unwrap());
    let (ok, _, err) = run(&["map", "build", "--weights", "synthetic:resnet18", "--dataset", d, "--out", m]);
    assert!(ok, "{err}");
    let built = Map::read(&map).unwrap();
    assert_eq!(built.entries.len(), 6);
    assert!(built.entries.iter().all(|e| e.path.is_relative()), "paths are stored relative to the dataset");
    // Adding the train split again adds nothing; the test split adds 4.
    let (ok, _, err) = run(&["map", "add", "--weights", "synthetic:resnet18", "--dataset", d, "--map", m]);
    assert!(ok && err.contains("added 0"), "{err}");
    let (ok, _, err) = run(&["map", "add", "--weights", "synthetic:resnet18", "--dataset", d, "--split", "test", "--map", m]);
    assert!(ok && err.contains("added 4"), "{err}");
    let extended = Map::read(&map).unwrap();
    assert_eq!(extended.entries.len(), 10);
    assert_eq!(extended.entries[..6], built.entries[..], "earlier entries are kept as they were");
    let (ok, out, _) = run(&["map", "info", "--map", m]);
    assert!(ok && out.contains("scene chess: 6 images") && out.contains("scene fire: 4 images"), "{out}");
    // Other weights are refused, and the map is left as it was.
    let (ok, _, err) = run(&["map", "add", "--weights", "synthetic:resnet18:2", "--dataset", d, "--map", m]);
    assert!(!ok && err.contains("other weights"), "{err}");
    assert_eq!(Map::read(&map).unwrap(), extended);
}
