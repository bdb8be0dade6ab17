//! Dataset readers on committed samples in the public formats, and round
//! trips of every writer: a pose read from each format and written back is
//! the same pose.

mod common;

use common::*;
use pairloc::data::poses::PosedImage;
use pairloc::data::seven_scenes::{self, Split};
use pairloc::data::{cambridge, colmap, csv};
use pairloc::geometry::{rotation_angle_deg, Pose, Rot, Vec3};
use pairloc::rng::SplitMix64;

/// Text round trips use Rust's shortest exact float printing.
const ROUND_TRIP: f64 = 1e-12;

fn random_poses(n: usize, seed: u64) -> Vec<(String, Pose)> {
    let mut rng = SplitMix64(seed);
    let mut f = || rng.next_signed_unit() as f64;
    (0..n)
        .map(|i| {
            let q = nalgebra::Quaternion::new(f(), f(), f(), f());
            (format!("seq{}/frame{i:05}.png", i % 2), Pose::new(Rot::from_quaternion(q), Vec3::new(f(), f(), f()) * 50.0))
        })
        .collect()
}

fn assert_same(a: &Pose, b: &Pose, tol: f64, what: &str) {
    let (dc, dr) = ((a.center - b.center).norm(), rotation_angle_deg(&a.rotation, &b.rotation));
    assert!(dc < tol && dr < tol, "{what}: centre off by {dc:e}, rotation by {dr:e} deg");
}

#[test]
fn seven_scenes_sample_reads_splits_and_scenes() {
    let root = fixture("datasets/seven_scenes");
    let train = seven_scenes::read(&root, Split::Train).unwrap();
    let test = seven_scenes::read(&root, Split::Test).unwrap();
    // chess: train seq 1, 2; test seq 3. fire: train seq 2; test seq 1. Two frames each.
    let count = |v: &[PosedImage], s: &str| v.iter().filter(|p| p.scene == s).count();
    assert_eq!((count(&train, "chess"), count(&train, "fire")), (4, 2));
    assert_eq!((count(&test, "chess"), count(&test, "fire")), (2, 2));
    assert!(test.iter().any(|p| p.path.ends_with("chess/seq-03/frame-000001.color.png")));
    // A single scene folder is a dataset of one scene.
    assert_eq!(seven_scenes::read(&root.join("fire"), Split::Test).unwrap().len(), 2);
    // The first pose as written in the file (rows of R and C, tab separated).
    let text = std::fs::read_to_string(root.join("chess/seq-01/frame-000000.pose.txt")).unwrap();
    let m: Vec<f64> = text.split_whitespace().map(|v| v.parse().unwrap()).collect();
    let first = &train[0];
    assert!((first.pose.center - Vec3::new(m[3], m[7], m[11])).norm() < 1e-12);
    let r = first.pose.rotation.to_rotation_matrix();
    for row in 0..3 {
        for col in 0..3 {
            assert!((r[(row, col)] - m[row * 4 + col]).abs() < 1e-6, "R[{row}][{col}]");
        }
    }
}

#[test]
fn seven_scenes_pose_round_trip_and_missing_pose() {
    let dir = temp_dir("seven_scenes_rt");
    for (i, (_, pose)) in random_poses(20, 1).iter().enumerate() {
        let path = dir.join(format!("frame-{i:06}.pose.txt"));
        seven_scenes::write_pose(&path, pose).unwrap();
        assert_same(&seven_scenes::read_pose(&path).unwrap(), pose, ROUND_TRIP, "7-Scenes pose");
    }
    // A scene with a frame but no pose file: the error names the frame.
    let scene = dir.join("office");
    std::fs::create_dir_all(scene.join("seq-01")).unwrap();
    std::fs::write(scene.join("TrainSplit.txt"), "sequence1\n").unwrap();
    std::fs::copy(fixture("images/chelsea.png"), scene.join("seq-01/frame-000000.color.png")).unwrap();
    let msg = seven_scenes::read(&scene, Split::Train).unwrap_err().to_string();
    assert!(msg.contains("frame-000000.color.png") && msg.contains("missing"), "{msg}");
    std::fs::write(scene.join("seq-01/frame-000000.pose.txt"), "1 0 0 0\n0 1 0 0\n0 0 1 0\n").unwrap();
    let msg = seven_scenes::read(&scene, Split::Train).unwrap_err().to_string();
    assert!(msg.contains("frame-000000.pose.txt") && msg.contains("16"), "{msg}");
}

