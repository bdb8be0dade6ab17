//! End to end on a small dataset in 7-Scenes layout: build a map, localize
//! the test split, evaluate; results files, bad images, resume.

mod common;

use common::*;
use pairloc::data::dataset;
use pairloc::data::map_file::Map;
use pairloc::data::run_record;
use pairloc::data::results::{complete_records, format_record, ConfidenceRecord, NeighbourRecord, Record, ResultFormat};
use pairloc::data::seven_scenes::Split;
use pairloc::eval::evaluate;
use pairloc::localizer::{Localizer, LocalizerOptions};
use pairloc::nn::model::Model;
use std::process::Command;

const WEIGHTS: &str = "synthetic:resnet18";

fn fixture_map() -> Map {
    seven_scenes_fixture_map(WEIGHTS)
}

#[test]
fn evaluation_reports_what_the_fusion_gives() {
    let map = fixture_map();
    assert_eq!(map.entries.len(), 6);
    let Model { backbone, head, .. } = Model::load(WEIGHTS).unwrap();
    let options = LocalizerOptions::default();
    let mut localizer = Localizer::new(gpu(), &backbone, head.as_ref(), &map, options).unwrap();
    let test = dataset::load(&fixture("datasets/seven_scenes"), Split::Test, None, None).unwrap();
    let poses: Vec<_> = map.entries.iter().map(|e| e.pose).collect();
    let report = evaluate(&mut localizer, &test, &poses, 5, false, 3, &mut |_, _| {}).unwrap();
    assert_eq!(report.scenes.iter().map(|s| (s.scene.as_str(), s.pairloc.images)).collect::<Vec<_>>(), vec![("chess", 2), ("fire", 2)]);
    assert_eq!(report.overall.pairloc.images, 4);
    // Each image again, one by one, checked against geometry computed here
    // from first principles rather than by the library's retrieval, fusion
    // or error code.
    let mut engine = pairloc::nn::resnet::Engine::new(gpu(), &backbone).unwrap();
    let mut errors = Vec::new();
    for t in &test {
        let image = pairloc::nn::preprocess::load(&t.path).unwrap();
        let loc = localizer.localize(&image).unwrap();
        assert_eq!(loc.neighbours.len(), 5);
        check_retrieval(&mut engine, &map, &image, &loc);
        check_fusion(&loc, &poses);
        errors.push((t.scene.clone(), independent_pose_error(&loc.pose, &t.pose)));
    }
    let chess: Vec<(f64, f64)> = errors.iter().filter(|e| e.0 == "chess").map(|e| e.1).collect();
    let got = &report.scenes[0].pairloc;
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        if v.len() % 2 == 1 { v[v.len() / 2] } else { (v[v.len() / 2 - 1] + v[v.len() / 2]) / 2.0 }
    };
    assert!((got.median_translation_m - median(chess.iter().map(|e| e.0).collect())).abs() < 1e-9);
    assert!((got.median_rotation_deg - median(chess.iter().map(|e| e.1).collect())).abs() < 1e-6);
    // Oracle: neighbours are the map images nearest by true pose.
    let oracle = evaluate(&mut localizer, &test, &poses, 3, true, 4, &mut |_, _| {}).unwrap();
    assert!(oracle.oracle && oracle.overall.pairloc.images == 4);
}

/// The retrieved map images are the top 5 by cosine similarity, computed
/// here in f64 from a fresh encoding of the query and the map's rows.
fn check_retrieval(engine: &mut pairloc::nn::resnet::Engine, map: &Map, image: &pairloc::nn::preprocess::Rgb8, loc: &pairloc::localizer::Localization) {
    let tensor = map.preprocess.tensor(image).unwrap();
    let query = engine.embed_nchw(&tensor, 1, map.preprocess.crop, map.preprocess.crop).unwrap();
    let mut ranked: Vec<(usize, f64)> = map.entries.iter().enumerate().map(|(i, e)| (i, cosine(&query, &e.descriptor))).collect();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
    let got: Vec<usize> = loc.retrieved.iter().take(5).map(|h| h.index as usize).collect();
    assert_eq!(got, ranked[..5].iter().map(|r| r.0).collect::<Vec<_>>());
    for (hit, (_, cos)) in loc.retrieved.iter().zip(&ranked) {
        assert!((hit.score as f64 - cos).abs() < 1e-5, "score {} vs cosine {cos}", hit.score);
    }
}

