//! The feature file: local features of a map's images, beside the map
//! (`office.map` -> `office.features`), read per image so that a query
//! loads only its candidates' features and a large map is never read whole.
//!
//! Layout (little-endian): magic `PAIRLOC-FEAT` (12 bytes), version (u32),
//! then records to the end of the file, one per image:
//! path length (u32) and UTF-8 path (as the map stores it), image width and
//! height (u32), pinhole intrinsics at that size `fx fy cx cy` (f64;
//! keypoints are stored undistorted), the pose the map gives the image
//! `qw qx qy qz x y z` (f64, camera-to-world, as the map file stores it;
//! NaNs where unknown), keypoint count n (u32), n `(x, y)` (f32), n x 128
//! descriptor bytes (RootSIFT, u8), and a 64-bit checksum of the record.
//! 136 bytes a keypoint. Version 1 had no pose; its files are read (their
//! records' poses unknown) and upgraded when `map add` appends to them.
//!
//! Why the pose: records are found by the image's path as the map stores
//! it, and two datasets of one layout share their paths (every 7-Scenes
//! scene has a `seq-01/frame-000000.color.png`). A feature file beside
//! another map with such paths would give every candidate another image's
//! keypoints, and wrong poses with no error; the pose tells the two apart
//! ([`FeatureFile::check_made_for`]).
//!
//! Opening scans the record headers only (seeking past the payloads); each
//! record is checked against its checksum when read.

use super::atomic::write_atomically;
use crate::hash::hash64;
use crate::error::{Error, Result};
use crate::features::{Features, DESCRIPTOR_LEN};
use crate::geometry::camera::Intrinsics;
use crate::geometry::{quat_from_wxyz, quat_to_wxyz, Pose, Vec3};
use std::collections::HashMap;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 12] = b"PAIRLOC-FEAT";
pub const FORMAT_VERSION: u32 = 2;
/// Bytes a keypoint takes: position and descriptor.
pub const BYTES_PER_KEYPOINT: usize = 8 + DESCRIPTOR_LEN;
/// Bytes of a record's pose (from version 2).
const POSE_BYTES: usize = 7 * 8;

/// Fixed bytes of a record of `version` besides its path and keypoints:
/// the path's length, the size, the intrinsics, (the pose,) the keypoint
/// count, the checksum.
fn record_fixed(version: u32) -> usize {
    4 + 8 + 32 + if version >= 2 { POSE_BYTES } else { 0 } + 4 + 8
}
/// More keypoints than this in one record is damage, not data.
const MAX_KEYPOINTS: usize = 1 << 20;

