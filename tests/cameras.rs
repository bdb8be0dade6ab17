//! Cameras: each intrinsics reader (7-Scenes layout, COLMAP cameras.txt,
//! CSV columns, --intrinsics), scaling with the image size, distortion
//! undone, and the feature file round trip and damage.

mod common;

use common::temp_dir;
use pairloc::data::feature_file::{self, FeatureFile, FeatureRecord};
use pairloc::data::{colmap, csv, seven_scenes};
use pairloc::features::{Features, DESCRIPTOR_LEN};
use pairloc::geometry::camera::{read_intrinsics_txt, Camera, Distortion, Intrinsics};
use pairloc::geometry::{Pose, Rot, Vec3};
use std::path::{Path, PathBuf};

fn write(path: &Path, text: &str) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text).unwrap();
}

fn close(a: &Intrinsics, b: &Intrinsics) -> bool {
    [a.fx - b.fx, a.fy - b.fy, a.cx - b.cx, a.cy - b.cy].iter().all(|d| d.abs() < 1e-12)
}

#[test]
fn intrinsics_scale_with_the_image_and_refuse_another_aspect() {
    let c = Camera::seven_scenes();
    let half = c.for_image(320, 240).unwrap();
    // Pixel centres map as x' = (x + 0.5) s - 0.5.
    assert!(close(&half, &Intrinsics { fx: 262.5, fy: 262.5, cx: 159.75, cy: 119.75 }), "{half:?}");
    assert!(close(&c.for_image(640, 480).unwrap(), &c.intrinsics));
    let err = c.for_image(640, 360).unwrap_err();
    assert!(err.contains("640x360") && err.contains("640x480"), "{err}");
    // A camera without a size applies to any image as it is.
    let any = Camera::parse_arg("500,501,300.5,200.25").unwrap();
    assert!(close(&any.for_image(123, 77).unwrap(), &Intrinsics { fx: 500.0, fy: 501.0, cx: 300.5, cy: 200.25 }));
}

#[test]
fn intrinsics_argument_forms() {
    assert_eq!(Camera::parse_arg("7scenes").unwrap(), Camera::seven_scenes());
    let c = Camera::parse_arg("525,525,319.5,239.5,640,480").unwrap();
    assert_eq!(c.size, Some((640, 480)));
    let dir = temp_dir("intrinsics_arg");
    let file = dir.join("intrinsics.txt");
    write(&file, "262.5 262.5 159.5 119.5 320 240\n");
    assert_eq!(Camera::parse_arg(file.to_str().unwrap()).unwrap().size, Some((320, 240)));
    for bad in ["1,2,3", "-5,5,1,1", "5,5,1,1,0,480", "nope"] {
        let e = Camera::parse_arg(bad).unwrap_err().to_string();
        assert!(e.contains("--intrinsics"), "{bad}: {e}");
    }
}

#[test]
fn seven_scenes_layout_reads_intrinsics_of_scene_or_root() {
    let dir = temp_dir("seven_intrinsics");
    for (scene, own) in [("a", true), ("b", false)] {
        write(&dir.join(scene).join("TrainSplit.txt"), "sequence1\n");
        let seq = dir.join(scene).join("seq-01");
        write(&seq.join("frame-000000.pose.txt"), "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n");
        write(&seq.join("frame-000000.color.png"), "");
        if own {
            write(&dir.join(scene).join("intrinsics.txt"), "100 100 50 40 101 81\n");
        }
    }
    write(&dir.join("intrinsics.txt"), "525 525 319.5 239.5 640 480\n");
    let images = seven_scenes::read(&dir, seven_scenes::Split::Train).unwrap();
    let by_scene = |s: &str| images.iter().find(|i| i.scene == s).unwrap().camera.unwrap();
    assert_eq!(by_scene("a").size, Some((101, 81)));
    assert_eq!(by_scene("b").size, Some((640, 480)));
    write(&dir.join("intrinsics.txt"), "525 525 319.5\n");
    let e = read_intrinsics_txt(&dir.join("intrinsics.txt")).unwrap_err().to_string();
    assert!(e.contains("intrinsics.txt") && e.contains(":1"), "{e}");
}