fn angle_deg(a: &pairloc::geometry::Vec3, b: &pairloc::geometry::Vec3) -> f64 {
    (a.dot(b) / (a.norm() * b.norm())).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The paper's fusion rules, checked from the outcome: a translation that
/// did not fall back has at least `translation_inliers` rays `(C_j, t_j)`
/// pointing within 20 deg of it; one that fell back is a neighbour's
/// centre; a rotation with a consensus has a hypothesis `R_j dR_j` with
/// that many others within 20 deg, and lies within 20 deg of it.
fn check_fusion(loc: &pairloc::localizer::Localization, poses: &[pairloc::geometry::Pose]) {
    let centres: Vec<_> = loc.neighbours.iter().map(|h| poses[h.index as usize].center).collect();
    let f = &loc.fused;
    if f.translation_fallback.is_none() {
        let agreeing = centres.iter().zip(&loc.predictions).filter(|(c, p)| angle_deg(&(loc.pose.center - *c), &p.translation) < 20.0 + 1e-9).count();
        assert!(agreeing >= f.translation_inliers && f.translation_inliers >= 2, "{agreeing} rays agree, {} inliers reported", f.translation_inliers);
    } else {
        assert!(centres.contains(&loc.pose.center), "a translation fallback is a neighbour's centre");
    }
    let hypotheses: Vec<nalgebra::UnitQuaternion<f64>> =
        loc.neighbours.iter().zip(&loc.predictions).map(|(h, p)| poses[h.index as usize].rotation * p.rotation).collect();
    if f.rotation_fallback.is_none() {
        let supported = hypotheses.iter().any(|h| {
            let consensus = hypotheses.iter().filter(|o| h.angle_to(o).to_degrees() < 20.0 + 1e-9).count();
            consensus >= f.rotation_inliers && h.angle_to(&loc.pose.rotation).to_degrees() < 20.0
        });
        assert!(supported, "no hypothesis has the reported consensus of {}", f.rotation_inliers);
    }
}

/// Centre distance, and the rotation angle `2 acos |<q, q_true>|` from the
/// quaternions' coordinates.
fn independent_pose_error(estimate: &pairloc::geometry::Pose, truth: &pairloc::geometry::Pose) -> (f64, f64) {
    let d = estimate.center - truth.center;
    let (a, b) = (estimate.rotation.quaternion().coords, truth.rotation.quaternion().coords);
    ((d.x * d.x + d.y * d.y + d.z * d.z).sqrt(), 2.0 * a.dot(&b).abs().min(1.0).acos().to_degrees())
}

fn pairloc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pairloc"))
}

/// A fresh folder with `m.map` built by the CLI from the 7-Scenes sample;
/// returns (folder, map, dataset).
fn cli_map(name: &str) -> (std::path::PathBuf, std::path::PathBuf, std::path::PathBuf) {
    let dir = temp_dir(name);
    let map = dir.join("m.map");
    let d = fixture("datasets/seven_scenes");
    let (ok, err) = run(&["map", "build", "--weights", WEIGHTS, "--dataset", d.to_str().unwrap(), "--out", map.to_str().unwrap()]);
    assert!(ok, "{err}");
    (dir, map, d)
}

/// `dir/photos`, the test split of dataset `d` as `f0.png`, `f1.png`, ...
fn test_photos(dir: &std::path::Path, d: &std::path::Path) -> std::path::PathBuf {
    let photos = dir.join("photos");
    std::fs::create_dir_all(&photos).unwrap();
    let test = dataset::load(d, Split::Test, None, None).unwrap();
    for (i, t) in test.iter().enumerate() {
        std::fs::copy(&t.path, photos.join(format!("f{i}.png"))).unwrap();
    }
    photos
}

