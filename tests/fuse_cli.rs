//! `pairloc fuse` end to end: JSON Lines in, poses out, bad lines named.

use pairloc::geometry::{quat_to_wxyz, Pose, Rot, Vec3};
use std::io::Write;
use std::process::{Command, Stdio};

fn query_line(truth: &Pose, threshold: Option<f64>) -> String {
    let offsets = [[1.5, 0.2, -0.3], [-0.8, 1.1, 0.4], [0.3, -1.2, 1.0], [-1.0, -0.4, -1.3], [0.6, 0.9, 1.7]];
    let neighbours: Vec<serde_json::Value> = offsets
        .iter()
        .enumerate()
        .map(|(i, o)| {
            let map = Pose::new(Rot::from_euler_angles(0.3 * i as f64, -0.2, 0.1 * i as f64), truth.center + Vec3::from(*o));
            let (dr, dt) = map.relative_to(truth);
            serde_json::json!({
                "position": [map.center.x, map.center.y, map.center.z],
                "rotation": quat_to_wxyz(&map.rotation),
                "relative_rotation": quat_to_wxyz(&dr),
                "relative_translation": [dt.x * 3.0, dt.y * 3.0, dt.z * 3.0],
            })
        })
        .collect();
    let mut q = serde_json::json!({ "neighbours": neighbours });
    if let Some(t) = threshold {
        q["threshold_deg"] = t.into();
    }
    q.to_string()
}

fn run_fuse(input: &str, extra: &[&str]) -> (bool, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_pairloc"))
        .args(["fuse", "--input", "-"])
        .args(extra)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    (out.status.success(), String::from_utf8(out.stdout).unwrap(), String::from_utf8(out.stderr).unwrap())
}

fn parse(line: &str) -> serde_json::Value {
    serde_json::from_str(line).unwrap()
}

#[test]
fn fuse_returns_the_exact_poses_in_order() {
    let truths = [
        Pose::new(Rot::from_euler_angles(0.4, 0.1, -0.7), Vec3::new(1.0, 2.0, 0.5)),
        Pose::new(Rot::from_euler_angles(-1.0, 0.5, 2.0), Vec3::new(-3.0, 0.0, 4.0)),
    ];
    let input = format!("{}\n{}\n", query_line(&truths[0], None), query_line(&truths[1], Some(15.0)));
    let (ok, stdout, stderr) = run_fuse(&input, &[]);
    assert!(ok, "{stderr}");
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 2);
    for (line, truth) in lines.iter().zip(&truths) {
        let v = parse(line);
        let p: Vec<f64> = v["position"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        assert!((Vec3::new(p[0], p[1], p[2]) - truth.center).norm() < 1e-9, "{line}");
        let q: Vec<f64> = v["rotation"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        let expected = quat_to_wxyz(&truth.rotation);
        assert!(q.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-9), "{line}");
        assert!(q[0] >= 0.0);
        assert_eq!(v["translation_inliers"], 5);
        assert_eq!(v["rotation_inliers"], 4);
    }
}

#[test]
fn a_malformed_line_is_named_and_the_others_answered() {
    let truth = Pose::new(Rot::identity(), Vec3::new(0.0, 1.0, 2.0));
    let good = query_line(&truth, None);
    let input = format!("{good}\n{{\"neighbours\": [oops\n{good}\n{{\"neighbours\": []}}\n");
    let (ok, stdout, stderr) = run_fuse(&input, &[]);
    assert!(!ok);
    assert!(stderr.contains("line 2") && stderr.contains("line 4"), "{stderr}");
    assert_eq!(stdout.lines().count(), 2, "lines 1 and 3 are still answered");

    let (ok, stdout, stderr) = run_fuse(&input, &["--skip-bad"]);
    assert!(ok, "{stderr}");
    let lines: Vec<serde_json::Value> = stdout.lines().map(parse).collect();
    assert_eq!(lines.len(), 4);
    assert_eq!(lines[1]["line"], 2);
    assert!(lines[1]["error"].is_string());
    assert_eq!(lines[3]["line"], 4);
    assert!(lines[2]["position"].is_array());
}

#[test]
fn sources_are_counted_and_rotation_only_neighbours_vote_on_rotation() {
    let truth = Pose::new(Rot::from_euler_angles(0.2, -0.3, 0.9), Vec3::new(0.5, -1.0, 2.0));
    let mut q = parse(&query_line(&truth, None));
    let neighbours = q["neighbours"].as_array_mut().unwrap();
    for n in neighbours.iter_mut().take(3) {
        n["source"] = "geometric".into();
    }
    // The fourth: rotation only, its translation absent; the fifth: a wrong direction but rotation only.
    neighbours[3]["source"] = "rotation_only".into();
    neighbours[3].as_object_mut().unwrap().remove("relative_translation");
    neighbours[4]["source"] = "rotation_only".into();
    neighbours[4]["relative_translation"] = serde_json::json!([0.0, 0.0, -1.0]);
    let (ok, stdout, stderr) = run_fuse(&format!("{q}\n"), &[]);
    assert!(ok, "{stderr}");
    let v = parse(stdout.lines().next().unwrap());
    assert_eq!(v["sources"], serde_json::json!({"geometric": 3, "rotation_only": 2}));
    // Three rays vote on translation; all five rotations agree (a consensus
    // set counts the others: 4).
    assert_eq!((v["translation_inliers"].as_u64(), v["rotation_inliers"].as_u64()), (Some(3), Some(4)));
    let p: Vec<f64> = v["position"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert!((Vec3::new(p[0], p[1], p[2]) - truth.center).norm() < 1e-9);

    neighbours_source(&mut q, "magic");
    let (ok, _, stderr) = run_fuse(&format!("{q}\n"), &[]);
    assert!(!ok && stderr.contains("line 1") && stderr.contains("\"magic\""), "{stderr}");
}

fn neighbours_source(q: &mut serde_json::Value, source: &str) {
    q["neighbours"][0]["source"] = source.into();
}
