//! Atomic file writes for every output that must never be left half
//! written (maps, feature files, `.npy`): a temporary file in the same
//! folder (so the rename cannot cross file systems), written, synced, then
//! renamed over `path` (`tempfile`'s persist). A crash leaves the old file
//! or the new one, never a mix; the temporary file is removed on error.

use crate::error::{Error, Result};
use std::io::{BufWriter, Write};
use std::path::Path;

/// Writes `path` through `fill`, atomically.
pub fn write_atomically(path: &Path, fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let io = |e| Error::io(path, e);
    let tmp = tempfile::NamedTempFile::new_in(dir).map_err(io)?;
    let mut out = BufWriter::new(tmp);
    fill(&mut out).map_err(io)?;
    let tmp = out.into_inner().map_err(|e| io(e.into_error()))?;
    tmp.as_file().sync_all().map_err(io)?;
    tmp.persist(path).map_err(|e| io(e.error))?;
    Ok(())
}
