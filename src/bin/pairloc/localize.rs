//! `pairloc localize`: folders of photos against a map, results as computed.

use crate::{DeviceArgs, FusionArgs, RelPoseArgs};
use clap::Args;
use pairloc::batch::{for_each_batch, OnBadImage, Prepare};
use pairloc::data::results::{complete_records, format_record, ResultFormat};
use pairloc::data::run_record::RunRecord;
use pairloc::features::Gray;
use pairloc::localizer::{Localization, Localizer};
use pairloc::relpose::Verifier;
use pairloc::resume::{begin_results, localize_run_record};
use pairloc::{Error, Result};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[derive(Args)]
pub struct LocalizeArgs {
    /// The map file.
    #[arg(long)]
    pub map: PathBuf,
    /// Weights with the relative-pose head, the ones the map was built with.
    #[arg(long)]
    pub weights: String,
    /// Results file; written as computed.
    #[arg(long)]
    pub out: PathBuf,
    /// csv, jsonl, tum or colmap (default: from the extension of --out).
    #[arg(long)]
    pub format: Option<String>,
    /// Skip the images already in --out (after an interruption).
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub fusion: FusionArgs,
    #[command(flatten)]
    pub relpose: RelPoseArgs,
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    #[command(flatten)]
    pub device: DeviceArgs,
    #[command(flatten)]
    pub inputs: crate::inputs::ImageInputs,
}

pub fn run(args: &LocalizeArgs) -> Result<()> {
    // Ctrl-C: finish the batch in flight, leave whole records only.
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let _ = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed));
    let format = match &args.format {
        Some(f) => ResultFormat::parse(f).ok_or_else(|| Error::Invalid(format!("unknown --format {f:?} (csv, jsonl, tum, colmap)")))?,
        None => ResultFormat::from_path(&args.out)
            .ok_or_else(|| Error::Invalid(format!("{}: cannot tell the format from the extension; pass --format", args.out.display())))?,
    };
    let all = args.inputs.paths()?;
    let options = args.relpose.apply(args.fusion.options())?;
    let mut localizer = Localizer::open(&args.weights, &args.map, args.device.adapter.as_deref(), options)?;
    let run = localize_run_record(&args.map, format, &options, localizer.mode(), localizer.verifier().map(Verifier::feature_file), &all)?;
    let names: Vec<String> = all.iter().map(|p| p.display().to_string()).collect();
    let (mut file, done) = open_output(&args.out, format, args.resume, &run, &names)?;
    let todo: Vec<(usize, PathBuf)> = all.iter().cloned().enumerate().filter(|(i, _)| !done.contains(&names[*i])).collect();
    crate::report_mode(&localizer, &args.map);

    let bar = progress_bar(todo.len());
    let index_of: std::collections::HashMap<&Path, usize> = todo.iter().map(|(i, p)| (p.as_path(), *i)).collect();
    let paths: Vec<PathBuf> = todo.iter().map(|(_, p)| p.clone()).collect();
    let (mut written, skipped) = (0usize, std::cell::Cell::new(0usize));
    let skip = |p: &Path, e: &Error| {
        skipped.set(skipped.get() + 1);
        bar.suspend(|| eprintln!("skipped {}: {e}", p.display()));
    };
    let mut report = skip;
    let prepare = if localizer.needs_gray() { Prepare::TensorAndGray } else { Prepare::Tensor };
    for_each_batch(&paths, localizer.preprocess(), prepare, args.batch, OnBadImage::Skip(&mut report), &stop, |tensors, batch, grays| {
        let results = localize_batch(&mut localizer, tensors, grays, batch, &skip)?;
        let mut text = String::new();
        for (path, loc) in &results {
            let name = path.display().to_string();
            let record = localizer.record(loc, index_of[path.as_path()], &name);
            text.push_str(&format_record(format, &record));
        }
        file.write_all(text.as_bytes()).and_then(|_| file.flush()).map_err(|e| Error::io(&args.out, e))?;
        written += results.len();
        bar.inc(batch.len() as u64);
        Ok(())
    })?;
    bar.finish_and_clear();
    let interrupted = if stop.load(Ordering::Relaxed) { " (interrupted: run again with --resume)" } else { "" };
    eprintln!("localized {written} images, skipped {}, {} already done{interrupted}", skipped.get(), done.len());
    if written == 0 && done.is_empty() && skipped.get() > 0 {
        // Every image skipped, and none from before, is a run that failed
        // (a wrong --intrinsics, a folder of unreadable files), whatever
        // each one's reason. (A resumed run whose last images were all bad
        // has its results.)
        return Err(Error::Invalid(format!("no image localized: {} skipped, each named above", skipped.get())));
    }
    Ok(())
}

