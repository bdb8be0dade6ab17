//! `pairloc demo`: render the default synthetic building (cached), map its
//! training sequences with the bundled model, localize its test sequences,
//! print the per-room table beside the retrieval-only baseline, plot.

use crate::DeviceArgs;
use clap::Args;
use pairloc::batch::OnBadImage;
use pairloc::data::map_file::Map;
use pairloc::data::seven_scenes::{self, Split};
use pairloc::eval::{evaluate, table};
use pairloc::localizer::{Localizer, LocalizerOptions};
use pairloc::mapping::add_images;
use pairloc::nn::resnet::Engine;
use pairloc::nn::weights::{fingerprint, load_model, preferred_preprocess, trained_scenes};
use pairloc::synth::{generate, SynthOptions};
use pairloc::{Error, Result};
use std::path::PathBuf;

/// The model trained on `pairloc synth` data (see the README's model card).
pub const BUNDLED_MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/pairloc-synth-r18.safetensors");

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
/// frames per room make the map (1600 images, the room seen from all
/// around), one more walk is the test. The first walks are the same as
/// `pairloc synth`'s defaults, so the bundled model's training walks (see the
/// README's model card) never include the test walk (the 17th).
fn demo_capture() -> SynthOptions {
    SynthOptions { frames: 1700, train_sequences: 16, test_sequences: 1, ..SynthOptions::default() }
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let weights = match &args.weights {
        Some(w) => w.clone(),
        None if std::path::Path::new(BUNDLED_MODEL).is_file() => BUNDLED_MODEL.to_string(),
        None => {
            return Err(Error::Invalid(format!(
                "no bundled model in this build ({BUNDLED_MODEL}); pass --weights: a model from weights-tools/train.py, \
                 or synthetic:resnet18 to see the pipeline run (its poses are meaningless)"
            )))
        }
    };
    let gpu = args.device.open()?;
    let options = demo_capture();
    let building = cache_dir(args).join(format!(
        "synth-{}rooms-{}frames-{}x{}-seed{}-{}train-{}test",
        options.rooms, options.frames, options.width, options.height, options.seed, options.train_sequences, options.test_sequences
    ));
    let marker = building.join(".complete");
    if !marker.exists() {
        eprintln!("rendering the demo building into {} (once)...", building.display());
        generate(&gpu, &building, &options, |_, _| {})?;
        std::fs::write(&marker, "").map_err(|e| Error::Invalid(format!("{}: {e}", marker.display())))?;
    }
    let (backbone, head) = load_model(&weights)?;
    let head = head.ok_or_else(|| Error::Invalid(format!("{weights}: no relative-pose head")))?;
    let preferred = preferred_preprocess(&weights).unwrap_or_default();
    let prep = pairloc::nn::preprocess::Preprocess { resize: args.resize.unwrap_or(preferred.resize), crop: args.crop.unwrap_or(preferred.crop) };
    let train = seven_scenes::read(&building, Split::Train)?;
    let test = seven_scenes::read(&building, Split::Test)?;
    eprintln!("mapping {} training frames, localizing {} test frames on {}", train.len(), test.len(), gpu.info.name);
    let mut map = Map::new(backbone.descriptor_len(), &fingerprint(&backbone, Some(&head)), prep);
    let mut engine = Engine::new(gpu.clone(), &backbone)?;
    add_images(&mut map, &mut engine, &train, &building, 8, OnBadImage::Fail)?;
    drop(engine);
    let mut localizer = Localizer::new(gpu, &backbone, Some(&head), &map, LocalizerOptions::default())?;
    let poses: Vec<_> = map.entries.iter().map(|e| e.pose).collect();
    let report = evaluate(&mut localizer, &test, &poses, 5, false, 8)?;
    print!("{}", table(&report));
    if let Some(trained) = trained_scenes(&weights) {
        let unseen: Vec<_> = report.scenes.iter().map(|s| s.scene.as_str()).filter(|s| !trained.iter().any(|t| t == s)).collect();
        if !unseen.is_empty() {
            println!("not in the model's training data (mapped only): {}", unseen.join(", "));
        }
    }
    let plot = args.plot.clone().unwrap_or_else(|| building.join("demo-curves.png"));
    pairloc::plot::cumulative_errors(&report, &plot)?;
    eprintln!("cumulative error curves: {}", plot.display());
    Ok(())
}