fn run(args: &[&str]) -> (bool, String) {
    let out = pairloc().args(args).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn localize_skips_a_corrupt_image_and_resumes_without_loss_or_duplicates() {
    let (dir, map, d) = cli_map("localize_cli");
    // A folder of 4 test frames and one corrupt file.
    let photos = test_photos(&dir, &d);
    std::fs::write(photos.join("f9_broken.png"), b"\x89PNG broken").unwrap();
    let m = map.to_str().unwrap();
    let p = photos.to_str().unwrap();
    for format in ["csv", "jsonl", "tum", "colmap"] {
        let full = dir.join(format!("full.{format}"));
        let ext_out = full.to_str().unwrap();
        let (ok, err) = run(&["localize", "--map", m, "--weights", WEIGHTS, "--dir", p, "--out", ext_out, "--format", format, "--batch", "3"]);
        assert!(ok, "{err}");
        assert!(err.contains("f9_broken.png") && err.contains("skipped 1"), "{err}");
        let text = std::fs::read_to_string(&full).unwrap();
        let (valid, done) = complete_records(ResultFormat::parse(format).unwrap(), &text);
        assert_eq!((valid, done.len()), (text.len(), 4), "{format}: {text}");
        // Interrupted mid-write: the last record cut in half.
        let cut = dir.join(format!("cut.{format}"));
        let keep = text.len() - text.lines().last().unwrap().len() / 2 - 40.min(text.len() / 3);
        std::fs::write(&cut, &text.as_bytes()[..keep]).unwrap();
        // The run record the interrupted run would have left beside it.
        std::fs::copy(run_record::path_for(&full), run_record::path_for(&cut)).unwrap();
        let (ok, err) = run(&["localize", "--map", m, "--weights", WEIGHTS, "--dir", p, "--out", cut.to_str().unwrap(), "--format", format, "--resume"]);
        assert!(ok, "{err}");
        assert!(!err.contains("warning"), "{err}");
        assert_eq!(std::fs::read_to_string(&cut).unwrap(), text, "{format}: resumed output differs from a full run");
    }
}

/// `--resume` adds records only to a file the same run began: another
/// map's contents, other options, another format or (where records number
/// images) another input list is refused, naming what differs, and the file
/// is left as it was; the same map moved elsewhere goes on.
#[test]
fn resume_goes_on_only_with_the_run_that_began_the_file() {
    let (dir, map, d) = cli_map("localize_resume_run");
    let photos = test_photos(&dir, &d);
    let (m, p) = (map.to_str().unwrap(), photos.to_str().unwrap());
    let localize = |out: &std::path::Path, map: &str, extra: &[&str]| run(&[&["localize", "--map", map, "--weights", WEIGHTS, "--dir", p, "--out", out.to_str().unwrap()], extra].concat());
    // Cuts the file after its first two records, as an interruption would.
    let interrupt = |out: &std::path::Path, lines_per_record: usize, header_lines: usize| {
        let text = std::fs::read_to_string(out).unwrap();
        let kept: String = text.split_inclusive('\n').take(header_lines + 2 * lines_per_record).collect();
        std::fs::write(out, &kept).unwrap();
        kept
    };

    let out = dir.join("r.csv");
    let (ok, err) = localize(&out, m, &[]);
    assert!(ok, "{err}");
    let full = std::fs::read_to_string(&out).unwrap();
    let record = std::fs::read_to_string(run_record::path_for(&out)).unwrap();
    assert!(record.contains("\nrelpose\tlearned\n") && record.contains("\ntop\t5\n") && record.contains("\nformat\tcsv\n"), "{record}");

    let refused = |extra: &[&str], map: &str, what: &str, cut: &str| {
        let (ok, err) = localize(&out, map, &[&["--resume"], extra].concat());
        assert!(!ok && err.contains("r.csv") && err.contains(what) && err.contains("Left as it was"), "{extra:?}: {err}");
        assert_eq!(std::fs::read_to_string(&out).unwrap(), cut, "{extra:?}: the refused file changed");
    };
    let cut = interrupt(&out, 1, 1);
    refused(&["--top", "3"], m, "top: 5 then, 3 now", &cut);
    refused(&["--threshold", "15"], m, "threshold: 20 then, 15 now", &cut);
    // A format that does not parse the file found no record in it, and cut it to nothing.
    refused(&["--format", "jsonl"], m, "are not jsonl records", &cut);

    // The same map in another folder is the same run.
    let moved = dir.join("elsewhere");
    std::fs::create_dir_all(&moved).unwrap();
    let moved = moved.join("m.map");
    std::fs::copy(&map, &moved).unwrap();
    let (ok, err) = localize(&out, moved.to_str().unwrap(), &["--resume"]);
    assert!(ok, "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), full);

    // The map rebuilt with fewer images is another map.
    let cut = interrupt(&out, 1, 1);
    let mut smaller = Map::read(&moved).unwrap();
    smaller.entries.truncate(5);
    smaller.write(&moved).unwrap();
    refused(&[], moved.to_str().unwrap(), "map: ", &cut);

    // The images named another way (relative to the folder the run starts
    // in): none would be found done, every one written twice.
    let cut = interrupt(&out, 1, 1);
    let relative = pairloc()
        .current_dir(&dir)
        .args(["localize", "--map", m, "--weights", WEIGHTS, "--dir", "photos", "--out", out.to_str().unwrap(), "--resume"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&relative.stderr);
    assert!(!relative.status.success() && err.contains("none of its 2 records names an image of this run") && err.contains("photos/f0.png"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), cut);
    let (ok, err) = localize(&out, m, &["--resume"]);
    assert!(ok, "{err}");

    // A file with no run record (an older pairloc's) is kept as this run's, with a warning.
    std::fs::remove_file(run_record::path_for(&out)).unwrap();
    let (ok, err) = localize(&out, m, &["--resume"]);
    assert!(ok && err.contains("warning") && err.contains("no run record"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), full);

    // TUM numbers images by their place in the input: another list is refused.
    let out = dir.join("r.tum");
    let (ok, err) = localize(&out, m, &[]);
    assert!(ok, "{err}");
    let cut = interrupt(&out, 2, 1);
    let list = dir.join("list.txt");
    std::fs::write(&list, format!("{}\n{}\n", photos.join("f1.png").display(), photos.join("f0.png").display())).unwrap();
    let (ok, err) = run(&["localize", "--map", m, "--weights", WEIGHTS, "--list", list.to_str().unwrap(), "--out", out.to_str().unwrap(), "--resume"]);
    assert!(!ok && err.contains("inputs: 4 images") && err.contains("2 images"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), cut);

    // An image given twice would be numbered twice as the later place
    // (COLMAP ids, TUM timestamps repeated): refused, the file untouched,
    // begun or resumed.
    let twice = photos.join("f0.png").display().to_string();
    let (f1, f2) = (photos.join("f1.png").display().to_string(), photos.join("f2.png").display().to_string());
    for (out, extra) in [(dir.join("images.txt"), &["--format", "colmap"][..]), (out.clone(), &["--resume"][..])] {
        let before = std::fs::read(&out).ok();
        let (ok, err) = run(&[&["localize", "--map", m, "--weights", WEIGHTS, &twice, &f1, &f2, &twice, "--out", out.to_str().unwrap()], extra].concat());
        assert!(!ok && err.contains(&format!("{twice} is given twice (inputs 1 and 4)")), "{err}");
        assert_eq!(std::fs::read(&out).ok(), before, "{}", out.display());
    }
    let nowhere = dir.join("no-such-folder").join("r.csv");
    let (ok, err) = localize(&nowhere, m, &[]);
    assert!(!ok && err.contains(&format!("{}: there is no folder {}", nowhere.display(), dir.join("no-such-folder").display())), "{err}");
    // A folder as --out: its run record went beside the folder, then the file failed.
    let folder = dir.join("a-folder.csv");
    std::fs::create_dir_all(&folder).unwrap();
    let (ok, err) = localize(&folder, m, &[]);
    assert!(!ok && err.contains(&format!("{}: is a folder", folder.display())), "{err}");
    assert!(!run_record::path_for(&folder).exists());
}

#[test]
fn result_records_read_back_as_the_same_pose() {
    let pose = pairloc::geometry::Pose::new(pairloc::geometry::Rot::from_euler_angles(0.3, -1.1, 2.0), pairloc::geometry::Vec3::new(1.5, -2.0, 0.25));
    let confidence = ConfidenceRecord { sigma_m: Some(0.0125), sigma_deg: Some(0.03), match_inliers: 812, views: 6, ambiguous: false, good: true };
    let record = Record {
        index: 0,
        image: "a b.png",
        pose,
        translation_inliers: 5,
        rotation_inliers: 4,
        relpose: "hybrid",
        pose_source: "all_matches",
        confidence,
        neighbours: vec![NeighbourRecord { path: "m/x.png".into(), score: 0.5, source: "geometric", inliers: 120 }],
    };
    // The confidence in every format.
    let json: serde_json::Value = serde_json::from_str(&format_record(ResultFormat::Jsonl, &record)).unwrap();
    assert_eq!((json["pose_source"].as_str(), json["sigma_m"].as_f64(), json["views"].as_u64(), json["good"].as_bool()), (Some("all_matches"), Some(0.0125), Some(6), Some(true)));
    assert_eq!(json["match_inliers"].as_u64(), Some(812));
    let csv = format_record(ResultFormat::Csv, &record);
    assert!(csv.contains(",hybrid,all_matches,0.0125,0.03,812,6,false,true,m/x.png"), "{csv}");
    for format in [ResultFormat::Tum, ResultFormat::Colmap] {
        let text = format_record(format, &record);
        assert!(text.contains("pose_source all_matches sigma_m 0.0125 sigma_deg 0.03 match_inliers 812 views 6 ambiguous false good true"), "{text}");
    }
    let unsolved = Record { confidence: ConfidenceRecord::default(), pose_source: "fusion", ..record.clone() };
    assert!(format_record(ResultFormat::Csv, &unsolved).contains(",hybrid,fusion,,,0,0,false,false,"));
    assert_eq!(serde_json::from_str::<serde_json::Value>(&format_record(ResultFormat::Jsonl, &unsolved)).unwrap()["sigma_m"], serde_json::Value::Null);
    let dir = temp_dir("records");
    let colmap = dir.join("images.txt");
    std::fs::write(&colmap, [ResultFormat::Colmap.header(), &format_record(ResultFormat::Colmap, &record)].concat()).unwrap();
    let back = pairloc::data::colmap::read(&colmap, std::path::Path::new(""), "s").unwrap();
    assert_eq!(back.len(), 1);
    assert!(back[0].path.ends_with("a b.png"));
    assert!((back[0].pose.center - pose.center).norm() < 1e-12 && back[0].pose.rotation.angle_to(&pose.rotation) < 1e-12);
    let tum = format_record(ResultFormat::Tum, &record);
    let v: Vec<f64> = tum.lines().nth(1).unwrap().split_whitespace().map(|x| x.parse().unwrap()).collect();
    assert!((pairloc::geometry::Vec3::new(v[1], v[2], v[3]) - pose.center).norm() < 1e-12);
    let q = pairloc::geometry::quat_from_wxyz([v[7], v[4], v[5], v[6]]).unwrap();
    assert!(q.angle_to(&pose.rotation) < 1e-12);
}

#[test]
fn eval_cli_writes_report_and_plot() {
    let (dir, map, d) = cli_map("eval_cli");
    let (report, plot) = (dir.join("r.json"), dir.join("p.png"));
    let out = pairloc()
        .args(["eval", "--map", map.to_str().unwrap(), "--weights", WEIGHTS, "--dataset", d.to_str().unwrap()])
        .args(["--report", report.to_str().unwrap(), "--plot", plot.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("chess") && table.contains("overall"), "{table}");
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let overall = &json["overall"];
    for field in ["median_translation_m", "median_rotation_deg", "recall"] {
        assert!(!overall["pairloc"][field].is_null() && !overall["retrieval_baseline"][field].is_null(), "{field}");
    }
    assert_eq!(overall["pairloc"]["recall"].as_array().unwrap().len(), 3);
    let png = std::fs::read(&plot).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    assert!(!String::from_utf8_lossy(&out.stderr).contains("are map images"), "{}", String::from_utf8_lossy(&out.stderr));
    // The map's own split: said, as its errors measure the map finding itself.
    let out = pairloc().args(["eval", "--map", map.to_str().unwrap(), "--weights", WEIGHTS, "--dataset", d.to_str().unwrap(), "--split", "train"]).output().unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && said.contains("are map images"), "{said}");
    // A map made with other weights is refused.
    let out = pairloc().args(["eval", "--map", map.to_str().unwrap(), "--weights", "synthetic:resnet18:3", "--dataset", d.to_str().unwrap()]).output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("other weights"));
}

#[test]
fn ctrl_c_leaves_a_valid_file_that_resume_completes() {
    let (dir, map, _) = cli_map("localize_sigint");
    let photos = dir.join("photos");
    std::fs::create_dir_all(&photos).unwrap();
    for i in 0..60 {
        std::fs::copy(fixture("images/coffee.png"), photos.join(format!("f{i:03}.png"))).unwrap();
    }
    let out = dir.join("r.jsonl");
    let args = ["localize", "--map", map.to_str().unwrap(), "--weights", WEIGHTS, "--dir", photos.to_str().unwrap(), "--out", out.to_str().unwrap(), "--batch", "2"];
    let child = pairloc().args(args).stderr(std::process::Stdio::piped()).spawn().unwrap();
    // Interrupt once the first records are out (the handler is installed by then).
    let started = std::time::Instant::now();
    while std::fs::read_to_string(&out).map_or(true, |t| t.lines().count() < 2) && started.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let _ = Command::new("kill").args(["-INT", &child.id().to_string()]).status();
    let result = child.wait_with_output().unwrap();
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    let (valid, done) = complete_records(ResultFormat::Jsonl, &text);
    assert_eq!(valid, text.len(), "only whole records after Ctrl-C");
    let (ok, err) = run(&[&args[..], &["--resume"]].concat());
    assert!(ok, "{err}");
    let text = std::fs::read_to_string(&out).unwrap();
    let (_, all) = complete_records(ResultFormat::Jsonl, &text);
    assert_eq!((all.len(), text.lines().count()), (60, 60), "every image once (had {} before resuming)", done.len());
}

/// The GPU-resident path (one submission: backbone, normalisation,
/// retrieval, head gathered on the device) gives the staged path's
/// retrieval and relative poses, on a batch of frames, and on a map with
/// fewer images than the hits asked for (the "no hit" slots of the gather).
#[test]
fn gpu_resident_path_matches_the_staged_path() {
    let full = fixture_map();
    let mut small = full.clone();
    small.entries.truncate(3);
    let test = dataset::load(&fixture("datasets/seven_scenes"), Split::Test, None, None).unwrap();
    let Model { backbone, head, .. } = Model::load(WEIGHTS).unwrap();
    let tensors: Vec<f32> = test.iter().flat_map(|t| full.preprocess.tensor(&pairloc::nn::preprocess::load(&t.path).unwrap()).unwrap()).collect();
    for map in [&full, &small] {
        let run = |resident: bool| {
            let options = LocalizerOptions { gpu_resident: resident, ..LocalizerOptions::default() };
            let mut localizer = Localizer::new(gpu(), &backbone, head.as_ref(), map, options).unwrap();
            localizer.localize_tensors(&tensors, test.len()).unwrap()
        };
        let (resident, staged) = (run(true), run(false));
        assert_eq!(resident.len(), test.len());
        let (mut score, mut pose) = (0f64, 0f64);
        for (r, s) in resident.iter().zip(&staged) {
            assert!(r.times.resident > std::time::Duration::ZERO && r.times.encode.is_zero() && !s.times.encode.is_zero());
            assert_eq!(r.retrieved.iter().map(|h| h.index).collect::<Vec<_>>(), s.retrieved.iter().map(|h| h.index).collect::<Vec<_>>());
            assert_eq!(r.retrieved.len(), map.entries.len().min(5));
            for (a, b) in r.retrieved.iter().zip(&s.retrieved) {
                score = score.max((a.score - b.score).abs() as f64);
            }
            assert_eq!(r.predictions.len(), s.predictions.len());
            for (a, b) in r.predictions.iter().zip(&s.predictions) {
                pose = pose.max((a.rotation.coords - b.rotation.coords).norm()).max((a.translation - b.translation).norm());
            }
        }
        // Scores: the device's normalisation sums in another order than the
        // host's (measured 4.8e-7). The head: the gather copies the very
        // floats the host path uploads, so its outputs are the same (0).
        eprintln!("{} map images: resident vs staged, score {score:.2e}, head outputs {pose:.2e}", map.entries.len());
        assert!(score < 2e-6 && pose < 1e-12, "score {score}, head {pose}");
    }
}
