//! Resuming a results file: the run record ([`RunRecord`]) of a
//! localization run, made of what changes its records, and the check that
//! a resumed run is the one that began the file. `pairloc localize` and the
//! Ray driver (`python -m pairloc.ray`) share both, so that either may
//! resume a JSON Lines file the other began.

use crate::data::feature_file::{self, FeatureFile};
use crate::data::map_file::Map;
use crate::data::results::ResultFormat;
use crate::data::run_record::{self, RunRecord};
use crate::error::{Error, Result};
use crate::fusion::Compat;
use crate::hash::hash64;
use crate::localizer::{LocalizerOptions, RelPoseMode};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// The run record of localizing `inputs` against the map file `map` with
/// `options` into a `format` file, `mode` being the relative-pose mode the
/// options resolve to there ([`crate::localizer::resolve_mode`]), `features`
/// the map's feature file as the run opened it (needed in the geometric
/// modes; its index is not read again): the map's
/// checksum, the mode, the options a user sets, in the geometric modes the
/// feature file's fingerprint and the geometric options, and, where
/// records number images by their place in the input, the input list.
pub fn localize_run_record(map: &Path, format: ResultFormat, options: &LocalizerOptions, mode: RelPoseMode, features: Option<&FeatureFile>, inputs: &[PathBuf]) -> Result<RunRecord> {
    let mut run = RunRecord::new();
    run.set("format", format.name());
    run.set("map file", absolute(map).display());
    run.set("map", format!("{:016x}", Map::stored_checksum(map)?));
    run.set("relpose", mode.name());
    let fusion = &options.fusion;
    // One value where the CLI's one option sets both.
    let one_or_both = |a: String, b: String, what: &str| if a == b { a } else { format!("{a} / {b} ({what})") };
    run.set("top", one_or_both(options.top_n.to_string(), fusion.neighbours.to_string(), "retrieved / fused"));
    let (t, r) = (fusion.translation_threshold_deg, fusion.rotation_threshold_deg);
    run.set("threshold", one_or_both(t.to_string(), r.to_string(), "translation / rotation, degrees"));
    run.set("matlab-compat", fusion.compat == Compat::Matlab);
    if mode != RelPoseMode::Learned {
        // Learned records do not read the features: adding them to the
        // map's images leaves its learned results as they were.
        let path = feature_file::path_for_map(map);
        let features = features.ok_or_else(|| Error::Invalid(format!("{}: {} relative poses need the map's feature file {}", map.display(), mode.name(), path.display())))?;
        run.set("feature file", absolute(&path).display());
        run.set("features", format!("{:016x}", features.fingerprint()));
        let geometry = &options.geometry;
        run.set("intrinsics", geometry.query_camera.map_or("the map's camera".to_string(), |c| format!("{c:?}")));
        run.set("candidates", geometry.candidates);
        run.set("pose", format!("{:?}", options.pose));
        run.set("good-sigma", options.good_sigma_m);
        run.set("good-min-inliers", options.good_min_inliers);
        run.set("sift", format!("{:?}", geometry.features.backend));
        run.set("two-view", format!("{:?}", geometry.twoview.solver));
    }
    if format.numbers_images() {
        let list: String = inputs.iter().map(|p| format!("{}\n", p.display())).collect();
        run.set("inputs", format!("{} images, list {:016x}", inputs.len(), hash64(list.as_bytes())));
    }
    Ok(run)
}

/// A path as the reader of a run record can find it from anywhere: made
/// absolute where it can be (else as given).
fn absolute(path: &Path) -> PathBuf {
    std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
}