#[test]
fn colmap_cameras_convert_models_and_the_half_pixel() {
    let dir = temp_dir("colmap_cameras");
    write(
        &dir.join("cameras.txt"),
        "# Camera list\n1 SIMPLE_PINHOLE 640 480 500 320 240\n2 PINHOLE 640 480 500 510 320 240\n\
         3 SIMPLE_RADIAL 640 480 500 320 240 0.1\n4 RADIAL 640 480 500 320 240 0.1 -0.02\n\
         5 OPENCV 640 480 500 510 320 240 0.1 -0.02 0.001 -0.002\n",
    );
    let q = "1 0 0 0 0 0 0";
    let lines: String = (1..=5).map(|i| format!("{i} {q} {i} img{i}.png\n\n")).collect();
    write(&dir.join("images.txt"), &lines);
    let images = colmap::read(&dir.join("images.txt"), &dir, "s").unwrap();
    let cams: Vec<Camera> = images.iter().map(|i| i.camera.unwrap()).collect();
    assert!(close(&cams[0].intrinsics, &Intrinsics { fx: 500.0, fy: 500.0, cx: 319.5, cy: 239.5 }));
    assert!(close(&cams[1].intrinsics, &Intrinsics { fx: 500.0, fy: 510.0, cx: 319.5, cy: 239.5 }));
    assert_eq!(cams[2].distortion, Distortion { k1: 0.1, ..Default::default() });
    assert_eq!(cams[3].distortion, Distortion { k1: 0.1, k2: -0.02, ..Default::default() });
    assert_eq!(cams[4].distortion, Distortion { k1: 0.1, k2: -0.02, p1: 0.001, p2: -0.002 });
    assert!(cams.iter().all(|c| c.size == Some((640, 480))));
    // A camera id missing from cameras.txt, and an unknown model, are named.
    write(&dir.join("images.txt"), &format!("1 {q} 9 img1.png\n\n"));
    let e = colmap::read(&dir.join("images.txt"), &dir, "s").unwrap_err().to_string();
    assert!(e.contains("camera 9") && e.contains("images.txt:1"), "{e}");
    write(&dir.join("cameras.txt"), "1 FISHEYE 640 480 500 320 240 0.1\n");
    let e = colmap::read(&dir.join("images.txt"), &dir, "s").unwrap_err().to_string();
    assert!(e.contains("FISHEYE") && e.contains("cameras.txt:1"), "{e}");
}

#[test]
fn undistortion_inverts_the_lens_model() {
    let c = Camera { intrinsics: Intrinsics { fx: 500.0, fy: 510.0, cx: 319.5, cy: 239.5 }, size: None, distortion: Distortion { k1: 0.1, k2: -0.02, p1: 0.001, p2: -0.002 } };
    let k = c.intrinsics;
    for (u, v) in [(0.3, -0.2), (-0.5, 0.35), (0.0, 0.0), (0.6, 0.45)] {
        // Distort an ideal normalised point the way OpenCV's model does.
        let r2: f64 = u * u + v * v;
        let d = c.distortion;
        let radial = 1.0 + d.k1 * r2 + d.k2 * r2 * r2;
        let xd = u * radial + 2.0 * d.p1 * u * v + d.p2 * (r2 + 2.0 * u * u);
        let yd = v * radial + d.p1 * (r2 + 2.0 * v * v) + 2.0 * d.p2 * u * v;
        let (x, y) = c.undistort(&k, xd * k.fx + k.cx, yd * k.fy + k.cy);
        assert!((x - (u * k.fx + k.cx)).abs() < 1e-6 && (y - (v * k.fy + k.cy)).abs() < 1e-6, "({u}, {v}) -> ({x}, {y})");
    }
}

#[test]
fn csv_reads_optional_intrinsics_columns() {
    let dir = temp_dir("csv_intrinsics");
    write(&dir.join("a.csv"), "path,qw,qx,qy,qz,x,y,z,fx,fy,cx,cy\nimg.png,1,0,0,0,0,0,0,500,500,320,240\n");
    let images = csv::read(&dir.join("a.csv"), "s").unwrap();
    let c = images[0].camera.unwrap();
    assert!(close(&c.intrinsics, &Intrinsics { fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0 }) && c.size.is_none());
    write(&dir.join("b.csv"), "path,qw,qx,qy,qz,x,y,z\nimg.png,1,0,0,0,0,0,0\n");
    assert!(csv::read(&dir.join("b.csv"), "s").unwrap()[0].camera.is_none());
    write(&dir.join("c.csv"), "path,qw,qx,qy,qz,x,y,z,fx,fy,cx,cy\nimg.png,1,0,0,0,0,0,0,-1,500,320,240\n");
    let e = csv::read(&dir.join("c.csv"), "s").unwrap_err().to_string();
    assert!(e.contains("c.csv:2"), "{e}");
}

/// A record of `n` keypoints; its pose unknown for seed 9 (as a version 1
/// file's are), else at a place of the seed (an identity rotation and
/// small binary fractions round-trip exactly).
fn record(path: &str, n: usize, seed: u8) -> FeatureRecord {
    FeatureRecord {
        path: PathBuf::from(path),
        camera: Intrinsics { fx: 262.5, fy: 262.5, cx: 159.5, cy: 119.5 },
        pose: (seed != 9).then(|| Pose::new(Rot::identity(), Vec3::new(seed as f64, 0.5, -1.25))),
        features: Features {
            width: 320,
            height: 240,
            keypoints: (0..n).map(|i| [i as f32 * 1.5, seed as f32]).collect(),
            descriptors: (0..n * DESCRIPTOR_LEN).map(|i| (i as u8).wrapping_mul(seed)).collect(),
        },
    }
}