#[test]
fn cambridge_sample_is_world_to_camera_rotation_with_centre() {
    let images = cambridge::read(&fixture("datasets/cambridge/KingsCollege/dataset_train.txt")).unwrap();
    assert_eq!(images.len(), 2);
    assert_eq!(images[0].scene, "KingsCollege");
    assert!(images[0].path.ends_with("KingsCollege/seq1/frame00001.png"));
    // W P Q R = 90 deg about x, world to camera: the camera looks along +y.
    assert!((images[0].pose.center - Vec3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
    let forward = images[0].pose.rotation * Vec3::z();
    assert!((forward - Vec3::y()).norm() < 1e-12, "{forward:?}");
}

#[test]
fn colmap_sample_is_world_to_camera() {
    let images = colmap::read(&fixture("datasets/colmap/images.txt"), std::path::Path::new("imgs"), "s").unwrap();
    assert_eq!(images.len(), 2);
    assert!(images[0].path.ends_with("img one.png"), "names may hold spaces");
    // R = 90 deg about x, t = (1, 2, 3): C = -R^T t = (-1, -3, 2).
    assert!((images[0].pose.center - Vec3::new(-1.0, -3.0, 2.0)).norm() < 1e-12);
    assert!(((images[0].pose.rotation * Vec3::z()) - Vec3::y()).norm() < 1e-12);
    assert_eq!(images[1].pose.center, Vec3::zeros());
}

#[test]
fn every_writer_round_trips() {
    let dir = temp_dir("formats_rt");
    let poses = random_poses(25, 2);
    cambridge::write(&dir.join("dataset_test.txt"), &poses).unwrap();
    colmap::write(&dir.join("images.txt"), &poses).unwrap();
    csv::write(&dir.join("c2w.csv"), &poses, csv::Convention::CameraToWorld).unwrap();
    csv::write(&dir.join("w2c.csv"), &poses, csv::Convention::WorldToCamera).unwrap();
    let read = [
        ("cambridge", cambridge::read(&dir.join("dataset_test.txt")).unwrap()),
        ("colmap", colmap::read(&dir.join("images.txt"), &dir, "s").unwrap()),
        ("csv c2w", csv::read(&dir.join("c2w.csv"), "s").unwrap()),
        ("csv w2c", csv::read(&dir.join("w2c.csv"), "s").unwrap()),
    ];
    for (what, images) in &read {
        assert_eq!(images.len(), poses.len(), "{what}");
        for (img, (name, pose)) in images.iter().zip(&poses) {
            assert!(img.path.ends_with(name), "{what}: {:?} vs {name}", img.path);
            assert_same(&img.pose, pose, ROUND_TRIP, what);
        }
    }
}

#[test]
fn malformed_lines_are_named() {
    let dir = temp_dir("formats_bad");
    let path = dir.join("bad.csv");
    std::fs::write(&path, "path,qw,qx,qy,qz,x,y,z\na.png,1,0,0,0,1,2,3\nb.png,1,0,0,zero,1,2,3\n").unwrap();
    let msg = csv::read(&path, "s").unwrap_err().to_string();
    assert!(msg.contains("bad.csv:3") && msg.contains("zero"), "{msg}");
    std::fs::write(&path, "path,qw,qx,qy,qz,x,y,z\nb.png,0,0,0,0,1,2,3\n").unwrap();
    assert!(csv::read(&path, "s").unwrap_err().to_string().contains("bad.csv:2"));
    std::fs::write(&path, "file,qw\n").unwrap();
    assert!(csv::read(&path, "s").unwrap_err().to_string().contains("`path`"));
    let cam = dir.join("dataset_train.txt");
    std::fs::write(&cam, "h\nh\n\nseq1/a.png 1 2 3 1 0 0\n").unwrap();
    assert!(cambridge::read(&cam).unwrap_err().to_string().contains("dataset_train.txt:4"));
}

/// No panic on any bytes: every reader returns Ok or Err on random input.
#[test]
fn readers_never_panic_on_garbage() {
    let dir = temp_dir("formats_fuzz");
    let mut rng = SplitMix64(99);
    let alphabet = b"0123456789 .,-+eE\n\tabcnaNinf#/";
    for case in 0..300 {
        let len = (rng.next_u64() % 200) as usize;
        let bytes: Vec<u8> = (0..len).map(|_| alphabet[(rng.next_u64() % alphabet.len() as u64) as usize]).collect();
        let text = String::from_utf8(bytes).unwrap();
        let path = dir.join(format!("case{case}.txt"));
        std::fs::write(&path, &text).unwrap();
        let _ = csv::read(&path, "s");
        let _ = cambridge::read(&path);
        let _ = colmap::read(&path, &dir, "s");
        let _ = seven_scenes::read_pose(&path);
        let _ = seven_scenes::read_split(&path);
    }
}

/// Paths with commas and quotes survive the CSV writer and reader (RFC 4180
/// quoting), in posed-image CSVs and in `localize`'s CSV results.
#[test]
fn csv_quotes_paths_with_commas_and_quotes() {
    let dir = temp_dir("formats_csv_quoted");
    let poses: Vec<(String, Pose)> = random_poses(3, 5).into_iter().zip(["a,b.png", "say \"hi\".png", "plain.png"]).map(|((_, p), n)| (n.to_string(), p)).collect();
    let path = dir.join("quoted.csv");
    csv::write(&path, &poses, csv::Convention::CameraToWorld).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"a,b.png\"") && text.contains("\"say \"\"hi\"\".png\""), "{text}");
    let read = csv::read(&path, "s").unwrap();
    for (img, (name, pose)) in read.iter().zip(&poses) {
        assert_eq!(img.path, dir.join(name));
        assert_same(&img.pose, pose, ROUND_TRIP, name);
    }
    // A hand-written file: quoted path, spaces around fields, a blank line.
    std::fs::write(&path, "path, qw,qx,qy,qz,x,y,z\n\n\"x, y.png\", 1,0,0,0, 1,2,3\n").unwrap();
    let read = csv::read(&path, "s").unwrap();
    assert_eq!((read.len(), read[0].path.file_name().unwrap().to_str().unwrap()), (1, "x, y.png"));
    assert_eq!(read[0].pose.center, Vec3::new(1.0, 2.0, 3.0));
}

