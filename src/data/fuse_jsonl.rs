//! The fusion as a standalone tool for any relative-pose estimator: one JSON
//! object per line in, one per line out (`pairloc fuse`).
//!
//! In:  `{"neighbours": [{"position": [x,y,z], "rotation": [w,x,y,z],
//!        "relative_rotation": [w,x,y,z], "relative_translation": [x,y,z],
//!        "source": "geometric"}, ...], "threshold_deg": 20}`
//!        (`threshold_deg` optional, both stages; `source` optional:
//!        `learned` (default), `geometric`, or `rotation_only`, whose
//!        `relative_translation` may be left out and is never used).
//! Out: `{"position": [...], "rotation": [w,x,y,z], "translation_inliers": n,
//!        "rotation_inliers": n, "translation_spread": m, "rotation_spread_deg": d,
//!        "sources": {"geometric": n, ...}, "fallback": [..]}`.

use crate::fusion::{fuse, FusionOptions, Neighbour};
use crate::geometry::{quat_from_wxyz, quat_to_wxyz, Pose, Vec3};
use serde::{Deserialize, Serialize};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct QueryIn {
    neighbours: Vec<NeighbourIn>,
    #[serde(default)]
    threshold_deg: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NeighbourIn {
    position: [f64; 3],
    rotation: [f64; 4],
    relative_rotation: [f64; 4],
    #[serde(default)]
    relative_translation: Option<[f64; 3]>,
    #[serde(default)]
    source: Option<String>,
}

/// The sources a neighbour may name.
const SOURCES: [&str; 3] = ["learned", "geometric", "rotation_only"];

#[derive(Serialize)]
struct FusedOut {
    position: [f64; 3],
    rotation: [f64; 4],
    translation_inliers: usize,
    rotation_inliers: usize,
    translation_spread: f64,
    rotation_spread_deg: f64,
    /// Neighbours by source.
    sources: std::collections::BTreeMap<String, usize>,
    /// Stages that fell back, e.g. `["translation:parallel_rays"]`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    fallback: Vec<String>,
}

/// Fuses one input line; the error says what is wrong with it.
pub fn fuse_line(line: &str, options: &FusionOptions) -> Result<String, String> {
    let query: QueryIn = serde_json::from_str(line).map_err(|e| e.to_string())?;
    let mut opts = *options;
    if let Some(t) = query.threshold_deg {
        if !(t.is_finite() && t > 0.0 && t <= 180.0) {
            return Err(format!("threshold_deg must be in (0, 180], got {t}"));
        }
        opts.translation_threshold_deg = t;
        opts.rotation_threshold_deg = t;
    }
    let mut sources = std::collections::BTreeMap::new();
    let neighbours = query
        .neighbours
        .iter()
        .enumerate()
        .map(|(i, n)| {
            let bad = |what: &str| format!("neighbour {i}: {what} is not a finite non-zero quaternion");
            let source = n.source.as_deref().unwrap_or("learned");
            if !SOURCES.contains(&source) {
                return Err(format!("neighbour {i}: source {source:?} is not one of {SOURCES:?}"));
            }
            let relative_translation = match (source, n.relative_translation) {
                ("rotation_only", _) => Vec3::zeros(),
                (_, Some(t)) => Vec3::from(t),
                (_, None) => return Err(format!("neighbour {i}: a {source} neighbour needs relative_translation")),
            };
            *sources.entry(source.to_string()).or_insert(0) += 1;
            Ok(Neighbour {
                pose: Pose::new(quat_from_wxyz(n.rotation).ok_or_else(|| bad("rotation"))?, Vec3::from(n.position)),
                relative_rotation: quat_from_wxyz(n.relative_rotation).ok_or_else(|| bad("relative_rotation"))?,
                relative_translation,
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    let fused = fuse(&neighbours, &opts).map_err(|e| e.to_string())?;
    let c = fused.pose.center;
    let mut fallback = Vec::new();
    if let Some(f) = fused.translation_fallback {
        fallback.push(format!("translation:{}", f.name()));
    }
    if let Some(f) = fused.rotation_fallback {
        fallback.push(format!("rotation:{}", f.name()));
    }
    let out = FusedOut {
        position: [c.x, c.y, c.z],
        rotation: quat_to_wxyz(&fused.pose.rotation),
        translation_inliers: fused.translation_inliers,
        rotation_inliers: fused.rotation_inliers,
        translation_spread: fused.translation_spread,
        rotation_spread_deg: fused.rotation_spread_deg,
        sources,
        fallback,
    };
    serde_json::to_string(&out).map_err(|e| e.to_string())
}

/// The error object written in place of a bad line's answer (`--skip-bad`).
pub fn error_line(line_number: usize, message: &str) -> String {
    serde_json::json!({ "error": message, "line": line_number }).to_string()
}
