//! The feature file: local features of a map's images, beside the map
//! (`office.map` -> `office.features`), read per image so that a query
//! loads only its candidates' features and a large map is never read whole.
//!
//! Layout (little-endian): magic `PAIRLOC-FEAT` (12 bytes), version (u32),
//! then records to the end of the file, one per image:
//! path length (u32) and UTF-8 path (as the map stores it), image width and
//! height (u32), pinhole intrinsics at that size `fx fy cx cy` (f64;
//! keypoints are stored undistorted), keypoint count n (u32), n `(x, y)`
//! (f32), n x 128 descriptor bytes (RootSIFT, u8), and a 64-bit checksum of
//! the record. 136 bytes a keypoint.
//!
//! Opening scans the record headers only (seeking past the payloads); each
//! record is checked against its checksum when read.

use super::atomic::write_atomically;
use crate::hash::hash64;
use crate::error::{Error, Result};
use crate::features::{Features, DESCRIPTOR_LEN};
use crate::geometry::camera::Intrinsics;
use std::collections::HashMap;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 12] = b"PAIRLOC-FEAT";
pub const FORMAT_VERSION: u32 = 1;
/// Bytes a keypoint takes: position and descriptor.
pub const BYTES_PER_KEYPOINT: usize = 8 + DESCRIPTOR_LEN;
/// Fixed bytes of a record besides its path and keypoints.
const RECORD_FIXED: usize = 4 + 8 + 32 + 4 + 8;
/// More keypoints than this in one record is damage, not data.
const MAX_KEYPOINTS: usize = 1 << 20;

/// One image's features and camera.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureRecord {
    pub path: PathBuf,
    pub camera: Intrinsics,
    pub features: Features,
}

impl AsRef<Features> for FeatureRecord {
    fn as_ref(&self) -> &Features {
        &self.features
    }
}

/// Where a map's feature file lies.
pub fn path_for_map(map: &Path) -> PathBuf {
    map.with_extension("features")
}

/// Serialises one record.
pub fn encode_record(record: &FeatureRecord) -> Vec<u8> {
    let path = record.path.to_string_lossy();
    let f = &record.features;
    let mut out = Vec::with_capacity(RECORD_FIXED + path.len() + f.len() * BYTES_PER_KEYPOINT);
    out.extend_from_slice(&(path.len() as u32).to_le_bytes());
    out.extend_from_slice(path.as_bytes());
    out.extend_from_slice(&f.width.to_le_bytes());
    out.extend_from_slice(&f.height.to_le_bytes());
    let k = &record.camera;
    for v in [k.fx, k.fy, k.cx, k.cy] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&(f.len() as u32).to_le_bytes());
    for p in &f.keypoints {
        out.extend_from_slice(&p[0].to_le_bytes());
        out.extend_from_slice(&p[1].to_le_bytes());
    }
    out.extend_from_slice(&f.descriptors);
    let sum = hash64(&out);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

/// Parses one record (its checksum included); `what` names it in errors.
pub fn decode_record(bytes: &[u8]) -> std::result::Result<FeatureRecord, String> {
    if bytes.len() < RECORD_FIXED {
        return Err("record is truncated".into());
    }
    let (body, sum) = bytes.split_at(bytes.len() - 8);
    if hash64(body) != u64::from_le_bytes(sum.try_into().expect("8 bytes")) {
        return Err("record is damaged (checksum mismatch): rebuild the features with `pairloc map build`".into());
    }
    let mut at = 0usize;
    let mut take = |n: usize| -> std::result::Result<&[u8], String> {
        let end = at.checked_add(n).filter(|&e| e <= body.len()).ok_or("record is truncated")?;
        let out = &body[at..end];
        at = end;
        Ok(out)
    };
    let u32_of = |b: &[u8]| u32::from_le_bytes(b.try_into().expect("4 bytes"));
    let path_len = u32_of(take(4)?) as usize;
    let path = std::str::from_utf8(take(path_len)?).map_err(|_| "path is not UTF-8")?.to_string();
    let width = u32_of(take(4)?);
    let height = u32_of(take(4)?);
    let mut k = [0.0f64; 4];
    for v in &mut k {
        *v = f64::from_le_bytes(take(8)?.try_into().expect("8 bytes"));
    }
    let camera = Intrinsics { fx: k[0], fy: k[1], cx: k[2], cy: k[3] };
    if !camera.is_valid() {
        return Err(format!("{path}: invalid intrinsics {k:?}"));
    }
    let n = u32_of(take(4)?) as usize;
    if n > MAX_KEYPOINTS {
        return Err(format!("{path}: {n} keypoints is more than {MAX_KEYPOINTS}"));
    }
    let keypoints = take(n * 8)?
        .chunks_exact(8)
        .map(|b| [f32::from_le_bytes(b[..4].try_into().expect("4")), f32::from_le_bytes(b[4..].try_into().expect("4"))])
        .collect();
    let descriptors = take(n * DESCRIPTOR_LEN)?.to_vec();
    if at != body.len() {
        return Err(format!("{path}: {} unexpected bytes in the record", body.len() - at));
    }
    Ok(FeatureRecord { path: PathBuf::from(path), camera, features: Features { width, height, keypoints, descriptors } })
}