/// Begins or resumes results file `out` for `run`, before anything in it
/// is changed. `done`: the images its whole records name (none: a file
/// begun, or one holding no record yet), then `run` is written beside it;
/// `inputs`: this run's images as it names them. A file with records is
/// this run's to add to only where the run that began it had the same
/// record ([`RunRecord::differences`], each named in the error) and its
/// records name images as `inputs` does ([`check_inputs_named_alike`]).
/// Returns the warning to print where the file has no record to check.
/// Inputs that name an image twice ([`check_each_named_once`]) and an
/// `out` that cannot be a file ([`check_out_path`]) are refused first.
pub fn begin_results(out: &Path, run: &RunRecord, done: &HashSet<String>, inputs: &[String]) -> Result<Option<String>> {
    check_each_named_once(inputs)?;
    check_out_path(out)?;
    if done.is_empty() {
        run.write(out)?;
        return Ok(None);
    }
    let warning = match RunRecord::read(out)? {
        Some(then) => {
            check_same_run(out, done.len(), run, &then)?;
            None
        }
        None => Some(unrecorded_warning(out, done.len())),
    };
    check_inputs_named_alike(out, done, inputs)?;
    Ok(warning)
}

/// That no image is named twice in `inputs`: a results file names each
/// image once. Twice, it was localized twice and both records numbered as
/// the later (TUM's timestamps and COLMAP's image ids repeated), and a
/// resumed run took both for done after the first.
fn check_each_named_once(inputs: &[String]) -> Result<()> {
    let mut first = std::collections::HashMap::with_capacity(inputs.len());
    for (i, name) in inputs.iter().enumerate() {
        if let Some(j) = first.insert(name.as_str(), i) {
            return Err(Error::Invalid(format!("{name} is given twice (inputs {} and {}): a results file names each image once; give each image once", j + 1, i + 1)));
        }
    }
    Ok(())
}

/// That `out` can be a results file: not a folder (its run record went
/// beside the folder, and then the file failed), and in a folder that is
/// there (the first write, the run record's temporary file, failed naming
/// neither `out` nor why).
fn check_out_path(out: &Path) -> Result<()> {
    if out.is_dir() {
        return Err(Error::Invalid(format!("{}: is a folder; name the results file to write", out.display())));
    }
    let folder = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !folder.is_dir() {
        return Err(Error::Invalid(format!("{}: there is no folder {} to write it in", out.display(), folder.display())));
    }
    Ok(())
}

/// An error naming every difference where `then` (the record beside `out`,
/// whose `records` records it made) is not `run`.
fn check_same_run(out: &Path, records: usize, run: &RunRecord, then: &RunRecord) -> Result<()> {
    let differences = run.differences(then);
    if differences.is_empty() {
        return Ok(());
    }
    Err(Error::Invalid(format!(
        "{}: its {records} records were made by another run ({}: {}); a resumed run adds records only to a file the same run began. Start again without resuming (that overwrites the file), or write to another file. Left as it was",
        out.display(),
        run_record::path_for(out).display(),
        differences.join("; ")
    )))
}

/// That a resumed file's records (`done`, the images they name) name
/// images as this run names its `inputs`: an error where none of them is
/// one of the inputs. A record names its image as the run that wrote it was
/// given it, and a relative path names it from the folder that run started
/// in: resumed from another folder, or with `--dir` given another way
/// (`photos` then, `/data/photos` now), no image would be found done and
/// every one localized and written again beside its record.
fn check_inputs_named_alike(out: &Path, done: &HashSet<String>, inputs: &[String]) -> Result<()> {
    if done.is_empty() || inputs.iter().any(|i| done.contains(i)) {
        return Ok(());
    }
    let then = done.iter().min().map_or("", String::as_str);
    let now = inputs.first().map_or("", String::as_str);
    Err(Error::Invalid(format!(
        "{}: none of its {} records names an image of this run as this run names it (a record: {then:?}; this run: {now:?}). Relative paths name images from the folder a run starts in: resume from the folder the run began in, naming the images as it did. Left as it was",
        out.display(),
        done.len()
    )))
}

/// The warning for a file with records and no run record: an older
/// pairloc began it, or the record was deleted.
fn unrecorded_warning(out: &Path, records: usize) -> String {
    format!(
        "warning: {} has no run record {} (pairloc writes one beside every results file it begins; this one it did not), so nothing tells what made its {records} records: they are kept as this run's",
        out.display(),
        run_record::path_for(out).display()
    )
}
