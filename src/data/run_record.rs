//! The run record beside a results file (`poses.csv` -> `poses.csv.run`):
//! what made its records, so that `--resume` adds records only to a file
//! the same run began.
//!
//! A results file names its images and nothing else about how they were
//! localized. Without this, a run resumed with another map (or the same map
//! rebuilt), other options, another format or another input list appended
//! its records to the old ones and reported success: a file of two runs
//! that no reader can tell apart. A `--format` that does not parse the file
//! found no whole record in it and cut it to nothing.
//!
//! Layout: UTF-8 text, a `#` comment line, then one `key<TAB>value` line per
//! entry. Every entry is compared on resuming except those that only help a
//! reader (the pairloc version, the files' paths: a map moved to another
//! folder is the same map).

use super::atomic::write_atomically;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// Entries that are written for a reader but not compared.
const NOT_COMPARED: [&str; 3] = ["pairloc", "map file", "feature file"];

/// What made a results file's records, as ordered `(key, value)` entries.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RunRecord {
    entries: Vec<(String, String)>,
}

/// Where the run record of results file `out` lies.
pub fn path_for(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_os_string();
    name.push(".run");
    PathBuf::from(name)
}

impl RunRecord {
    /// A record with the pairloc version that writes it.
    pub fn new() -> Self {
        let mut record = RunRecord::default();
        record.set("pairloc", env!("CARGO_PKG_VERSION"));
        record
    }

    /// Sets `key` (a later set of the same key replaces the value).
    /// Keys and values are one line each: tabs and line breaks in a value
    /// (a path may hold them) are written as spaces.
    pub fn set(&mut self, key: &str, value: impl std::fmt::Display) {
        let value = value.to_string().replace(['\t', '\n', '\r'], " ");
        match self.entries.iter_mut().find(|(k, _)| k == key) {
            Some(entry) => entry.1 = value,
            None => self.entries.push((key.to_string(), value)),
        }
    }

    pub fn get(&self, key: &str) -> Option<&str> {
        self.entries.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
    }

    /// The compared entries that differ between `then` (the record of the
    /// run that began the file) and this one: `key: then ..., now ...` for
    /// each value that changed, in this record's order, then the keys only
    /// one of the two records has (a mode's own options), in one clause each.
    pub fn differences(&self, then: &RunRecord) -> Vec<String> {
        let compared = |k: &str| !NOT_COMPARED.contains(&k);
        let mut out: Vec<String> = self
            .entries
            .iter()
            .filter(|(k, _)| compared(k))
            .filter_map(|(k, now)| then.get(k).filter(|v| v != now).map(|v| format!("{k}: {v} then, {now} now")))
            .collect();
        let only = |a: &RunRecord, b: &RunRecord| -> Vec<String> { a.entries.iter().map(|(k, _)| k.clone()).filter(|k| compared(k) && b.get(k).is_none()).collect() };
        let (then_only, now_only) = (only(then, self), only(self, then));
        if !then_only.is_empty() {
            out.push(format!("set then, not now: {}", then_only.join(", ")));
        }
        if !now_only.is_empty() {
            out.push(format!("set now, not then: {}", now_only.join(", ")));
        }
        out
    }

    /// Writes the record of results file `out` ([`path_for`]), atomically;
    /// nothing where `out` is there and not a file: a stream (`--out
    /// /dev/stdout`) has nothing to resume and no folder for a record.
    pub fn write(&self, out: &Path) -> Result<()> {
        if std::fs::metadata(out).is_ok_and(|m| !m.is_file()) {
            return Ok(());
        }
        let mut text = format!("# pairloc: what made the records of {}; `--resume` adds to it only with the same\n", out.display());
        for (k, v) in &self.entries {
            text.push_str(&format!("{k}\t{v}\n"));
        }
        write_atomically(&path_for(out), |w| w.write_all(text.as_bytes()))
    }

    /// The record of results file `out`; `None` where it has none.
    pub fn read(out: &Path) -> Result<Option<RunRecord>> {
        let path = path_for(out);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(Error::io(&path, e)),
        };
        Self::parse(&text).map(Some).map_err(|why| Error::Invalid(format!("run record {}: {why}", path.display())))
    }

    fn parse(text: &str) -> std::result::Result<RunRecord, String> {
        let mut record = RunRecord::default();
        for (n, line) in text.lines().enumerate() {
            if line.starts_with('#') || line.is_empty() {
                continue;
            }
            let (k, v) = line.split_once('\t').ok_or_else(|| format!("line {}: not `key<TAB>value`: {line:?}", n + 1))?;
            record.set(k, v);
        }
        Ok(record)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_read_back_and_name_what_differs() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("poses.csv");
        let mut then = RunRecord::new();
        then.set("format", "csv");
        then.set("map file", "/a/office.map");
        then.set("map", "0123");
        then.set("top", 5);
        then.set("intrinsics", "a\tb\nc");
        then.write(&out).unwrap();
        assert_eq!(path_for(&out), dir.path().join("poses.csv.run"));
        let back = RunRecord::read(&out).unwrap().unwrap();
        assert_eq!(back, then);
        assert_eq!(back.get("intrinsics"), Some("a b c"));
        assert!(then.differences(&back).is_empty());

        // The same map in another folder is the same run; other values are not.
        let mut now = then.clone();
        now.set("map file", "/b/office.map");
        assert!(now.differences(&then).is_empty());
        now.set("top", 3);
        now.set("relpose", "hybrid");
        let mut fewer = then.clone();
        fewer.entries.retain(|(k, _)| k != "map");
        now.entries.retain(|(k, _)| k != "map");
        assert_eq!(now.differences(&then), ["top: 5 then, 3 now", "set then, not now: map", "set now, not then: relpose"]);
        assert_eq!(fewer.differences(&then), ["set then, not now: map"]);

        assert!(RunRecord::read(&dir.path().join("other.csv")).unwrap().is_none());
        std::fs::write(path_for(&out), "# x\nno tab here\n").unwrap();
        let err = RunRecord::read(&out).unwrap_err().to_string();
        assert!(err.contains("poses.csv.run") && err.contains("line 2"), "{err}");
    }
}