/// Localizes a batch of frames; a frame that cannot be localized for its
/// own reason is skipped (`skip` names its file and why), the others kept.
fn localize_batch<'p>(localizer: &mut Localizer, tensors: &[f32], grays: &[Gray], batch: &'p [PathBuf], skip: &dyn Fn(&Path, &Error)) -> Result<Vec<(&'p PathBuf, Localization)>> {
    let each = localizer.localize_frames_each(tensors, grays, batch.len())?;
    let mut kept = Vec::with_capacity(batch.len());
    for (path, result) in batch.iter().zip(each) {
        match result {
            Ok(loc) => kept.push((path, loc)),
            Err(e) => skip(path, &e),
        }
    }
    Ok(kept)
}

/// Opens the output for appending after its whole records (`--resume`), or
/// creates it with its header; either way `run` is written beside it.
/// Resuming a file that holds records another run made (its run record
/// differs from `run`) is an error, and so is one whose lines past the
/// whole records are more than one record cut short (not this format's
/// file), or whose records name none of the `inputs` as this run names them
/// ([`begin_results`]): the file is left as it was.
fn open_output(path: &Path, format: ResultFormat, resume: bool, run: &RunRecord, inputs: &[String]) -> Result<(std::fs::File, std::collections::HashSet<String>)> {
    let err = |e: std::io::Error| Error::io(path, e);
    if resume && path.exists() {
        let text = std::fs::read_to_string(path).map_err(err)?;
        let (valid, done) = complete_records(format, &text);
        check_cut_short(path, format, &text[valid..], done.len())?;
        if let Some(warning) = begin_results(path, run, &done, inputs)? {
            eprintln!("{warning}");
        }
        let file = std::fs::OpenOptions::new().write(true).open(path).map_err(err)?;
        file.set_len(valid as u64).map_err(err)?;
        let mut file = std::fs::OpenOptions::new().append(true).open(path).map_err(err)?;
        if valid == 0 {
            file.write_all(format.header().as_bytes()).map_err(err)?;
        }
        return Ok((file, done));
    }
    begin_results(path, run, &Default::default(), inputs)?;
    let mut file = std::fs::File::create(path).map_err(err)?;
    file.write_all(format.header().as_bytes()).map_err(err)?;
    Ok((file, Default::default()))
}

/// That `cut`, what follows the `records` whole records of results file
/// `path`, is at most one record cut short, not lines of another format.
fn check_cut_short(path: &Path, format: ResultFormat, cut: &str, records: usize) -> Result<()> {
    if cut.lines().count() > format.lines_per_record() {
        return Err(Error::Invalid(format!(
            "{}: {} lines past its {records} whole records are not {} records; is it another format's file (--format)? Left as it was",
            path.display(),
            cut.lines().count(),
            format.name()
        )));
    }
    Ok(())
}

/// The `progress(done, all)` callback the library's long steps take,
/// showing on `bar` (its length follows `all`, which may only be known once
/// the step starts).
pub fn follow(bar: &indicatif::ProgressBar) -> impl FnMut(usize, usize) + '_ {
    |done, all| {
        bar.set_length(all as u64);
        bar.set_position(done as u64);
    }
}

pub fn progress_bar(len: usize) -> indicatif::ProgressBar {
    styled_bar(len, "{bar:40} {pos}/{len} images, {per_sec}, ETA {eta}")
}

/// A [`progress_bar`] with a name in front, for steps that run side by side.
pub fn labelled_progress_bar(len: usize, label: &'static str) -> indicatif::ProgressBar {
    styled_bar(len, "{prefix:9} {bar:40} {pos}/{len} images, {per_sec}, ETA {eta}").with_prefix(label)
}

fn styled_bar(len: usize, template: &str) -> indicatif::ProgressBar {
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len as u64);
    let style = indicatif::ProgressStyle::with_template(template).unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    bar
}
