//! Localization results as files: CSV, JSON Lines, a TUM trajectory or a
//! COLMAP `images.txt`, one record per image, written as computed, each
//! naming its image so that `--resume` can skip what is done.

use crate::data::poses::{quat_text, to_world_to_camera, vec_text};
use crate::geometry::{quat_to_wxyz, Pose};
use std::collections::HashSet;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResultFormat {
    /// `image,qw,qx,qy,qz,x,y,z,translation_inliers,rotation_inliers,relpose,pose_source,sigma_m,sigma_deg,match_inliers,views,ambiguous,good,neighbours`
    /// (camera-to-world; sigmas empty where the multi-view solve did not
    /// make the pose; neighbours are the fused map images as
    /// `path:score:source:inliers`, `;`-separated).
    Csv,
    /// One JSON object per line.
    Jsonl,
    /// `timestamp tx ty tz qx qy qz qw` (camera-to-world; the timestamp is
    /// the image's index in the input), each line after a `# image ...` comment.
    Tum,
    /// COLMAP `images.txt` (world-to-camera), each image after a `# image ...` comment.
    Colmap,
}

impl ResultFormat {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "csv" => Some(ResultFormat::Csv),
            "jsonl" | "json" => Some(ResultFormat::Jsonl),
            "tum" => Some(ResultFormat::Tum),
            "colmap" => Some(ResultFormat::Colmap),
            _ => None,
        }
    }

    /// By extension: `.csv`, `.jsonl`/`.json`, `.tum`, and `images.txt` or
    /// `.txt` for COLMAP.
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension().map(|e| e.to_string_lossy().to_lowercase()).unwrap_or_default();
        match ext.as_str() {
            "csv" => Some(ResultFormat::Csv),
            "jsonl" | "json" => Some(ResultFormat::Jsonl),
            "tum" => Some(ResultFormat::Tum),
            "txt" => Some(ResultFormat::Colmap),
            _ => None,
        }
    }

    /// The name `--format` takes.
    pub fn name(&self) -> &'static str {
        match self {
            ResultFormat::Csv => "csv",
            ResultFormat::Jsonl => "jsonl",
            ResultFormat::Tum => "tum",
            ResultFormat::Colmap => "colmap",
        }
    }

    /// Lines one image's record takes.
    pub fn lines_per_record(&self) -> usize {
        match self {
            ResultFormat::Csv | ResultFormat::Jsonl => 1,
            ResultFormat::Tum => 2,
            ResultFormat::Colmap => 3,
        }
    }

    /// Whether records number images by their place in the input (TUM
    /// timestamps, COLMAP image ids), so that a file's records hold
    /// together only when every run that wrote them had the same input.
    pub fn numbers_images(&self) -> bool {
        matches!(self, ResultFormat::Tum | ResultFormat::Colmap)
    }

    /// Text at the top of a new file.
    pub fn header(&self) -> &'static str {
        match self {
            ResultFormat::Csv => "image,qw,qx,qy,qz,x,y,z,translation_inliers,rotation_inliers,relpose,pose_source,sigma_m,sigma_deg,match_inliers,views,ambiguous,good,neighbours\n",
            ResultFormat::Jsonl => "",
            ResultFormat::Tum => "# pairloc localize: timestamp tx ty tz qx qy qz qw (camera-to-world)\n",
            ResultFormat::Colmap => "# pairloc localize: IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME (world-to-camera)\n",
        }
    }
}

/// One image's result.
#[derive(Clone, Debug)]
pub struct Record<'a> {
    /// 0-based position in the input, for TUM timestamps and COLMAP ids.
    pub index: usize,
    pub image: &'a str,
    pub pose: Pose,
    pub translation_inliers: usize,
    pub rotation_inliers: usize,
    /// learned, geometric or hybrid.
    pub relpose: &'a str,
    /// all_matches, fusion, learned or retrieval.
    pub pose_source: &'a str,
    pub confidence: ConfidenceRecord,
    /// The fused map images, in fusion order.
    pub neighbours: Vec<NeighbourRecord>,
}

/// What stands behind a pose: the multi-view solve's spread and support.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ConfidenceRecord {
    /// Position sigma (largest axis of the centre's covariance), metres;
    /// `None` where the multi-view solve did not make the pose.
    pub sigma_m: Option<f64>,
    /// Rotation sigma, degrees; `None` likewise.
    pub sigma_deg: Option<f64>,
    /// Inlier matches of the solve, over all map images (0 without one).
    pub match_inliers: usize,
    /// Map images behind the solve (0 without one).
    pub views: usize,
    /// Another place, from the map images the solve left out, fits the
    /// photo about as well.
    pub ambiguous: bool,
    /// Solved with `sigma_m` within the localizer's `good_sigma_m`.
    pub good: bool,
}

impl ConfidenceRecord {
    /// `pose_source P sigma_m S sigma_deg D match_inliers I views V ambiguous A good G`,
    /// the comment-line form of TUM and COLMAP outputs (`-` for no sigma).
    fn words(&self, pose_source: &str) -> String {
        let opt = |v: Option<f64>| v.map_or("-".to_string(), |x| x.to_string());
        format!(
            "pose_source {pose_source} sigma_m {} sigma_deg {} match_inliers {} views {} ambiguous {} good {}",
            opt(self.sigma_m),
            opt(self.sigma_deg),
            self.match_inliers,
            self.views,
            self.ambiguous,
            self.good
        )
    }
}

