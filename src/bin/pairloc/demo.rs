//! `pairloc demo`: render the default synthetic building (cached), map its
//! training walks with the bundled model (descriptors and local features),
//! localize its test walk with learned and with geometric (default hybrid)
//! relative poses, print both tables beside the retrieval-only baseline, plot.

use crate::DeviceArgs;
use clap::Args;
use pairloc::batch::OnBadImage;
use pairloc::data::feature_file::{self, FeatureFile};
use pairloc::data::map_file::Map;
use pairloc::data::poses::PosedImage;
use pairloc::data::seven_scenes::{self, Split};
use pairloc::eval::{evaluate, solve_table, stage_line, table, Report};
use pairloc::features::FeatureOptions;
use pairloc::gpu::Gpu;
use pairloc::localizer::{Localizer, LocalizerOptions, RelPoseMode};
use pairloc::mapping::stored_path;
use pairloc::nn::model::Model;
use pairloc::synth::{generate, SynthOptions};
use pairloc::{Error, Result};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The bundled model's path in a checkout of the repository.
macro_rules! bundled_in_checkout {
    () => {
        "models/pairloc-synth-r18.safetensors"
    };
}
/// The model trained on `pairloc synth` data (see docs/model-card.md), in
/// the checkout this binary was built from.
pub const BUNDLED_MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/", bundled_in_checkout!());

/// Every this many frames of a mapping walk go into the demo's map: 400
/// images per room (frames ~0.1 m apart), so that SIFT on the map (about
/// 120 ms an image at 320x240) stays a few minutes on two cores.
pub const MAP_STRIDE: usize = 4;

#[derive(Args)]
pub struct DemoArgs {
    /// Weights (default: the bundled model).
    #[arg(long)]
    pub weights: Option<String>,
    /// Where the rendered building is cached (default: ~/.cache/pairloc).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Cumulative error curves (default: demo-curves.png in the cache).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Write both reports as JSON: {"learned": ..., "<relpose>": ...}.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Relative poses set beside the learned ones: geometric or hybrid.
    #[arg(long, default_value = "hybrid")]
    pub relpose: String,
    /// Map images retrieved and verified per query in the geometric modes.
    #[arg(long, default_value_t = pairloc::relpose::GeometryOptions::default().candidates)]
    pub candidates: usize,
    // The map's and the queries' SIFT.
    #[command(flatten)]
    pub sift: crate::SiftArgs,
    #[command(flatten)]
    pub two_view: crate::TwoViewArgs,
    /// Short side after resizing (default: the model's, else 256).
    #[arg(long)]
    pub resize: Option<usize>,
    /// Centre crop (default: the model's, else 224).
    #[arg(long)]
    pub crop: Option<usize>,
    #[command(flatten)]
    pub device: DeviceArgs,
}

