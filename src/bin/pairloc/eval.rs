//! `pairloc eval`: localize a dataset's test split against a map and
//! compare with its poses.

use crate::{DeviceArgs, FusionArgs, RelPoseArgs};
use clap::Args;
use pairloc::data::dataset;
use pairloc::eval::{evaluate, solve_table, stage_line, table};
use pairloc::localizer::Localizer;
use pairloc::{Error, Result};
use std::path::PathBuf;

#[derive(Args)]
pub struct EvalArgs {
    #[arg(long)]
    pub map: PathBuf,
    #[arg(long)]
    pub weights: String,
    /// The dataset with ground-truth poses (any format `map build` reads).
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long, default_value = "test")]
    pub split: String,
    #[arg(long)]
    pub format: Option<String>,
    /// Folder of a COLMAP model's images.
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// Replace retrieval with the map images nearest to the true pose.
    #[arg(long)]
    pub oracle: bool,
    /// Write the report as JSON.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Write cumulative error curves per scene (PNG).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    #[command(flatten)]
    pub fusion: FusionArgs,
    #[command(flatten)]
    pub relpose: RelPoseArgs,
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    #[command(flatten)]
    pub device: DeviceArgs,
}

/// How many of `test` the map holds: the same stored path below `root`
/// and the same pose (as `map add` tells its images apart).
fn map_images_among(localizer: &Localizer, test: &[pairloc::data::poses::PosedImage], root: &std::path::Path) -> usize {
    let mapped: std::collections::HashMap<&std::path::Path, &pairloc::geometry::Pose> =
        (0..localizer.map_poses().len() as u32).map(|i| (localizer.map_path(i), &localizer.map_poses()[i as usize])).collect();
    test.iter().filter(|t| mapped.get(pairloc::mapping::stored_path(&t.path, root).as_path()).is_some_and(|p| p.is_stored_copy_of(&t.pose))).count()
}

pub fn run(args: &EvalArgs) -> Result<()> {
    let (split, format) = (crate::parse_split(&args.split)?, crate::parse_format(args.format.as_deref())?);
    let test = dataset::load(&args.dataset, split, format, args.images.as_deref())?;
    let options = args.relpose.apply(args.fusion.options())?;
    let mut localizer = Localizer::open(&args.weights, &args.map, args.device.adapter.as_deref(), options)?;
    crate::report_mode(&localizer, &args.map);
    // The localizer has read the map already.
    let map_poses = localizer.map_poses().to_vec();
    let mapped = map_images_among(&localizer, &test, &pairloc::mapping::dataset_root(&args.dataset));
    if mapped > 0 {
        eprintln!(
            "warning: {mapped} of the {} {} images are map images (the same path and pose): their errors measure the map finding itself, not localization",
            test.len(),
            args.split
        );
    }
    let bar = crate::localize::progress_bar(test.len());
    let report = evaluate(&mut localizer, &test, &map_poses, args.fusion.top, args.oracle, args.batch, &mut |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    for s in &report.skipped {
        eprintln!("skipped unreadable image {s}");
    }
    print!("{}", table(&report));
    print!("{}", solve_table(&report));
    print!("{}", stage_line(&report));
    if let Some(path) = &args.report {
        let json = serde_json::to_string_pretty(&report).map_err(|e| Error::Invalid(e.to_string()))?;
        std::fs::write(path, json).map_err(|e| Error::io(path, e))?;
    }
    if let Some(path) = &args.plot {
        crate::plot::cumulative_errors(&report, path)?;
    }
    Ok(())
}