/// Writes records atomically ([`write_atomically`]): `existing` (a feature
/// file to keep, whose records are copied first) then `fresh`.
pub fn write(path: &Path, existing: Option<&Path>, fresh: &[FeatureRecord]) -> Result<()> {
    // Open the file to keep first, so that an error names it, not `path`.
    let mut kept = existing.map(|old| std::fs::File::open(old).map_err(|e| Error::io(old, e))).transpose()?;
    write_atomically(path, |out| {
        match kept.as_mut() {
            Some(src) => {
                std::io::copy(src, out)?;
            }
            None => {
                out.write_all(MAGIC)?;
                out.write_all(&FORMAT_VERSION.to_le_bytes())?;
            }
        }
        fresh.iter().try_for_each(|r| out.write_all(&encode_record(r)))
    })
}

/// Where a feature file's bytes come from: a file on disk, or bytes in
/// memory (a browser's download).
trait Source: Read + Seek + Send {}
impl<T: Read + Seek + Send> Source for T {}

/// An open feature file: an index of its records, read one at a time.
pub struct FeatureFile {
    path: PathBuf,
    reader: Box<dyn Source>,
    /// Stored path -> (offset, length) of its record.
    index: HashMap<PathBuf, (u64, usize)>,
    keypoints: usize,
    /// The most keypoints one record holds.
    max_record_keypoints: usize,
    /// Distinct (width, height, intrinsics) of the records.
    cameras: Vec<(u32, u32, Intrinsics)>,
}

impl FeatureFile {
    pub fn open(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let size = file.metadata().map_err(|e| Error::io(path, e))?.len();
        Self::index(path, Box::new(BufReader::new(file)), size)
    }

    /// A feature file held in memory; `name` names it in errors.
    pub fn from_bytes(name: &str, bytes: Vec<u8>) -> Result<Self> {
        let size = bytes.len() as u64;
        Self::index(Path::new(name), Box::new(std::io::Cursor::new(bytes)), size)
    }

    /// Reads every record's header into the index.
    fn index(path: &Path, mut reader: Box<dyn Source>, size: u64) -> Result<Self> {
        let bad = |why: String| Error::Invalid(format!("feature file {}: {why}", path.display()));
        let mut head = [0u8; 16];
        reader.read_exact(&mut head).map_err(|_| bad("not a pairloc feature file".into()))?;
        if &head[..12] != MAGIC {
            return Err(bad("not a pairloc feature file".into()));
        }
        let version = u32::from_le_bytes(head[12..16].try_into().expect("4 bytes"));
        if version > FORMAT_VERSION {
            return Err(bad(format!("format version {version} is newer than this pairloc reads ({FORMAT_VERSION}); upgrade pairloc")));
        }
        let (mut index, mut keypoints, mut max_record_keypoints, mut at) = (HashMap::new(), 0usize, 0usize, 16u64);
        let mut cameras: Vec<(u32, u32, Intrinsics)> = Vec::new();
        while at < size {
            let head = scan_record(&mut reader, size - at).map_err(|why| bad(format!("record at byte {at}: {why}")))?;
            if !cameras.contains(&head.camera) {
                cameras.push(head.camera);
            }
            index.insert(head.path, (at, head.len));
            keypoints += head.keypoints;
            max_record_keypoints = max_record_keypoints.max(head.keypoints);
            at += head.len as u64;
        }
        Ok(FeatureFile { path: path.to_path_buf(), reader, index, keypoints, max_record_keypoints, cameras })
    }

