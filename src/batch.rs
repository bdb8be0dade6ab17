//! Batch embedding of image files: images are decoded and preprocessed on a
//! CPU thread while the GPU runs the previous batch.

use crate::error::{Error, Result};
use crate::nn::preprocess::{self, Preprocess};
use crate::nn::resnet::Engine;
use std::path::{Path, PathBuf};

/// What to do with an image that cannot be read.
pub enum OnBadImage<'a> {
    /// Stop with its error.
    Fail,
    /// Report it and go on without it.
    Skip(&'a mut dyn FnMut(&Path, &Error)),
}

/// Descriptors of `paths` (row by row) and the paths they belong to, in
/// input order.
pub fn embed_files(
    engine: &mut Engine,
    paths: &[PathBuf],
    prep: Preprocess,
    batch: usize,
    mut on_bad: OnBadImage<'_>,
) -> Result<(Vec<f32>, Vec<PathBuf>)> {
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
        let side = prep.crop;
        let (mut rows, mut kept) = (Vec::new(), Vec::new());
        let (mut pending, mut pending_paths) = (Vec::new(), Vec::new());
        let mut flush = |pending: &mut Vec<f32>, pending_paths: &mut Vec<PathBuf>| -> Result<()> {
            if !pending_paths.is_empty() {
                rows.extend(engine.embed_nchw(pending, pending_paths.len(), side, side)?);
                kept.append(pending_paths);
                pending.clear();
            }
            Ok(())
        };
        for (path, tensor) in rx {
            match (tensor, &mut on_bad) {
                (Ok(t), _) => {
                    pending.extend(t);
                    pending_paths.push(path);
                    if pending_paths.len() == batch {
                        flush(&mut pending, &mut pending_paths)?;
                    }
                }
                (Err(e), OnBadImage::Skip(report)) => report(&path, &e),
                (Err(e), OnBadImage::Fail) => return Err(e),
            }
        }
        flush(&mut pending, &mut pending_paths)?;
        Ok((rows, kept))
    })
}