/// One image's features and camera.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureRecord {
    pub path: PathBuf,
    pub camera: Intrinsics,
    /// The pose the map gives the image these features are of
    /// (camera-to-world); `None` in a file of version 1, which did not
    /// record it.
    pub pose: Option<Pose>,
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
    let mut out = Vec::with_capacity(record_fixed(FORMAT_VERSION) + path.len() + f.len() * BYTES_PER_KEYPOINT);
    out.extend_from_slice(&(path.len() as u32).to_le_bytes());
    out.extend_from_slice(path.as_bytes());
    out.extend_from_slice(&f.width.to_le_bytes());
    out.extend_from_slice(&f.height.to_le_bytes());
    let k = &record.camera;
    for v in [k.fx, k.fy, k.cx, k.cy] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for v in pose_words(record.pose.as_ref()) {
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

/// A pose as a record stores it; NaNs where unknown.
fn pose_words(pose: Option<&Pose>) -> [f64; 7] {
    match pose {
        Some(p) => {
            let q = quat_to_wxyz(&p.rotation);
            [q[0], q[1], q[2], q[3], p.center.x, p.center.y, p.center.z]
        }
        None => [f64::NAN; 7],
    }
}

/// A record's pose words as a pose: `None` for the NaNs of an unknown one,
/// an error for any other non-pose.
fn pose_of_words(w: [f64; 7]) -> std::result::Result<Option<Pose>, String> {
    if w.iter().all(|v| v.is_nan()) {
        return Ok(None);
    }
    let rotation = quat_from_wxyz([w[0], w[1], w[2], w[3]]).ok_or_else(|| format!("bad pose rotation {:?}", &w[..4]))?;
    if !w[4..].iter().all(|v| v.is_finite()) {
        return Err(format!("non-finite pose position {:?}", &w[4..]));
    }
    Ok(Some(Pose::new(rotation, Vec3::new(w[4], w[5], w[6]))))
}

/// Parses one record of this version's layout (its checksum included).
pub fn decode_record(bytes: &[u8]) -> std::result::Result<FeatureRecord, String> {
    decode_record_of(bytes, FORMAT_VERSION)
}

/// Parses one record of a file of `version`.
fn decode_record_of(bytes: &[u8], version: u32) -> std::result::Result<FeatureRecord, String> {
    if bytes.len() < record_fixed(version) {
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
    let pose = if version >= 2 {
        let mut w = [0.0f64; 7];
        for v in &mut w {
            *v = f64::from_le_bytes(take(8)?.try_into().expect("8 bytes"));
        }
        pose_of_words(w).map_err(|why| format!("{path}: {why}"))?
    } else {
        None
    };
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
    Ok(FeatureRecord { path: PathBuf::from(path), camera, pose, features: Features { width, height, keypoints, descriptors } })
}

/// Writes records atomically ([`write_atomically`]): `existing` (a feature
/// file to keep, whose records are copied first) then `fresh`. A file to
/// keep of an older version is rewritten in this one, record by record.
pub fn write(path: &Path, existing: Option<&Path>, fresh: &[FeatureRecord]) -> Result<()> {
    // Open the file to keep first, so that an error names it, not `path`;
    // its header says whether it is copied as it is or upgraded.
    let (mut copied, mut upgraded) = (None, None);
    if let Some(old) = existing {
        let mut file = std::fs::File::open(old).map_err(|e| Error::io(old, e))?;
        if file_version(&mut file, old)? == FORMAT_VERSION {
            file.seek(SeekFrom::Start(0)).map_err(|e| Error::io(old, e))?;
            copied = Some(file);
        } else {
            // An older file's records, in file order, read (and checked) before anything is written.
            upgraded = Some(FeatureFile::open(old)?.records_in_order()?);
        }
    }
    write_atomically(path, |out| {
        match copied.as_mut() {
            Some(src) => {
                std::io::copy(src, out)?;
            }
            None => {
                out.write_all(MAGIC)?;
                out.write_all(&FORMAT_VERSION.to_le_bytes())?;
            }
        }
        upgraded.iter().flatten().chain(fresh).try_for_each(|r| out.write_all(&encode_record(r)))
    })
}

/// Where a feature file's bytes come from: a file on disk, or bytes in
/// memory (a browser's download).
trait Source: Read + Seek + Send {}
impl<T: Read + Seek + Send> Source for T {}

/// A record's place in its file, and the pose its header gives.
struct Indexed {
    offset: u64,
    len: usize,
    pose: Option<Pose>,
}

/// The format version of a feature file, from its 16-byte header (read
/// from the reader's position); an error naming `path` where the header is
/// not a feature file's or is of a newer version.
fn file_version(reader: &mut impl Read, path: &Path) -> Result<u32> {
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
    Ok(version)
}

/// An open feature file: an index of its records, read one at a time.
pub struct FeatureFile {
    path: PathBuf,
    reader: Box<dyn Source>,
    version: u32,
    /// Stored path -> where its record lies, and the pose it was made for.
    index: HashMap<PathBuf, Indexed>,
    keypoints: usize,
    /// The most keypoints one record holds.
    max_record_keypoints: usize,
    /// Distinct (width, height, intrinsics) of the records.
    cameras: Vec<(u32, u32, Intrinsics)>,
    /// [`FeatureFile::fingerprint`].
    fingerprint: u64,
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
        let version = file_version(&mut reader, path)?;
        let (mut index, mut keypoints, mut max_record_keypoints, mut at) = (HashMap::new(), 0usize, 0usize, 16u64);
        let mut cameras: Vec<(u32, u32, Intrinsics)> = Vec::new();
        let mut checksums = version.to_le_bytes().to_vec();
        while at < size {
            let head = scan_record(&mut reader, size - at, version).map_err(|why| bad(format!("record at byte {at}: {why}")))?;
            if !cameras.contains(&head.camera) {
                cameras.push(head.camera);
            }
            index.insert(head.path, Indexed { offset: at, len: head.len, pose: head.pose });
            keypoints += head.keypoints;
            max_record_keypoints = max_record_keypoints.max(head.keypoints);
            checksums.extend_from_slice(&head.checksum.to_le_bytes());
            at += head.len as u64;
        }
        let fingerprint = hash64(&checksums);
        Ok(FeatureFile { path: path.to_path_buf(), reader, version, index, keypoints, max_record_keypoints, cameras, fingerprint })
    }

    pub fn images(&self) -> usize {
        self.index.len()
    }

    /// The file as opened (a browser's download: the name it was given).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A 64-bit identity of the file's contents, from its records'
    /// checksums in file order (read with the headers, so no payload is
    /// read for it): another file, or this one rebuilt with other features,
    /// has another (up to a 64-bit collision). A record's checksum covers
    /// all of it, so this covers every byte but the file's magic.
    pub fn fingerprint(&self) -> u64 {
        self.fingerprint
    }

    pub fn keypoints(&self) -> usize {
        self.keypoints
    }

    /// Records that hold no pose of their image (made by a pairloc before
    /// format version 2, kept through `map add`'s upgrade): nothing can
    /// check that they are this map's ([`FeatureFile::check_made_for`]).
    pub fn records_without_pose(&self) -> usize {
        self.index.values().filter(|i| i.pose.is_none()).count()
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
        let Some(&Indexed { offset, len, .. }) = self.index.get(image) else { return Ok(None) };
        let mut bytes = vec![0u8; len];
        let io = |e| Error::io(&self.path, e);
        self.reader.seek(SeekFrom::Start(offset)).map_err(io)?;
        self.reader.read_exact(&mut bytes).map_err(|e| Error::io(&self.path, e))?;
        decode_record_of(&bytes, self.version)
            .map(Some)
            .map_err(|why| Error::Invalid(format!("feature file {}: {}: {why}", self.path.display(), image.display())))
    }

    /// That the records of `images` (stored path, the map's pose) were made
    /// for them: a record whose pose is another is another map's image of
    /// the same name (see the module's comment), an error naming the file
    /// and the image. Records of no pose (version 1) pass; images without
    /// a record are not checked. Opening reads the poses without the
    /// records' checksums, so a pose that disagrees is first read whole:
    /// damage in it (a flipped bit, a bad copy) is said as damage, not as
    /// another map's image.
    pub fn check_made_for<'a>(&mut self, images: impl IntoIterator<Item = (&'a Path, &'a Pose)>) -> Result<()> {
        for (image, pose) in images {
            let Some(made_for) = self.index.get(image).and_then(|i| i.pose) else { continue };
            if !made_for.is_stored_copy_of(pose) {
                self.read(image)?;
                return Err(Error::Invalid(format!(
                    "feature file {}: {}: its features were made for an image of that name {}: the feature file belongs to another map. Rebuild it with `pairloc map build`, or remove it and run `pairloc map add` with this map's dataset",
                    self.path.display(),
                    image.display(),
                    made_for.apart_text(pose, "the map's")
                )));
            }
        }
        Ok(())
    }

    /// Every record, in the order the file holds them.
    fn records_in_order(&mut self) -> Result<Vec<FeatureRecord>> {
        let mut paths: Vec<(u64, PathBuf)> = self.index.iter().map(|(p, i)| (i.offset, p.clone())).collect();
        paths.sort();
        paths.into_iter().map(|(_, p)| Ok(self.read(&p)?.expect("an indexed path has a record"))).collect()
    }
}

