//! `pairloc map build | add | info`.

use crate::DeviceArgs;
use clap::{Args, Subcommand};
use pairloc::batch::OnBadImage;
use pairloc::data::dataset;
use pairloc::data::map_file::Map;
use pairloc::mapping::{add_images, scene_counts};
use pairloc::nn::preprocess::Preprocess;
use pairloc::nn::resnet::Engine;
use pairloc::nn::weights::{fingerprint, load_model, preferred_preprocess};
use pairloc::{Error, Result};
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum MapCommand {
    /// Encode a dataset split into a new map file.
    Build(BuildArgs),
    /// Append a dataset's images that are not in the map yet (the others are not re-encoded).
    Add(AddArgs),
    /// Print counts per scene, the weights' fingerprint and the size.
    Info {
        /// The map file.
        #[arg(long)]
        map: PathBuf,
    },
}

#[derive(Args)]
pub struct DatasetArgs {
    /// Weights (safetensors) or `synthetic:resnet34[:SEED]`.
    #[arg(long)]
    pub weights: String,
    /// A 7-Scenes root or scene folder, a Cambridge folder or dataset_*.txt,
    /// a COLMAP images.txt, or a CSV of posed images.
    #[arg(long)]
    pub dataset: PathBuf,
    /// `train` or `test` (7-Scenes split files; Cambridge dataset_{train,test}.txt).
    #[arg(long, default_value = "train")]
    pub split: String,
    /// 7scenes, cambridge, colmap or csv (default: detected from the layout).
    #[arg(long)]
    pub format: Option<String>,
    /// Folder of a COLMAP model's images (default: beside images.txt).
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// Report unreadable images and leave them out instead of failing.
    #[arg(long)]
    pub skip_bad: bool,
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    #[command(flatten)]
    pub device: DeviceArgs,
}

#[derive(Args)]
pub struct BuildArgs {
    #[command(flatten)]
    pub data: DatasetArgs,
    /// The map file to write (atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// Short side after resizing (default: the model's, from its metadata, else 256).
    #[arg(long)]
    pub resize: Option<usize>,
    /// Centre crop (default: the model's, else 224).
    #[arg(long)]
    pub crop: Option<usize>,
}

#[derive(Args)]
pub struct AddArgs {
    #[command(flatten)]
    pub data: DatasetArgs,
    /// The map file to extend (rewritten atomically).
    #[arg(long)]
    pub map: PathBuf,
}

pub fn run(cmd: &MapCommand) -> Result<()> {
    match cmd {
        MapCommand::Build(a) => {
            let preferred = preferred_preprocess(&a.data.weights).unwrap_or_default();
            let prep = Preprocess { resize: a.resize.unwrap_or(preferred.resize), crop: a.crop.unwrap_or(preferred.crop) };
            let mut map = Map::new(0, "", prep);
            let added = encode_into(&mut map, &a.data, None)?;
            map.write(&a.out)?;
            eprintln!("wrote {} ({added} images)", a.out.display());
            Ok(())
        }
        MapCommand::Add(a) => {
            let mut map = Map::read(&a.map)?;
            let added = encode_into(&mut map, &a.data, Some(&a.map))?;
            map.write(&a.map)?;
            eprintln!("added {added} images to {} ({} in all)", a.map.display(), map.entries.len());
            Ok(())
        }
        MapCommand::Info { map } => info(map),
    }
}

/// The dataset root that stored paths are relative to.
fn root_of(dataset: &Path) -> PathBuf {
    if dataset.is_dir() { dataset.to_path_buf() } else { dataset.parent().map(Path::to_path_buf).unwrap_or_default() }
}

fn encode_into(map: &mut Map, a: &DatasetArgs, existing: Option<&Path>) -> Result<usize> {
    let (split, format) = (crate::parse_split(&a.split)?, crate::parse_format(a.format.as_deref())?);
    let images = dataset::load(&a.dataset, split, format, a.images.as_deref())?;
    let (backbone, head) = load_model(&a.weights)?;
    let print = fingerprint(&backbone, head.as_ref());
    match existing {
        Some(path) => map.check_weights(&print, path)?,
        None => {
            map.weights_fingerprint = print;
            map.descriptor_len = backbone.descriptor_len();
        }
    }
    let mut engine = Engine::new(a.device.open()?, &backbone)?;
    let mut report = |path: &Path, e: &Error| eprintln!("skipped {}: {e}", path.display());
    let on_bad = if a.skip_bad { OnBadImage::Skip(&mut report) } else { OnBadImage::Fail };
    add_images(map, &mut engine, &images, &root_of(&a.dataset), a.batch, on_bad)
}

fn info(path: &Path) -> Result<()> {
    let map = Map::read(path)?;
    let size = std::fs::metadata(path).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?.len();
    println!("map:            {}", path.display());
    println!("images:         {}", map.entries.len());
    println!("descriptor:     {} floats", map.descriptor_len);
    println!("weights:        {}", map.weights_fingerprint);
    println!("preprocessing:  resize {}, crop {}", map.preprocess.resize, map.preprocess.crop);
    println!("size:           {:.2} MiB", size as f64 / (1 << 20) as f64);
    for (scene, n) in scene_counts(&map) {
        println!("scene {scene}: {n} images");
    }
    Ok(())
}
