//! Geometric relative poses end to end through the CLI, checked against
//! the renderer's true poses (computed independently of pairloc's
//! localization): `map build` stores features, `localize --relpose
//! geometric` gives poses within centimetres and says how each was made;
//! bad inputs give clear errors or stated fallbacks.

mod common;

use common::*;
use pairloc::data::seven_scenes::{self, Split};
use pairloc::eval::pose_error;
use pairloc::synth::{generate, SynthOptions};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

const WEIGHTS: &str = "synthetic:resnet18";

fn run(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_pairloc"))
        .args(args)
        .env("XDG_RUNTIME_DIR", std::env::var("XDG_RUNTIME_DIR").unwrap_or_else(|_| "/tmp".into()))
        .output()
        .unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned())
}

/// One room at 640x480: walks 1-16 mapped (10 frames each, from all
/// around the room: triangulation needs map images at different places
/// seeing what the query sees), walk 17 queried.
fn render(dir: &Path) {
    let options = SynthOptions { rooms: 1, frames: 170, width: 640, height: 480, train_sequences: 16, test_sequences: 1, ..Default::default() };
    generate(&gpu(), dir, &options, |_, _| {}).unwrap();
}

/// `localize --relpose geometric --pose POSE` on `queries`: (median m,
/// median deg, geometric pairs, poses from the all-matches solve).
fn localize_and_score(dir: &Path, map: &Path, queries: &Path, truth: &std::collections::HashMap<PathBuf, pairloc::geometry::Pose>, pose: &str) -> (f64, f64, usize, usize) {
    let out = dir.join(format!("r-{pose}.jsonl"));
    let (ok, _, err) = run(&["localize", "--relpose", "geometric", "--pose", pose, "--candidates", "32", "--map", s(map), "--weights", WEIGHTS, "--dir", s(queries), "--out", s(&out)]);
    assert!(ok, "{err}");
    let (mut errors, mut geometric, mut solved) = (Vec::new(), 0, 0);
    for line in std::fs::read_to_string(&out).unwrap().lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v["relpose"], "geometric");
        let p: Vec<f64> = v["position"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        let q: Vec<f64> = v["rotation"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        let pose = pairloc::geometry::Pose::new(pairloc::geometry::quat_from_wxyz([q[0], q[1], q[2], q[3]]).unwrap(), pairloc::geometry::Vec3::new(p[0], p[1], p[2]));
        let image = PathBuf::from(v["image"].as_str().unwrap());
        errors.push(pose_error(&pose, &truth[&image]));
        for n in v["neighbours"].as_array().unwrap() {
            let source = n["source"].as_str().unwrap();
            assert!(["geometric", "rotation_only", "retrieval"].contains(&source), "{n}");
            if source == "geometric" {
                geometric += 1;
                assert!(n["inliers"].as_u64().unwrap() >= 15, "{n}");
            }
        }
        if v["pose_source"] == "all_matches" {
            solved += 1;
            assert!(v["sigma_m"].as_f64().unwrap() > 0.0 && v["views"].as_u64().unwrap() >= 2, "{v}");
        } else {
            assert!(v["sigma_m"].is_null() && !v["good"].as_bool().unwrap(), "{v}");
        }
    }
    assert_eq!(errors.len(), 10);
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    (median(errors.iter().map(|e| e.0).collect()), median(errors.iter().map(|e| e.1).collect()), geometric, solved)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn geometric_localization_end_to_end() {
    let dir = temp_dir("geometric_localize");
    let data = dir.join("data");
    render(&data);
    let map = dir.join("m.map");
    let (ok, _, err) = run(&["map", "build", "--weights", WEIGHTS, "--dataset", s(&data), "--out", s(&map)]);
    assert!(ok, "{err}");
    assert!(dir.join("m.features").is_file(), "{err}");
    let (ok, info, _) = run(&["map", "info", "--map", s(&map)]);
    assert!(ok && info.contains("features:       160 of 160 images"), "{info}");

    // Most map images candidates (32, the most retrieval returns): the
    // geometry picks the neighbours (the synthetic weights' retrieval means
    // little).
    let queries = data.join("room0/seq-17");
    let truth: std::collections::HashMap<PathBuf, _> = seven_scenes::read(&data, Split::Test).unwrap().into_iter().map(|i| (i.path, i.pose)).collect();
    let all = localize_and_score(&dir, &map, &queries, &truth, "all-matches");
    let fusion = localize_and_score(&dir, &map, &queries, &truth, "fusion");
    eprintln!("geometric, 10 queries: all matches {all:?}, fusion {fusion:?} (median m, median deg, geometric pairs of 50, solved)");
    // Measured: fusion 0.082 m / 1.67 deg (the fused rotation is the
    // consensus winner's, not an average, unless hypotheses tie); all
    // matches 0.085 m / 1.44 deg (this room's pairs are poor: fusion's
    // rotation is no better). A convention error costs metres and tens of
    // degrees; the learned head here is noise.
    assert!(fusion.0 < 0.15 && fusion.1 < 3.0, "fusion: median {} m / {} deg", fusion.0, fusion.1);
    assert!(all.0 < 0.11 && all.1 < 1.9, "all matches: median {} m / {} deg", all.0, all.1);
    assert!(all.2 >= 35 && fusion.2 >= 35, "geometric pairs of 50: {} and {}", all.2, fusion.2);
    assert!(all.3 >= 8 && fusion.3 == 0, "solved over all matches: {} of 10, and {} with --pose fusion", all.3, fusion.3);

    // The query camera disagreeing with the photos' size is named.
    let (ok, _, err) = run(&["localize", "--relpose", "geometric", "--intrinsics", "525,525,319.5,239.5,640,360", "--map", s(&map), "--weights", WEIGHTS, "--dir", s(&queries), "--out", s(&dir.join("x.csv"))]);
    assert!(!ok && err.contains("640x480") && err.contains("640x360"), "{err}");

    // A photo of a size the map holds no camera for, among others: it is
    // skipped and named, the others of its batch are localized.
    let mixed = dir.join("mixed");
    std::fs::create_dir_all(&mixed).unwrap();
    let frame = image::open(queries.join("frame-000000.color.png")).unwrap();
    frame.save(mixed.join("a.png")).unwrap();
    frame.crop_imm(0, 0, 600, 400).save(mixed.join("b.png")).unwrap();
    frame.save(mixed.join("c.png")).unwrap();
    let out = dir.join("mixed.csv");
    let (ok, _, err) = run(&["localize", "--relpose", "geometric", "--map", s(&map), "--weights", WEIGHTS, "--dir", s(&mixed), "--out", s(&out)]);
    assert!(ok && err.contains("skipped") && err.contains("b.png") && err.contains("600x400") && err.contains("localized 2 images, skipped 1"), "{err}");
    let rows: Vec<String> = std::fs::read_to_string(&out).unwrap().lines().skip(1).map(|l| l.split(',').next().unwrap().to_string()).collect();
    assert_eq!(rows, [s(&mixed.join("a.png")), s(&mixed.join("c.png"))]);

    // A photo with no texture: no features, a stated fallback (the best
    // retrieved image's pose, source "retrieval"), not an error.
    let flat = dir.join("flat");
    std::fs::create_dir_all(&flat).unwrap();
    image::RgbImage::from_pixel(640, 480, image::Rgb([128, 128, 128])).save(flat.join("grey.png")).unwrap();
    let out = dir.join("flat.jsonl");
    let (ok, _, err) = run(&["localize", "--relpose", "geometric", "--map", s(&map), "--weights", WEIGHTS, "--dir", s(&flat), "--out", s(&out)]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(std::fs::read_to_string(&out).unwrap().lines().next().unwrap()).unwrap();
    assert_eq!(v["neighbours"][0]["source"], "retrieval", "{v}");
}

#[test]
fn a_map_without_features_serves_learned_poses_until_map_add_gives_it_features() {
    let dir = temp_dir("geometric_no_features");
    let data = dir.join("data");
    let options = SynthOptions { rooms: 1, frames: 12, width: 640, height: 480, train_sequences: 1, test_sequences: 1, ..Default::default() };
    generate(&gpu(), &data, &options, |_, _| {}).unwrap();
    let map = dir.join("m.map");
    let (ok, _, err) = run(&["map", "build", "--no-features", "--weights", WEIGHTS, "--dataset", s(&data), "--out", s(&map)]);
    assert!(ok, "{err}");
    let queries = data.join("room0/seq-02");
    let out = dir.join("r.csv");
    let (ok, _, err) = run(&["localize", "--relpose", "geometric", "--map", s(&map), "--weights", WEIGHTS, "--dir", s(&queries), "--out", s(&out)]);
    assert!(!ok && err.contains("m.features") && err.contains("pairloc map add"), "{err}");
    // The default for a map without features is learned.
    let (ok, _, err) = run(&["localize", "--map", s(&map), "--weights", WEIGHTS, "--dir", s(&queries), "--out", s(&out)]);
    assert!(ok, "{err}");
    assert!(std::fs::read_to_string(&out).unwrap().lines().nth(1).unwrap().contains(",learned,"));
    // map add on the same dataset adds the features; hybrid becomes the default.
    let (ok, _, err) = run(&["map", "add", "--weights", WEIGHTS, "--dataset", s(&data), "--map", s(&map)]);
    assert!(ok && dir.join("m.features").is_file(), "{err}");
    let (ok, _, err) = run(&["localize", "--map", s(&map), "--weights", WEIGHTS, "--dir", s(&queries), "--out", s(&out)]);
    assert!(ok, "{err}");
    assert!(std::fs::read_to_string(&out).unwrap().lines().nth(1).unwrap().contains(",hybrid,"));
    // A map built anew in its place takes the features of the map it
    // replaces away (they may be of other pixels under the same paths):
    // learned is the default again.
    let (ok, _, err) = run(&["map", "build", "--no-features", "--weights", WEIGHTS, "--dataset", s(&data), "--out", s(&map)]);
    assert!(ok && err.contains("removed") && err.contains("m.features"), "{err}");
    assert!(!dir.join("m.features").exists());
    let (ok, _, err) = run(&["localize", "--map", s(&map), "--weights", WEIGHTS, "--dir", s(&queries), "--out", s(&out)]);
    assert!(ok, "{err}");
    assert!(std::fs::read_to_string(&out).unwrap().lines().nth(1).unwrap().contains(",learned,"));
    // A dataset without intrinsics: the map is built, without features, and says so.
    std::fs::remove_file(data.join("intrinsics.txt")).unwrap();
    let (ok, _, err) = run(&["map", "build", "--weights", WEIGHTS, "--dataset", s(&data), "--out", s(&dir.join("n.map"))]);
    assert!(ok && err.contains("no local features") && err.contains("--intrinsics"), "{err}");
    assert!(!dir.join("n.features").exists());
}

/// Two datasets of one layout share their image paths (as every 7-Scenes
/// scene's `seq-01/...` do), and a map names its images by path:
/// - a feature file beside another map is refused by `localize` and by
///   `map add`, naming it, where its records would have given every
///   candidate another image's keypoints; the map's own file is read;
/// - `map add` of the other dataset is refused, naming its image, where
///   it used to add nothing and say so as a success.
/// Neither refusal changes a file.
#[test]
fn another_datasets_images_under_the_same_paths_are_refused() {
    let dir = temp_dir("geometric_foreign_features");
    for (name, seed) in [("a", 1), ("b", 2)] {
        let options = SynthOptions { rooms: 1, frames: 12, width: 320, height: 240, train_sequences: 1, test_sequences: 1, seed, ..Default::default() };
        generate(&gpu(), &dir.join(name), &options, |_, _| {}).unwrap();
        let (ok, _, err) = run(&["map", "build", "--weights", WEIGHTS, "--dataset", s(&dir.join(name)), "--out", s(&dir.join(format!("{name}.map")))]);
        assert!(ok && dir.join(format!("{name}.features")).is_file(), "{err}");
    }
    let (map, features) = (dir.join("a.map"), dir.join("a.features"));
    let localize = || run(&["localize", "--relpose", "geometric", "--map", s(&map), "--weights", WEIGHTS, "--dir", s(&dir.join("a/room0/seq-02")), "--out", s(&dir.join("r.csv"))]);
    let (ok, _, err) = localize();
    assert!(ok && !err.contains("hold no pose"), "{err}");
    // Resuming in a geometric mode: the feature file's contents and the
    // geometric options are the run's too.
    let out = dir.join("r.csv");
    let record = std::fs::read_to_string(pairloc::data::run_record::path_for(&out)).unwrap();
    assert!(record.contains("\nrelpose\tgeometric\n") && record.contains("\ncandidates\t30\n") && record.contains("\nfeatures\t"), "{record}");
    let cut: String = std::fs::read_to_string(&out).unwrap().split_inclusive('\n').take(2).collect();
    std::fs::write(&out, &cut).unwrap();
    let resume = |extra: &[&str]| run(&[&["localize", "--relpose", "geometric", "--map", s(&map), "--weights", WEIGHTS, "--dir", s(&dir.join("a/room0/seq-02")), "--out", s(&out), "--resume"], extra].concat());
    let (ok, _, err) = resume(&["--candidates", "10"]);
    assert!(!ok && err.contains("candidates: 30 then, 10 now"), "{err}");
    let (ok, _, err) = run(&["map", "build", "--weights", WEIGHTS, "--dataset", s(&dir.join("a")), "--out", s(&map), "--max-keypoints", "300"]);
    assert!(ok, "{err}");
    let (ok, _, err) = resume(&[]);
    assert!(!ok && err.contains("features: ") && err.contains("Left as it was"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), cut);
    // Records of an older pairloc hold no pose, so nothing can check them: said so.
    let mut file = pairloc::data::feature_file::FeatureFile::open(&features).unwrap();
    let entries = pairloc::data::map_file::Map::read(&map).unwrap().entries;
    let unposed: Vec<_> = entries.iter().map(|e| pairloc::data::feature_file::FeatureRecord { pose: None, ..file.read(&e.path).unwrap().unwrap() }).collect();
    pairloc::data::feature_file::write(&features, None, &unposed).unwrap();
    let (ok, _, err) = localize();
    assert!(ok && err.contains(&format!("warning: feature file {}: {n} of its {n} records hold no pose", features.display(), n = entries.len())), "{err}");
    std::fs::copy(dir.join("b.features"), &features).unwrap();
    let (ok, _, err) = localize();
    assert!(!ok && err.contains("a.features") && err.contains("another map"), "{err}");
    let before = std::fs::read(&features).unwrap();
    let (ok, _, err) = run(&["map", "add", "--weights", WEIGHTS, "--dataset", s(&dir.join("a")), "--map", s(&map)]);
    assert!(!ok && err.contains("a.features") && err.contains("another map"), "{err}");
    assert_eq!(std::fs::read(&features).unwrap(), before, "the refused file is left as it was");
    std::fs::copy(dir.join("b.map"), &map).unwrap();
    let mapped = std::fs::read(&map).unwrap();
    let (ok, _, err) = run(&["map", "add", "--weights", WEIGHTS, "--dataset", s(&dir.join("a")), "--map", s(&map)]);
    assert!(!ok && err.contains("frame-000000.color.png") && err.contains("another image under the same path"), "{err}");
    assert_eq!(std::fs::read(&map).unwrap(), mapped, "the refused map is left as it was");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The GPU-resident path, where the query's SIFT runs on its own thread
/// (and on lavapipe its own device) beside the backbone submission, gives
/// what the staged path gives, SIFT after retrieval: the same verified
/// pairs and poses, frame by frame in hybrid mode; and its times count the
/// overlap once.
#[test]
fn query_features_beside_the_submission_change_nothing() {
    use pairloc::data::feature_file::FeatureFile;
    use pairloc::localizer::{Localizer, LocalizerOptions, RelPoseMode};
    let dir = temp_dir("geometric-beside");
    let options = SynthOptions { rooms: 1, frames: 48, width: 640, height: 480, train_sequences: 5, test_sequences: 1, ..Default::default() };
    generate(&gpu(), &dir, &options, |_, _| {}).unwrap();
    let (model, map, path) = mapped_with_features(&dir);
    let queries = seven_scenes::read(&dir, Split::Test).unwrap();
    let run = |resident: bool| {
        let options = LocalizerOptions { gpu_resident: resident, relpose: Some(RelPoseMode::Hybrid), ..LocalizerOptions::default() };
        let mut localizer = Localizer::new(gpu(), &model.backbone, model.head.as_ref(), &map, options).unwrap().with_features(FeatureFile::open(&path).unwrap()).unwrap();
        queries.iter().map(|q| localizer.localize(&pairloc::nn::preprocess::load(&q.path).unwrap()).unwrap()).collect::<Vec<_>>()
    };
    let (beside, staged) = (run(true), run(false));
    let mut verified = 0;
    for (b, s) in beside.iter().zip(&staged) {
        assert_eq!(b.retrieved.iter().map(|h| h.index).collect::<Vec<_>>(), s.retrieved.iter().map(|h| h.index).collect::<Vec<_>>());
        assert_eq!(b.evidence.iter().map(|e| (e.source, e.inliers)).collect::<Vec<_>>(), s.evidence.iter().map(|e| (e.source, e.inliers)).collect::<Vec<_>>());
        assert_eq!((b.source, b.solved.map(|x| x.inliers)), (s.source, s.solved.map(|x| x.inliers)));
        // The same features and pairs: the same pose to the last bits that
        // the paths' retrieval scores (4.8e-7 apart, tests/localize.rs) can reach.
        let (m, deg) = pose_error(&b.pose, &s.pose);
        assert!(m < 1e-9 && deg < 1e-7, "{m} m, {deg} deg");
        verified += b.evidence.iter().filter(|e| e.inliers > 0).count();
        // The rounds that ran: whole rounds of the best retrieved, or all of them.
        let round = pairloc::relpose::GeometryOptions::default().round;
        assert_eq!(b.checked, s.checked);
        assert!(b.checked > 0 && b.checked <= b.retrieved.len() && (b.checked % round == 0 || b.checked == b.retrieved.len()), "{} of {} checked", b.checked, b.retrieved.len());
        assert!(b.evidence.iter().filter(|e| e.inliers > 0).count() <= b.checked);
        // Features ran beside the submission: both timed, the shared time counted once.
        assert!(b.times.features > Duration::ZERO && b.times.resident > Duration::ZERO && b.times.overlap > Duration::ZERO);
        assert!(b.times.overlap <= b.times.features.min(b.times.resident));
        let sum: Duration = b.times.stages().iter().map(|s| s.1).sum();
        assert_eq!(b.times.total(), sum - b.times.overlap);
        assert!(s.times.overlap.is_zero());
    }
    eprintln!("{} frames, {verified} verified pairs, the same on both paths", queries.len());
    assert!(verified >= queries.len(), "{verified} verified pairs over {} frames: the comparison would prove little", queries.len());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The bundled model, the map of `dir`'s training split through the
/// library, and its features file (`dir/m.features`).
fn mapped_with_features(dir: &Path) -> (pairloc::nn::model::Model, pairloc::data::map_file::Map, PathBuf) {
    let model = pairloc::nn::model::Model::load(concat!(env!("CARGO_MANIFEST_DIR"), "/models/pairloc-synth-r18.safetensors")).unwrap();
    let train = seven_scenes::read(dir, Split::Train).unwrap();
    let map = pairloc::mapping::build_map(gpu(), &model, model.preprocess_or(None, None), &train, dir, 8, pairloc::batch::OnBadImage::Fail, &mut |_, _| {}).unwrap();
    let records = pairloc::mapping::extract_features(&gpu(), &map, &train, dir, None, Default::default(), &|_| false, &mut |_, _| {}).unwrap();
    let path = dir.join("m.features");
    pairloc::data::feature_file::write(&path, None, &records).unwrap();
    (model, map, path)
}

/// `map build`'s one pass, the encoder beside SIFT, makes what the two
/// passes one after the other make, to the byte; an image neither can
/// read is left out of both (or fails the build), and an image without
/// intrinsics fails the features by name while the map stays whole.
#[test]
fn the_map_built_beside_its_features_is_the_two_passes_map() {
    use pairloc::batch::OnBadImage;
    use pairloc::mapping::{build_map, build_map_beside_features, extract_features};
    let dir = temp_dir("geometric-map-beside");
    let options = SynthOptions { rooms: 1, frames: 12, width: 320, height: 240, train_sequences: 1, test_sequences: 1, ..Default::default() };
    generate(&gpu(), &dir, &options, |_, _| {}).unwrap();
    let model = pairloc::nn::model::Model::load(concat!(env!("CARGO_MANIFEST_DIR"), "/models/pairloc-synth-r18.safetensors")).unwrap();
    let prep = model.preprocess_or(None, None);
    let mut images = seven_scenes::read(&dir, Split::Train).unwrap();
    assert!(images.len() >= 6 && images.iter().all(|i| i.camera.is_some()));
    let beside = |images: &[pairloc::data::poses::PosedImage], on_bad| {
        build_map_beside_features(gpu(), &model, prep, images, &dir, 4, on_bad, None, Default::default(), &mut |_, _| {}, &mut |_, _| {})
    };

    let one_pass = beside(&images, OnBadImage::Fail).unwrap();
    let map = build_map(gpu(), &model, prep, &images, &dir, 4, OnBadImage::Fail, &mut |_, _| {}).unwrap();
    let records = extract_features(&gpu(), &map, &images, &dir, None, Default::default(), &|_| false, &mut |_, _| {}).unwrap();
    assert_eq!(one_pass.map, map);
    assert_eq!(one_pass.features.unwrap(), records);
    assert!(records.iter().all(|r| !r.features.keypoints.is_empty()), "renders with texture: the comparison covers keypoints");

    // One image unreadable: skipped (and reported once, by the encoder) from both, or the build's error.
    let bad = images[2].path.clone();
    std::fs::write(&bad, b"not a png").unwrap();
    let reported = std::cell::RefCell::new(Vec::new());
    let mut report = |p: &Path, _: &pairloc::Error| reported.borrow_mut().push(p.to_path_buf());
    let skipped = beside(&images, OnBadImage::Skip(&mut report)).unwrap();
    assert_eq!(*reported.borrow(), std::slice::from_ref(&bad));
    let names = |paths: Vec<&Path>| paths.into_iter().map(Path::to_path_buf).collect::<Vec<_>>();
    let kept = names(skipped.map.entries.iter().map(|e| e.path.as_path()).collect());
    assert_eq!(kept.len(), images.len() - 1);
    assert_eq!(names(skipped.features.unwrap().iter().map(|r| r.path.as_path()).collect()), kept);
    let failed = beside(&images, OnBadImage::Fail).err().expect("an unreadable image fails the build");
    assert!(failed.to_string().contains(bad.file_name().unwrap().to_str().unwrap()), "{failed}");

    // No intrinsics for one image: the features' error names it; the map is whole.
    std::fs::copy(&images[0].path, &bad).unwrap();
    let lacking = images[4].path.clone();
    images[4].camera = None;
    let built = beside(&images, OnBadImage::Fail).unwrap();
    assert_eq!(built.map.entries.len(), images.len());
    let e = built.features.expect_err("an image without intrinsics fails the features");
    assert!(e.to_string().contains(s(&lacking)) && e.to_string().contains("--intrinsics"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A photo at five times the map's resolution (a phone's against a map
/// of video frames): SIFT sees it at the map's scale, its keypoints given
/// back in the photo's pixels, and it is localized as the frame itself
/// is; described as given (`match_query_scale` off: scaled only to
/// `max_image_side`, 2.5x the map's pixels) its pairs verify far less.
#[test]
fn a_photo_five_times_the_maps_resolution_is_described_at_the_maps_scale() {
    use pairloc::data::feature_file::FeatureFile;
    use pairloc::geometry::camera::{Camera, Intrinsics};
    use pairloc::localizer::{Localizer, LocalizerOptions, RelPoseMode};
    let dir = temp_dir("geometric-large-photo");
    render(&dir);
    let (model, map, path) = mapped_with_features(&dir);
    // The renderer's camera at 640x480 (its intrinsics.txt), scaled to each photo by the localizer.
    let k = Intrinsics { fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 };
    let frames = seven_scenes::read(&dir, Split::Test).unwrap();
    let at = |p: &Path, times: u32| {
        let small = image::open(p).unwrap().to_rgb8();
        let big = image::imageops::resize(&small, times * 640, times * 480, image::imageops::FilterType::CatmullRom);
        pairloc::nn::preprocess::Rgb8 { width: big.width() as usize, height: big.height() as usize, pixels: big.into_raw() }
    };
    let localize = |queries: &[&pairloc::data::poses::PosedImage], times: u32, match_query_scale: bool| {
        let mut options = LocalizerOptions { relpose: Some(RelPoseMode::Hybrid), ..LocalizerOptions::default() };
        options.geometry.query_camera = Some(Camera::pinhole(k, Some((640, 480))));
        options.geometry.match_query_scale = match_query_scale;
        let mut localizer = Localizer::new(gpu(), &model.backbone, model.head.as_ref(), &map, options).unwrap().with_features(FeatureFile::open(&path).unwrap()).unwrap();
        queries.iter().map(|q| localizer.localize(&at(&q.path, times)).unwrap()).collect::<Vec<_>>()
    };
    // The frames this small map localizes as they were rendered, four of them.
    let all: Vec<&pairloc::data::poses::PosedImage> = frames.iter().collect();
    let as_rendered = localize(&all, 1, true);
    let queries: Vec<_> = all.iter().zip(&as_rendered).filter(|(q, l)| l.solved.is_some() && pose_error(&l.pose, &q.pose).0 < 0.05).map(|(q, _)| *q).take(4).collect();
    assert!(queries.len() >= 2, "{} of {} frames localized as rendered: the comparison would prove little", queries.len(), all.len());
    let inliers = |found: &[pairloc::localizer::Localization]| found.iter().map(|l| l.solved.map_or(0, |s| s.inliers)).sum::<usize>();
    let (scaled, native) = (localize(&queries, 5, true), localize(&queries, 5, false));
    for (q, l) in queries.iter().zip(&scaled) {
        let (m, deg) = pose_error(&l.pose, &q.pose);
        eprintln!("{}: {m:.3} m {deg:.2} deg, {} inliers", q.path.display(), l.solved.map_or(0, |s| s.inliers));
        assert!(l.solved.is_some() && m < 0.05 && deg < 1.0, "{}: {m} m, {deg} deg from {:?}", q.path.display(), l.source);
    }
    assert!(inliers(&scaled) > 2 * inliers(&native), "{} inliers scaled, {} at full size", inliers(&scaled), inliers(&native));
    let _ = std::fs::remove_dir_all(&dir);
}