struct RecordHead {
    path: PathBuf,
    len: usize,
    keypoints: usize,
    camera: (u32, u32, Intrinsics),
    pose: Option<Pose>,
    /// The record's checksum (its last 8 bytes).
    checksum: u64,
}

/// Reads one record's header and its checksum, skipping the payload between.
fn scan_record(reader: &mut dyn Source, left: u64, version: u32) -> std::result::Result<RecordHead, String> {
    let mut word = [0u8; 4];
    reader.read_exact(&mut word).map_err(|_| "truncated")?;
    let path_len = u32::from_le_bytes(word) as usize;
    let record_fixed = record_fixed(version);
    if (path_len + record_fixed) as u64 > left {
        return Err("truncated".into());
    }
    let mut path = vec![0u8; path_len];
    reader.read_exact(&mut path).map_err(|_| "truncated")?;
    let path = String::from_utf8(path).map_err(|_| "path is not UTF-8")?;
    // Size, intrinsics, (pose,) keypoint count: all of the fixed part but
    // the path's length before it and the checksum after the payload.
    let mut fixed = vec![0u8; record_fixed - 4 - 8];
    reader.read_exact(&mut fixed).map_err(|_| "truncated")?;
    let count_at = fixed.len() - 4;
    let n = u32::from_le_bytes(fixed[count_at..].try_into().expect("4 bytes")) as usize;
    if n > MAX_KEYPOINTS {
        return Err(format!("{n} keypoints is more than {MAX_KEYPOINTS}"));
    }
    let len = record_fixed + path_len + n * BYTES_PER_KEYPOINT;
    if len as u64 > left {
        return Err("truncated".into());
    }
    reader.seek(SeekFrom::Current((n * BYTES_PER_KEYPOINT) as i64)).map_err(|e| e.to_string())?;
    let mut checksum = [0u8; 8];
    reader.read_exact(&mut checksum).map_err(|_| "truncated")?;
    let u32_at = |i: usize| u32::from_le_bytes(fixed[i..i + 4].try_into().expect("4 bytes"));
    let f64_at = |i: usize| f64::from_le_bytes(fixed[i..i + 8].try_into().expect("8 bytes"));
    let k = Intrinsics { fx: f64_at(8), fy: f64_at(16), cx: f64_at(24), cy: f64_at(32) };
    let pose = if version >= 2 { pose_of_words(std::array::from_fn(|i| f64_at(40 + 8 * i)))? } else { None };
    Ok(RecordHead { path: PathBuf::from(path), len, keypoints: n, camera: (u32_at(0), u32_at(4), k), pose, checksum: u64::from_le_bytes(checksum) })
}
