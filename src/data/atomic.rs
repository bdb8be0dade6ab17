//! Atomic file writes for every output that must never be left half
//! written (maps, feature files, `.npy`): a temporary file in the same
//! folder (so the rename cannot cross file systems), written, synced, then
//! renamed over `path` (`tempfile`'s persist). A crash leaves the old file
//! or the new one, never a mix; the temporary file is removed on error.
//!
//! The file gets the permissions a plain write would give it: those of the
//! file it replaces, else 0o666 less the umask. (`tempfile`'s default,
//! 0o600, is right for a secret and wrong for a map that a web server, a
//! Ray worker running as another user or a colleague reads.)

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
    let tmp = plain_file_builder().tempfile_in(dir).map_err(io)?;
    keep_permissions(path, tmp.as_file()).map_err(io)?;
    let mut out = BufWriter::new(tmp);
    fill(&mut out).map_err(io)?;
    let tmp = out.into_inner().map_err(|e| io(e.into_error()))?;
    tmp.as_file().sync_all().map_err(io)?;
    tmp.persist(path).map_err(|e| io(e.error))?;
    Ok(())
}

/// A temporary file's builder whose new file gets the permissions
/// `std::fs::write` gives a new file: 0o666, narrowed by the umask in the
/// open call. (Elsewhere than on Unix `tempfile`'s default is already a
/// plain file's.)
fn plain_file_builder() -> tempfile::Builder<'static, 'static> {
    #[allow(unused_mut)]
    let mut builder = tempfile::Builder::new();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    builder
}

/// Gives `tmp` the permissions of the file at `path` where there is one, as
/// a write in place would have kept them.
fn keep_permissions(path: &Path, tmp: &std::fs::File) -> std::io::Result<()> {
    match std::fs::metadata(path) {
        Ok(meta) if meta.is_file() => tmp.set_permissions(meta.permissions()),
        _ => Ok(()),
    }
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn mode(path: &Path) -> u32 {
        std::fs::metadata(path).unwrap().permissions().mode() & 0o777
    }

    #[test]
    fn a_new_file_gets_a_plain_writes_permissions() {
        let dir = tempfile::tempdir().unwrap();
        let plain = dir.path().join("plain");
        std::fs::write(&plain, b"x").unwrap();
        let atomic = dir.path().join("atomic");
        write_atomically(&atomic, &mut |out: &mut dyn Write| out.write_all(b"x")).unwrap();
        assert_eq!(mode(&atomic), mode(&plain), "the umask's narrowing of 0o666, as std::fs::write");
    }

    #[test]
    fn a_replaced_file_keeps_its_permissions() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map");
        std::fs::write(&path, b"old").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666)).unwrap();
        write_atomically(&path, &mut |out: &mut dyn Write| out.write_all(b"new")).unwrap();
        assert_eq!(mode(&path), 0o666, "kept exactly, not narrowed by the umask");
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
    }
}