    pub fn images(&self) -> usize {
        self.index.len()
    }

    pub fn keypoints(&self) -> usize {
        self.keypoints
    }

    /// The most keypoints of one image.
    pub fn max_record_keypoints(&self) -> usize {
        self.max_record_keypoints
    }

    /// The distinct (width, height, intrinsics) of the map's images.
    pub fn cameras(&self) -> &[(u32, u32, Intrinsics)] {
        &self.cameras
    }

    /// The distinct intrinsics of the map's images of this size.
    pub fn cameras_at(&self, width: u32, height: u32) -> Vec<Intrinsics> {
        self.cameras.iter().filter(|c| c.0 == width && c.1 == height).map(|c| c.2).collect()
    }

    pub fn contains(&self, image: &Path) -> bool {
        self.index.contains_key(image)
    }

    /// The record of a stored image path, `None` when the file has none.
    pub fn read(&mut self, image: &Path) -> Result<Option<FeatureRecord>> {
        let Some(&(offset, len)) = self.index.get(image) else { return Ok(None) };
        let mut bytes = vec![0u8; len];
        let io = |e| Error::io(&self.path, e);
        self.reader.seek(SeekFrom::Start(offset)).map_err(io)?;
        self.reader.read_exact(&mut bytes).map_err(|e| Error::io(&self.path, e))?;
        decode_record(&bytes)
            .map(Some)
            .map_err(|why| Error::Invalid(format!("feature file {}: {}: {why}", self.path.display(), image.display())))
    }
}

struct RecordHead {
    path: PathBuf,
    len: usize,
    keypoints: usize,
    camera: (u32, u32, Intrinsics),
}

/// Reads one record's header and skips its payload.
fn scan_record(reader: &mut dyn Source, left: u64) -> std::result::Result<RecordHead, String> {
    let mut word = [0u8; 4];
    reader.read_exact(&mut word).map_err(|_| "truncated")?;
    let path_len = u32::from_le_bytes(word) as usize;
    if (path_len + RECORD_FIXED) as u64 > left {
        return Err("truncated".into());
    }
    let mut path = vec![0u8; path_len];
    reader.read_exact(&mut path).map_err(|_| "truncated")?;
    let path = String::from_utf8(path).map_err(|_| "path is not UTF-8")?;
    let mut fixed = [0u8; 8 + 32 + 4];
    reader.read_exact(&mut fixed).map_err(|_| "truncated")?;
    let n = u32::from_le_bytes(fixed[40..44].try_into().expect("4 bytes")) as usize;
    if n > MAX_KEYPOINTS {
        return Err(format!("{n} keypoints is more than {MAX_KEYPOINTS}"));
    }
    let len = RECORD_FIXED + path_len + n * BYTES_PER_KEYPOINT;
    if len as u64 > left {
        return Err("truncated".into());
    }
    let rest = (n * BYTES_PER_KEYPOINT + 8) as i64;
    reader.seek(SeekFrom::Current(rest)).map_err(|e| e.to_string())?;
    let u32_at = |i: usize| u32::from_le_bytes(fixed[i..i + 4].try_into().expect("4 bytes"));
    let f64_at = |i: usize| f64::from_le_bytes(fixed[i..i + 8].try_into().expect("8 bytes"));
    let k = Intrinsics { fx: f64_at(8), fy: f64_at(16), cx: f64_at(24), cy: f64_at(32) };
    Ok(RecordHead { path: PathBuf::from(path), len, keypoints: n, camera: (u32_at(0), u32_at(4), k) })
}
