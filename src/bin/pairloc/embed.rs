//! `pairloc embed`: images to an N x 512 float32 .npy.

use crate::DeviceArgs;
use clap::Args;
use pairloc::data::npy;
use pairloc::batch::{embed_files, OnBadImage};
use pairloc::nn::preprocess::Preprocess;
use pairloc::nn::resnet::Engine;
use pairloc::nn::model::load_backbone;
use pairloc::{Error, Result};
use std::path::PathBuf;

#[derive(Args)]
pub struct EmbedArgs {
    /// Backbone weights: a torchvision resnet34/resnet18 state dict in
    /// safetensors, or `synthetic:resnet34[:SEED]` for deterministic random weights.
    #[arg(long)]
    pub weights: String,
    /// Output .npy (N x 512 little-endian float32, one row per image in input order).
    #[arg(long)]
    pub out: PathBuf,
    /// Report unreadable images on stderr and leave them out instead of failing;
    /// the paths of the rows written go to OUT with extension `.rows.txt`.
    #[arg(long)]
    pub skip_bad: bool,
    /// Images per GPU forward.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Short side after resizing.
    #[arg(long, default_value_t = 256)]
    pub resize: usize,
    /// Centre crop size.
    #[arg(long, default_value_t = 224)]
    pub crop: usize,
    #[command(flatten)]
    pub device: DeviceArgs,
    #[command(flatten)]
    pub inputs: crate::inputs::ImageInputs,
}

pub fn run(args: &EmbedArgs) -> Result<()> {
    let paths = args.inputs.paths()?;
    let prep = Preprocess { resize: args.resize, crop: args.crop };
    prep.validate()?;
    let weights = load_backbone(&args.weights)?;
    let mut engine = Engine::new(args.device.open()?, &weights)?;
    let batch = args.batch.max(1);
    let mut report = |path: &std::path::Path, e: &Error| eprintln!("skipped {}: {e}", path.display());
    let on_bad = if args.skip_bad { OnBadImage::Skip(&mut report) } else { OnBadImage::Fail };
    let bar = crate::localize::progress_bar(paths.len());
    let (rows, kept) = embed_files(&mut engine, &paths, prep, batch, on_bad, &mut |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    npy::write_f32(&args.out, &rows, &[kept.len(), engine.descriptor_len()])?;
    if args.skip_bad {
        let list = args.out.with_extension("rows.txt");
        let text: String = kept.iter().map(|p| format!("{}\n", p.display())).collect();
        std::fs::write(&list, text).map_err(|e| Error::io(list, e))?;
    }
    eprintln!("wrote {} descriptors to {}", kept.len(), args.out.display());
    Ok(())
}
