//! Batches of image files: images are decoded and preprocessed on a CPU
//! thread while the GPU works on the previous batch.

use crate::error::{Error, Result};
use crate::features::Gray;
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

/// What the decoding thread prepares of each image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Prepare {
    /// The network's input only.
    Tensor,
    /// Also the full-size grey image (for local features).
    TensorAndGray,
}

/// Calls `each` with batches of up to `batch` preprocessed images (NCHW,
/// `prep.crop` square), their paths and (with [`Prepare::TensorAndGray`])
/// their grey images, in input order. Stops early, between batches, once
/// `stop` is set.
pub fn for_each_batch(
    paths: &[PathBuf],
    prep: Preprocess,
    prepare: Prepare,
    batch: usize,
    mut on_bad: OnBadImage<'_>,
    stop: &AtomicBool,
    mut each: impl FnMut(&[f32], &[PathBuf], &[Gray]) -> Result<()>,
) -> Result<()> {
    prep.validate()?;
    let batch = batch.max(1);
    type Decoded = Result<(Vec<f32>, Option<Gray>)>;
    let (tx, rx) = std::sync::mpsc::sync_channel::<(PathBuf, Decoded)>(2 * batch);
    std::thread::scope(|scope| {
        scope.spawn(move || {
            for path in paths {
                let decoded = preprocess::load(path).and_then(|img| {
                    let gray = (prepare == Prepare::TensorAndGray).then(|| Gray::from_rgb(&img));
                    Ok((prep.tensor(&img)?, gray))
                });
                if tx.send((path.clone(), decoded)).is_err() {
                    return;
                }
            }
        });
        let (mut pending, mut pending_paths, mut pending_grays) = (Vec::new(), Vec::new(), Vec::new());
        for (path, decoded) in rx {
            match (decoded, &mut on_bad) {
                (Ok((t, gray)), _) => {
                    pending.extend(t);
                    pending_paths.push(path);
                    pending_grays.extend(gray);
                    if pending_paths.len() == batch {
                        each(&pending, &pending_paths, &pending_grays)?;
                        pending.clear();
                        pending_paths.clear();
                        pending_grays.clear();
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
            each(&pending, &pending_paths, &pending_grays)?;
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
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(Vec<f32>, Vec<PathBuf>)> {
    let (mut rows, mut kept) = (Vec::new(), Vec::new());
    let side = prep.crop;
    for_each_batch(paths, prep, Prepare::Tensor, batch, on_bad, &AtomicBool::new(false), |tensors, batch_paths, _| {
        rows.extend(engine.embed_nchw(tensors, batch_paths.len(), side, side)?);
        kept.extend_from_slice(batch_paths);
        progress(kept.len(), paths.len());
        Ok(())
    })?;
    Ok((rows, kept))
}