/// A fused map image and how its relative pose was made.
#[derive(Clone, Debug, PartialEq)]
pub struct NeighbourRecord {
    pub path: String,
    /// Retrieval score (cosine similarity).
    pub score: f32,
    /// learned, geometric, rotation_only or retrieval.
    pub source: &'static str,
    /// Two-view inliers (0 where not verified).
    pub inliers: usize,
}

/// The record's text, ending in a newline, written in one piece.
pub fn format_record(format: ResultFormat, r: &Record<'_>) -> String {
    let neighbours = r.neighbours.iter().map(|n| format!("{}:{}:{}:{}", n.path, n.score, n.source, n.inliers)).collect::<Vec<_>>().join(";");
    match format {
        ResultFormat::Csv => {
            let mut row = vec![r.image.to_string()];
            row.extend(quat_text(&r.pose.rotation, ",").split(',').chain(vec_text(&r.pose.center, ",").split(',')).map(String::from));
            let opt = |v: Option<f64>| v.map_or(String::new(), |x| x.to_string());
            let c = &r.confidence;
            row.extend([r.translation_inliers.to_string(), r.rotation_inliers.to_string(), r.relpose.to_string(), r.pose_source.to_string()]);
            row.extend([opt(c.sigma_m), opt(c.sigma_deg), c.match_inliers.to_string(), c.views.to_string(), c.ambiguous.to_string(), c.good.to_string(), neighbours]);
            super::csv::csv_text([row]).expect("writing CSV to memory does not fail")
        }
        ResultFormat::Jsonl => {
            let c = r.pose.center;
            let v = serde_json::json!({
                "image": r.image,
                "rotation": quat_to_wxyz(&r.pose.rotation),
                "position": [c.x, c.y, c.z],
                "translation_inliers": r.translation_inliers,
                "rotation_inliers": r.rotation_inliers,
                "relpose": r.relpose,
                "pose_source": r.pose_source,
                "sigma_m": r.confidence.sigma_m,
                "sigma_deg": r.confidence.sigma_deg,
                "match_inliers": r.confidence.match_inliers,
                "views": r.confidence.views,
                "ambiguous": r.confidence.ambiguous,
                "good": r.confidence.good,
                "neighbours": r.neighbours.iter().map(|n| serde_json::json!({"path": n.path, "score": n.score, "source": n.source, "inliers": n.inliers})).collect::<Vec<_>>(),
            });
            format!("{v}\n")
        }
        ResultFormat::Tum => {
            let q = quat_to_wxyz(&r.pose.rotation);
            let c = r.pose.center;
            format!(
                "# image {} translation_inliers {} rotation_inliers {} relpose {} {} neighbours {}\n{} {} {} {} {} {} {} {}\n",
                r.image, r.translation_inliers, r.rotation_inliers, r.relpose, r.confidence.words(r.pose_source), neighbours, r.index, c.x, c.y, c.z, q[1], q[2], q[3], q[0]
            )
        }
        ResultFormat::Colmap => {
            let (q, t) = to_world_to_camera(&r.pose);
            format!(
                "# image {} translation_inliers {} rotation_inliers {} relpose {} {} neighbours {}\n{} {} {} 1 {}\n\n",
                r.image,
                r.translation_inliers,
                r.rotation_inliers,
                r.relpose,
                r.confidence.words(r.pose_source),
                neighbours,
                r.index + 1,
                quat_text(&q, " "),
                vec_text(&t, " "),
                r.image
            )
        }
    }
}

/// The part of an existing output that holds whole records (a write cut
/// short by a crash is dropped), and the images it names.
pub fn complete_records(format: ResultFormat, text: &str) -> (usize, HashSet<String>) {
    let mut done = HashSet::new();
    let mut valid = 0;
    let mut offset = 0;
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    let mut i = 0;
    // Header lines are whole records of their own.
    while i < lines.len() {
        let line = lines[i];
        if !line.ends_with('\n') {
            break;
        }
        let per_record = format.lines_per_record();
        let is_header = (format == ResultFormat::Csv && line.starts_with("image,"))
            || (matches!(format, ResultFormat::Tum | ResultFormat::Colmap) && line.starts_with("# pairloc"));
        if is_header {
            offset += line.len();
            valid = offset;
            i += 1;
            continue;
        }
        if i + per_record > lines.len() || !lines[i + per_record - 1].ends_with('\n') {
            break;
        }
        let name = match format {
            ResultFormat::Csv => super::csv::first_field(line),
            ResultFormat::Jsonl => serde_json::from_str::<serde_json::Value>(line).ok().and_then(|v| v["image"].as_str().map(str::to_string)),
            ResultFormat::Tum | ResultFormat::Colmap => line
                .strip_prefix("# image ")
                .and_then(|rest| rest.rsplit_once(" translation_inliers "))
                .map(|(name, _)| name.to_string()),
        };
        let Some(name) = name else { break };
        done.insert(name);
        offset += lines[i..i + per_record].iter().map(|l| l.len()).sum::<usize>();
        valid = offset;
        i += per_record;
    }
    (valid, done)
}