/// The fingerprint `localize --resume` records: the same records give the
/// same one, wherever the file lies and however it was opened; one byte of
/// one descriptor, or the same records in another order, another.
#[test]
fn feature_file_fingerprints_follow_every_record_byte() {
    let dir = temp_dir("feature_file_fingerprint");
    let (a, b) = (record("seq-01/a.png", 3, 2), record("seq-01/b.png", 2, 5));
    let fingerprint = |name: &str, records: &[FeatureRecord]| {
        let path = dir.join(name);
        feature_file::write(&path, None, records).unwrap();
        let on_disk = FeatureFile::open(&path).unwrap().fingerprint();
        assert_eq!(FeatureFile::from_bytes(name, std::fs::read(&path).unwrap()).unwrap().fingerprint(), on_disk);
        on_disk
    };
    let first = fingerprint("one.features", &[a.clone(), b.clone()]);
    assert_eq!(fingerprint("two.features", &[a.clone(), b.clone()]), first);
    assert_ne!(fingerprint("swapped.features", &[b.clone(), a.clone()]), first);
    let mut changed = b.clone();
    changed.features.descriptors[7] ^= 1;
    assert_ne!(fingerprint("changed.features", &[a.clone(), changed]), first);
    assert_ne!(fingerprint("fewer.features", &[a]), first);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn feature_file_round_trip_append_and_damage() {
    let dir = temp_dir("feature_file");
    let path = dir.join("m.features");
    let first = [record("room0/seq-01/a.png", 3, 7), record("room0/seq-01/b.png", 0, 9)];
    feature_file::write(&path, None, &first).unwrap();
    // map add: the old records are kept, new ones appended.
    let second = [record("room1/seq-01/c d.png", 5, 11)];
    feature_file::write(&path, Some(&path), &second).unwrap();
    let mut file = FeatureFile::open(&path).unwrap();
    assert_eq!((file.images(), file.keypoints()), (3, 8));
    for r in first.iter().chain(&second) {
        assert_eq!(file.read(&r.path).unwrap().as_ref(), Some(r));
    }
    assert_eq!(file.read(Path::new("elsewhere.png")).unwrap(), None);
    assert_eq!(file.cameras_at(320, 240).len(), 1);
    assert!(file.cameras_at(640, 480).is_empty());

    let bytes = std::fs::read(&path).unwrap();
    // A flipped byte inside a record: found when that record is read, named.
    let mut flipped = bytes.clone();
    flipped[60] ^= 0x40;
    let damaged = dir.join("flipped.features");
    std::fs::write(&damaged, &flipped).unwrap();
    match FeatureFile::open(&damaged) {
        Ok(mut f) => {
            let e = f.read(Path::new("room0/seq-01/a.png")).map(|_| ()).unwrap_err().to_string();
            assert!(e.contains("flipped.features") && e.contains("checksum"), "{e}");
        }
        Err(e) => assert!(e.to_string().contains("flipped.features"), "{e}"),
    }
    // Truncated, and not a feature file at all.
    let cut = dir.join("cut.features");
    std::fs::write(&cut, &bytes[..bytes.len() - 5]).unwrap();
    let e = FeatureFile::open(&cut).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("cut.features") && e.contains("truncated"), "{e}");
    let junk = dir.join("junk.features");
    std::fs::write(&junk, b"PAIRLOC-MAP\0....").unwrap();
    assert!(FeatureFile::open(&junk).map(|_| ()).unwrap_err().to_string().contains("not a pairloc feature file"));
    // The same bytes held in memory (a browser's download) read the same,
    // and their damage is named by the given name.
    let mut in_memory = FeatureFile::from_bytes("download.features", bytes.clone()).unwrap();
    assert_eq!((in_memory.images(), in_memory.keypoints()), (3, 8));
    for r in first.iter().chain(&second) {
        assert_eq!(in_memory.read(&r.path).unwrap().as_ref(), Some(r));
    }
    let e = FeatureFile::from_bytes("download.features", bytes[..bytes.len() - 5].to_vec()).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("download.features") && e.contains("truncated"), "{e}");
}

