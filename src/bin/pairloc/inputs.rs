//! The images a batch command reads: paths, a folder, a list file (one
//! set of arguments for `localize`, `features` and `embed`).

use clap::Args;
use pairloc::{Error, Result};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ImageInputs {
    /// Every PNG/JPEG under this folder (recursively, sorted).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// A file of image paths, one a line (blank lines and `#` comments skipped).
    #[arg(long)]
    pub list: Option<PathBuf>,
    /// Images (PNG, JPEG).
    pub images: Vec<PathBuf>,
}

impl ImageInputs {
    /// The paths given, then the folder's images, then the list's, in that
    /// order (an image named twice is there twice); none is an error.
    pub fn paths(&self) -> Result<Vec<PathBuf>> {
        let mut paths = self.images.clone();
        if let Some(dir) = &self.dir {
            walk(dir, &mut paths)?;
        }
        if let Some(list) = &self.list {
            let text = std::fs::read_to_string(list).map_err(|e| Error::io(list, e))?;
            paths.extend(text.lines().map(str::trim).filter(|s| !s.is_empty() && !s.starts_with('#')).map(PathBuf::from));
        }
        if paths.is_empty() {
            return Err(Error::Invalid("no images given (paths, --dir or --list)".into()));
        }
        Ok(paths)
    }
}

fn is_image(p: &Path) -> bool {
    matches!(p.extension().map(|e| e.to_string_lossy().to_lowercase()).as_deref(), Some("png" | "jpg" | "jpeg"))
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let mut entries: Vec<PathBuf> =
        std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?.filter_map(|e| e.ok()).map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            walk(&p, out)?;
        } else if is_image(&p) {
            out.push(p);
        }
    }
    Ok(())
}
