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
    let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, ["m.map"], "no temporary file is left beside the map");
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

/// Recomputes the checksum after a mutation, so that the parser behind it
/// is what the mutation reaches.
fn resealed(mut body: Vec<u8>) -> Vec<u8> {
    let sum = pairloc::hash::hash64(&body);
    body.extend_from_slice(&sum.to_le_bytes());
    body
}

/// Byte offsets of each entry's fields in an encoded map: (path length,
/// scene index, pose, descriptor).
fn entry_offsets(bytes: &[u8], map: &Map) -> Vec<[usize; 4]> {
    let header_len = u64::from_le_bytes(bytes[16..24].try_into().unwrap()) as usize;
    let mut at = 24 + header_len;
    map.entries
        .iter()
        .map(|e| {
            let path_len = e.path.to_string_lossy().len();
            let fields = [at, at + 4 + path_len, at + 8 + path_len, at + 8 + path_len + 56];
            at = fields[3] + 4 * map.descriptor_len;
            fields
        })
        .collect()
}

/// Mutations by class, each resealed with a valid checksum, and the outcome
/// each must have: the parser rejects what is structurally wrong or not
/// finite, and reads exactly the changed value where the change is valid.
#[test]
fn mutations_past_the_checksum_have_their_expected_outcome() {
    let map = sample_map(6);
    let bytes = map.encode().unwrap();
    let body = bytes[..bytes.len() - 8].to_vec();
    let offsets = entry_offsets(&bytes, &map);
    // What the file holds as read (quaternions come back normalised).
    let original = Map::decode(&bytes).unwrap();
    assert_eq!(Map::decode(&resealed(body.clone())).unwrap(), original, "resealing alone changes nothing");
    let mut rng = SplitMix64(3);
    let mut counts = [0usize; 6];
    for case in 0..600 {
        let i = (rng.next_u64() % map.entries.len() as u64) as usize;
        let [path_at, scene_at, pose_at, desc_at] = offsets[i];
        let mut m = body.clone();
        let class = case % 6;
        counts[class] += 1;
        match class {
            0 => {
                // Truncated anywhere after the magic: always an error.
                m.truncate(16 + (rng.next_u64() as usize) % (body.len() - 16));
                assert!(Map::decode(&resealed(m)).is_err(), "case {case}: a truncated map was read");
            }
            1 => {
                // A path length off by 1..=255 either way: misaligned, an error.
                let old = u32::from_le_bytes(m[path_at..path_at + 4].try_into().unwrap());
                let delta = 1 + (rng.next_u64() % 255) as u32;
                let new = if rng.next_u64().is_multiple_of(2) { old.wrapping_add(delta) } else { old.wrapping_sub(delta) };
                m[path_at..path_at + 4].copy_from_slice(&new.to_le_bytes());
                assert!(Map::decode(&resealed(m)).is_err(), "case {case}: path length {old} -> {new} was read");
            }
            2 => {
                // A scene index: another valid scene, or out of range.
                let scene = (rng.next_u64() % 5) as u32;
                m[scene_at..scene_at + 4].copy_from_slice(&scene.to_le_bytes());
                match Map::decode(&resealed(m)) {
                    Ok(read) => assert_eq!(read.entries[i].scene, format!("scene{scene}"), "case {case}"),
                    Err(e) => assert!(scene >= 3 && e.contains("scene index"), "case {case}: {e}"),
                }
            }
            3 => {
                // One byte of the position: read as that value, or refused as non-finite.
                let k = (rng.next_u64() % 24) as usize;
                m[pose_at + 32 + k] = rng.next_u64() as u8;
                let axis = k / 8;
                let value = f64::from_le_bytes(m[pose_at + 32 + axis * 8..pose_at + 40 + axis * 8].try_into().unwrap());
                match Map::decode(&resealed(m)) {
                    Ok(read) => assert_eq!(read.entries[i].pose.center[axis], value, "case {case}"),
                    Err(e) => assert!(!value.is_finite() && e.contains("non-finite position"), "case {case}: {e}"),
                }
            }
            4 => {
                // One byte of the descriptor: exactly that value, or refused as non-finite.
                let j = (rng.next_u64() % map.descriptor_len as u64) as usize;
                m[desc_at + 4 * j + (rng.next_u64() % 4) as usize] = rng.next_u64() as u8;
                let value = f32::from_le_bytes(m[desc_at + 4 * j..desc_at + 4 * j + 4].try_into().unwrap());
                match Map::decode(&resealed(m)) {
                    Ok(read) => {
                        let mut expected = original.entries[i].descriptor.clone();
                        expected[j] = value;
                        assert_eq!(read.entries[i].descriptor, expected, "case {case}");
                        assert!(read.entries.iter().enumerate().all(|(k, e)| k == i || e == &original.entries[k]));
                    }
                    Err(e) => assert!(!value.is_finite() && e.contains("not finite"), "case {case}: {e}"),
                }
            }
            _ => {
                // Bytes appended after the last image: an error.
                m.extend((0..1 + rng.next_u64() % 16).map(|_| rng.next_u64() as u8));
                assert!(Map::decode(&resealed(m)).unwrap_err().contains("unexpected bytes"), "case {case}");
            }
        }
    }
    assert!(counts.iter().all(|&n| n == 100), "{counts:?}");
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
        // Resealed half the time, so that the parser sees the damage too.
        let m = if rng.next_u64().is_multiple_of(2) && m.len() > 8 { resealed(m[..m.len() - 8].to_vec()) } else { m };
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