/// One record in the layout of feature files of version 1 (no pose).
fn version_1_record(path: &str, keypoints: &[[f32; 2]], descriptors: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(&(path.len() as u32).to_le_bytes());
    out.extend_from_slice(path.as_bytes());
    out.extend_from_slice(&320u32.to_le_bytes());
    out.extend_from_slice(&240u32.to_le_bytes());
    for v in [262.5f64, 262.5, 159.5, 119.5] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&(keypoints.len() as u32).to_le_bytes());
    for p in keypoints {
        out.extend_from_slice(&p[0].to_le_bytes());
        out.extend_from_slice(&p[1].to_le_bytes());
    }
    out.extend_from_slice(descriptors);
    let sum = pairloc::hash::hash64(&out);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

/// Records carry the map's pose of their image, so that a feature file
/// beside another map whose images share its paths (two datasets of one
/// layout) is refused, naming the file and the image, where it would have
/// given every candidate another image's keypoints; a pose damaged on disk
/// is said as damage. A file of version 1
/// (no poses) is still read, and `map add`'s append rewrites it in the
/// current version, its records' poses unknown.
#[test]
fn feature_records_bind_to_their_map_poses_and_version_1_files_still_read() {
    let dir = temp_dir("feature_file_poses");
    let old = dir.join("old.features");
    let descriptors: Vec<u8> = (0..2 * DESCRIPTOR_LEN).map(|i| i as u8).collect();
    let mut bytes = b"PAIRLOC-FEAT".to_vec();
    bytes.extend_from_slice(&1u32.to_le_bytes());
    bytes.extend_from_slice(&version_1_record("seq-01/a.png", &[[1.5, 2.0], [3.0, 4.5]], &descriptors));
    std::fs::write(&old, &bytes).unwrap();
    let mut file = FeatureFile::open(&old).unwrap();
    let read = file.read(Path::new("seq-01/a.png")).unwrap().unwrap();
    assert_eq!((read.pose, read.features.keypoints.clone(), read.features.descriptors.clone()), (None, vec![[1.5, 2.0], [3.0, 4.5]], descriptors.clone()));
    let anywhere = Pose::new(Rot::identity(), Vec3::new(7.0, 7.0, 7.0));
    file.check_made_for([(Path::new("seq-01/a.png"), &anywhere)]).unwrap();

    // Appending upgrades the file: the old record kept (its pose unknown), the new one with its pose.
    let fresh = record("seq-01/b.png", 2, 3);
    feature_file::write(&old, Some(&old), std::slice::from_ref(&fresh)).unwrap();
    let upgraded = std::fs::read(&old).unwrap();
    assert_eq!(upgraded[12..16], feature_file::FORMAT_VERSION.to_le_bytes());
    let mut file = FeatureFile::open(&old).unwrap();
    // The old record's pose stays unknown, said so (the CLI warns).
    assert_eq!((file.records_without_pose(), file.images()), (1, 2));
    assert_eq!(file.read(Path::new("seq-01/a.png")).unwrap().unwrap(), read);
    assert_eq!(file.read(&fresh.path).unwrap().unwrap(), fresh);

    // The map's pose of each image: its own passes, rounding's passes,
    // another image's (a metre or a degree away) is named.
    let own = fresh.pose.unwrap();
    let rounded = Pose::new(own.rotation, own.center + Vec3::new(1e-12, 0.0, 0.0));
    file.check_made_for([(Path::new("seq-01/b.png"), &own), (Path::new("seq-01/a.png"), &anywhere)]).unwrap();
    file.check_made_for([(Path::new("seq-01/b.png"), &rounded)]).unwrap();
    let moved = Pose::new(own.rotation, own.center + Vec3::new(0.0, 1.0, 0.0));
    let turned = Pose::new(Rot::from_euler_angles(0.0, 1f64.to_radians(), 0.0), own.center);
    for other in [moved, turned] {
        let e = file.check_made_for([(Path::new("seq-01/b.png"), &other)]).unwrap_err().to_string();
        assert!(e.contains("old.features") && e.contains("seq-01/b.png") && e.contains("another map"), "{e}");
    }
    // Images the file has no record of are not its to check.
    file.check_made_for([(Path::new("seq-02/c.png"), &anywhere)]).unwrap();

    // A flipped byte in a record's pose (the centre's x, after the path,
    // the size and the intrinsics) is damage, said as such: the record's
    // checksum no longer holds, and it is not another map's image.
    let damaged = dir.join("damaged.features");
    let mut bytes = upgraded.clone();
    let path_at = bytes.windows(12).position(|w| w == b"seq-01/b.png").expect("b.png's record");
    bytes[path_at + 12 + 8 + 32 + 4 * 8 + 7] ^= 0x40;
    std::fs::write(&damaged, &bytes).unwrap();
    let mut file = FeatureFile::open(&damaged).unwrap();
    let e = file.check_made_for([(Path::new("seq-01/b.png"), &own)]).unwrap_err().to_string();
    assert!(e.contains("damaged.features") && e.contains("seq-01/b.png") && e.contains("checksum") && !e.contains("another map"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
