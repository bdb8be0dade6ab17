//! Batches of image files: images are decoded and preprocessed on a CPU
//! thread while the GPU works on the previous batch.

use crate::error::{Error, Result};
use crate::nn::preprocess::{self, Preprocess};
use crate::nn::resnet::Engine;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// What to do with an image that cannot be read.
pub enum OnBadImage<'a> {
    /// Stop with its error.
    Fail,
    /// Report it and go on without it.
    Skip(&'a mut dyn FnMut(&Path, &Error)),
}

/// Calls `each` with batches of up to `batch` preprocessed images (NCHW,
/// `prep.crop` square) and their paths, in input order. Stops early, between
/// batches, once `stop` is set.
pub fn for_each_batch(
    paths: &[PathBuf],
    prep: Preprocess,
    batch: usize,
    mut on_bad: OnBadImage<'_>,
    stop: &AtomicBool,
    mut each: impl FnMut(&[f32], &[PathBuf]) -> Result<()>,
) -> Result<()> {
    prep.validate()?;
    let batch = batch.max(1);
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
        let (mut pending, mut pending_paths) = (Vec::new(), Vec::new());
        for (path, tensor) in rx {
            match (tensor, &mut on_bad) {
                (Ok(t), _) => {
                    pending.extend(t);
                    pending_paths.push(path);
                    if pending_paths.len() == batch {
                        each(&pending, &pending_paths)?;
                        pending.clear();
                        pending_paths.clear();
                        if stop.load(Ordering::Relaxed) {
                            return Ok(());
                        }
                    }
                }
                (Err(e), OnBadImage::Skip(report)) => report(&path, &e),
                (Err(e), OnBadImage::Fail) => return Err(e),
            }
        }
        if !pending_paths.is_empty() {
            each(&pending, &pending_paths)?;
        }
        Ok(())
    })
}

/// Descriptors of `paths` (row by row) and the paths they belong to, in
/// input order.
pub fn embed_files(
    engine: &mut Engine,
    paths: &[PathBuf],
    prep: Preprocess,
    batch: usize,
    on_bad: OnBadImage<'_>,
) -> Result<(Vec<f32>, Vec<PathBuf>)> {
    let (mut rows, mut kept) = (Vec::new(), Vec::new());
    let side = prep.crop;
    for_each_batch(paths, prep, batch, on_bad, &AtomicBool::new(false), |tensors, batch_paths| {
        rows.extend(engine.embed_nchw(tensors, batch_paths.len(), side, side)?);
        kept.extend_from_slice(batch_paths);
        Ok(())
    })?;
    Ok((rows, kept))
}