fn cache_dir(args: &DemoArgs) -> PathBuf {
    if let Some(c) = &args.cache {
        return c.clone();
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(|| PathBuf::from("."));
    base.join("pairloc")
}

/// The default building, captured as a mapped place is: 16 walks of 100
/// frames per room make the map (the room seen from all around), one more
/// walk is the test. The first walks are the same as `pairloc synth`'s
/// defaults, so the bundled model's training walks (see its model card)
/// never include the test walk (the 17th). Only the map's frames of the
/// mapping walks are rendered (every MAP_STRIDE-th: 2 500 frames, not 8 500).
fn demo_capture() -> SynthOptions {
    SynthOptions { frames: 1700, train_sequences: 16, test_sequences: 1, train_stride: MAP_STRIDE, ..SynthOptions::default() }
}

fn weights_of(args: &DemoArgs) -> Result<String> {
    match &args.weights {
        Some(w) => Ok(w.clone()),
        None => bundled_model(),
    }
}

/// The bundled model's path, or an error saying what to pass instead: in
/// the checkout this binary was built from, else in one at the current
/// folder (a binary run away from its build: scripts/gpu-bundle.sh's, on
/// a GPU machine with a copy of the repository).
pub fn bundled_model() -> Result<String> {
    if let Some(path) = [BUNDLED_MODEL, bundled_in_checkout!()].into_iter().find(|p| Path::new(p).is_file()) {
        return Ok(path.to_string());
    }
    Err(Error::Invalid(format!(
        "no bundled model at {BUNDLED_MODEL} (this build's checkout) or ./{}; pass --weights: a model from weights-tools/train.py, \
         or synthetic:resnet18 to see the pipeline run (its poses are meaningless)",
        bundled_in_checkout!()
    )))
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let weights = weights_of(args)?;
    let mode = match RelPoseMode::parse(&args.relpose) {
        Some(m @ (RelPoseMode::Geometric | RelPoseMode::Hybrid)) => m,
        _ => return Err(Error::Invalid(format!("--relpose must be geometric or hybrid (learned always runs), not {:?}", args.relpose))),
    };
    let gpu = args.device.open()?;
    let options = demo_capture();
    let building = cache_dir(args).join(format!(
        "synth-v{}-{}rooms-{}frames-{}x{}-seed{}-{}train-{}test-every{}",
        pairloc::synth::RENDERER_VERSION,
        options.rooms, options.frames, options.width, options.height, options.seed, options.train_sequences, options.test_sequences, options.train_stride
    ));
    let marker = building.join(".complete");
    if !marker.exists() {
        eprintln!("rendering the demo building into {} (once)...", building.display());
        let bar = crate::localize::progress_bar(0);
        generate(&gpu, &building, &options, crate::localize::follow(&bar))?;
        bar.finish_and_clear();
        std::fs::write(&marker, "").map_err(|e| Error::io(&marker, e))?;
    }
    let model = Model::load(&weights)?;
    let head = model.require_head(&weights)?;
    let prep = model.preprocess_or(args.resize, args.crop);
    // Only the map's frames were rendered: the map is every training frame there.
    let train: Vec<PosedImage> = seven_scenes::read(&building, Split::Train)?;
    let test = seven_scenes::read(&building, Split::Test)?;
    eprintln!("mapping {} training frames, localizing {} test frames on {}", train.len(), test.len(), gpu.info.name);
    let sift = FeatureOptions { backend: args.sift.backend, ..FeatureOptions::default() };
    let (map, features) = map_and_features(&gpu, &model, prep, &train, &building, sift)?;
    let mut options = LocalizerOptions::default();
    options.geometry.candidates = crate::checked_candidates(args.candidates)?;
    options.geometry.features = sift;
    options.geometry.twoview.solver = args.two_view.solver;
    let mut localizer = Localizer::new(gpu, &model.backbone, Some(head), &map, options)?.with_features(features)?;
    let poses: Vec<_> = map.entries.iter().map(|e| e.pose).collect();
    let mut reports = Vec::new();
    for m in [RelPoseMode::Learned, mode] {
        localizer.set_mode(m)?;
        eprintln!("localizing the {} test frames, relative poses {}...", test.len(), m.name());
        let bar = crate::localize::progress_bar(test.len());
        let report = evaluate(&mut localizer, &test, &poses, 5, false, 8, &mut |done, _| bar.set_position(done as u64))?;
        bar.finish_and_clear();
        println!("relative poses: {}", m.name());
        print!("{}", table(&report));
        print!("{}", solve_table(&report));
        print!("{}", stage_line(&report));
        reports.push(report);
    }
    if let Some(trained) = &model.train_scenes {
        let unseen: Vec<_> = reports[0].scenes.iter().map(|s| s.scene.as_str()).filter(|s| !trained.iter().any(|t| t == s)).collect();
        if !unseen.is_empty() {
            println!("not in the model's training data (mapped only): {}", unseen.join(", "));
        }
    }
    write_outputs(args, &building, &reports)
}

/// The map of the training frames, and their features, which are computed
/// once per feature settings and kept in the cache: where they are not
/// there yet, beside the encoding (one pass, as `map build`).
fn map_and_features(gpu: &Arc<Gpu>, model: &Model, prep: pairloc::nn::preprocess::Preprocess, train: &[PosedImage], building: &Path, o: FeatureOptions) -> Result<(Map, FeatureFile)> {
    let path = building.join(format!("demo-stride{MAP_STRIDE}-sift-{}-{}-c{}-u{}.features", o.backend.resolve().name(), o.max_keypoints, o.contrast_threshold, o.upsample_below));
    let cached = if path.is_file() { Some(FeatureFile::open(&path)?) } else { None };
    if let Some(file) = cached.filter(|f| train.iter().all(|i| f.contains(&stored_path(&i.path, building)))) {
        let map = crate::map::map_with_bar(gpu.clone(), model, prep, train, building, 8, OnBadImage::Fail)?;
        return Ok((map, file));
    }
    eprintln!("and the local features of the {} map images (once)...", train.len());
    let built = crate::map::map_and_features_with_bars(gpu.clone(), model, prep, train, building, 8, OnBadImage::Fail, None, o)?;
    feature_file::write(&path, None, &built.features?)?;
    Ok((built.map, FeatureFile::open(&path)?))
}

fn write_outputs(args: &DemoArgs, building: &Path, reports: &[Report]) -> Result<()> {
    if let Some(path) = &args.report {
        let both: serde_json::Map<String, serde_json::Value> = reports
            .iter()
            .map(|r| Ok((r.relpose.clone(), serde_json::to_value(r).map_err(|e| Error::Invalid(e.to_string()))?)))
            .collect::<Result<_>>()?;
        let text = serde_json::to_string_pretty(&both).map_err(|e| Error::Invalid(e.to_string()))?;
        std::fs::write(path, text).map_err(|e| Error::io(path, e))?;
    }
    let plot = args.plot.clone().unwrap_or_else(|| building.join("demo-curves.png"));
    crate::plot::cumulative_errors(reports.last().expect("two reports"), &plot)?;
    eprintln!("cumulative error curves ({}): {}", reports.last().expect("two reports").relpose, plot.display());
    Ok(())
}