#[test]
fn csv_results_name_images_with_commas_for_resume() {
    use pairloc::data::results::{complete_records, format_record, Record, ResultFormat};
    let pose = Pose::new(Rot::identity(), Vec3::new(1.0, 2.0, 3.0));
    let names = ["a,b.png", "c\"d.png", "e.png"];
    let mut text = ResultFormat::Csv.header().to_string();
    for (index, image) in names.iter().enumerate() {
        let r = Record { index, image, pose, translation_inliers: 3, rotation_inliers: 4, relpose: "learned", pose_source: "learned", confidence: Default::default(), neighbours: vec![] };
        text.push_str(&format_record(ResultFormat::Csv, &r));
    }
    let (valid, done) = complete_records(ResultFormat::Csv, &text);
    assert_eq!(valid, text.len());
    assert_eq!(done, names.iter().map(|s| s.to_string()).collect());
    // A record cut short is not counted.
    let (valid, done) = complete_records(ResultFormat::Csv, &text[..text.len() - 3]);
    assert!(valid < text.len() - 3 && done.len() == 2);
}

/// `.npy` bytes as numpy 1.x writes them (format 1.0, header padded to 64).
fn npy_bytes(descr: &str, fortran: bool, shape: &str, data: &[u8]) -> Vec<u8> {
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}", if fortran { "True" } else { "False" });
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat(unpadded.next_multiple_of(64) - unpadded));
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.as_bytes());
    out.extend(data);
    out
}

/// numpy's default float64, big-endian data and Fortran order are read as
/// f32 in C order; a non-numeric dtype and short data are errors.
#[test]
fn npy_reads_any_numeric_dtype_byte_order_and_layout() {
    use pairloc::data::npy::decode_f32;
    let values = [0.5f64, -1.25, 3.0, 4.5, 1e-3, 6.0];
    let le64: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let be32: Vec<u8> = values.iter().flat_map(|v| (*v as f32).to_be_bytes()).collect();
    let i16s: Vec<u8> = [1i16, -2, 3, -4, 5, -6].iter().flat_map(|v| v.to_le_bytes()).collect();
    let expected: Vec<f32> = values.iter().map(|&v| v as f32).collect();
    assert_eq!(decode_f32(&npy_bytes("<f8", false, "(2, 3)", &le64)).unwrap(), (expected.clone(), vec![2, 3]));
    assert_eq!(decode_f32(&npy_bytes(">f4", false, "(2, 3)", &be32)).unwrap(), (expected.clone(), vec![2, 3]));
    assert_eq!(decode_f32(&npy_bytes("<i2", false, "(6,)", &i16s)).unwrap().0, [1.0, -2.0, 3.0, -4.0, 5.0, -6.0]);
    // [[0.5, -1.25, 3.0], [4.5, 1e-3, 6.0]] stored column by column.
    let columns: Vec<u8> = [0.5f64, 4.5, -1.25, 1e-3, 3.0, 6.0].iter().flat_map(|v| v.to_le_bytes()).collect();
    assert_eq!(decode_f32(&npy_bytes("<f8", true, "(2, 3)", &columns)).unwrap(), (expected, vec![2, 3]));
    assert!(decode_f32(&npy_bytes("<U3", false, "(2,)", &[0; 24])).is_err());
    assert!(decode_f32(&npy_bytes("<f8", false, "(2, 3)", &le64[..40])).is_err());
    assert!(decode_f32(b"not npy").is_err());
}
