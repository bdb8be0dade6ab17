//! `pairloc embed`: images to an N x 512 float32 .npy.

use crate::DeviceArgs;
use clap::Args;
use pairloc::data::npy;
use pairloc::nn::preprocess::{self, Preprocess};
use pairloc::nn::resnet::Engine;
use pairloc::nn::weights::load_backbone;
use pairloc::{Error, Result};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct EmbedArgs {
    /// Backbone weights: a torchvision resnet34/resnet18 state dict in
    /// safetensors, or `synthetic:resnet34[:SEED]` for deterministic random weights.
    #[arg(long)]
    pub weights: String,
    /// Output .npy (N x 512 little-endian float32, one row per image in input order).
    #[arg(long)]
    pub out: PathBuf,
    /// A file listing image paths, one a line (blank lines and `#` comments skipped).
    #[arg(long)]
    pub list: Option<PathBuf>,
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
    /// Images (PNG, JPEG).
    pub images: Vec<PathBuf>,
}

fn read_list(path: &Path) -> Result<Vec<PathBuf>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
    Ok(text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')).map(PathBuf::from).collect())
}

pub fn run(args: &EmbedArgs) -> Result<()> {
    let mut paths = args.images.clone();
    if let Some(list) = &args.list {
        paths.extend(read_list(list)?);
    }
    if paths.is_empty() {
        return Err(Error::Invalid("no images given (pass paths or --list FILE)".into()));
    }
    let prep = Preprocess { resize: args.resize, crop: args.crop };
    prep.validate()?;
    let weights = load_backbone(&args.weights)?;
    let mut engine = Engine::new(args.device.open()?, &weights)?;
    let batch = args.batch.max(1);
    let (rows, kept) = embed_paths(&mut engine, &paths, prep, batch, args.skip_bad)?;
    npy::write_f32(&args.out, &rows, &[kept.len(), engine.descriptor_len()])?;
    if args.skip_bad {
        let list = args.out.with_extension("rows.txt");
        let text: String = kept.iter().map(|p| format!("{}\n", p.display())).collect();
        std::fs::write(&list, text).map_err(|e| Error::Invalid(format!("{}: {e}", list.display())))?;
    }
    eprintln!("wrote {} descriptors to {}", kept.len(), args.out.display());
    Ok(())
}

/// Decodes on a CPU thread while the GPU runs the previous batch.
fn embed_paths(
    engine: &mut Engine,
    paths: &[PathBuf],
    prep: Preprocess,
    batch: usize,
    skip_bad: bool,
) -> Result<(Vec<f32>, Vec<PathBuf>)> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<(PathBuf, Result<Vec<f32>>)>(2 * batch);
    std::thread::scope(|scope| {
        scope.spawn(move || {
            for path in paths {
                let tensor = preprocess::load(path).and_then(|img| prep.tensor(&img));
                if tx.send((path.clone(), tensor)).is_err() {
                    return;
                }
            }
        });
        let mut rows = Vec::new();
        let mut kept = Vec::new();
        let mut pending = Vec::new();
        let mut pending_paths = Vec::new();
        let side = prep.crop;
        let mut flush = |pending: &mut Vec<f32>, pending_paths: &mut Vec<PathBuf>| -> Result<()> {
            if !pending_paths.is_empty() {
                rows.extend(engine.embed_nchw(pending, pending_paths.len(), side, side)?);
                kept.append(pending_paths);
                pending.clear();
            }
            Ok(())
        };
        for (path, tensor) in rx {
            match tensor {
                Ok(t) => {
                    pending.extend(t);
                    pending_paths.push(path);
                    if pending_paths.len() == batch {
                        flush(&mut pending, &mut pending_paths)?;
                    }
                }
                Err(e) if skip_bad => eprintln!("skipped: {e}"),
                Err(e) => return Err(e),
            }
        }
        flush(&mut pending, &mut pending_paths)?;
        Ok((rows, kept))
    })
}
