//! The map file: everything `localize` needs of a mapped place in one file.
//!
//! Layout (little-endian):
//! - magic `PAIRLOC-MAP\0` (12 bytes), format version (u32);
//! - header length (u64) and a JSON header: descriptor length, image count,
//!   the weights' fingerprint, the preprocessing sizes, the scene names;
//! - per image: path length (u32) and UTF-8 path (relative to the map's
//!   dataset root), scene index (u32), pose as `qw qx qy qz x y z` (7 f64,
//!   camera-to-world), descriptor (f32 x length);
//! - a 64-bit checksum of everything before it.
//!
//! Writes go to a temporary file beside the target, then are renamed, so a
//! crash never leaves a half-written map.

use crate::error::{Error, Result};
use super::atomic::write_atomically;
use crate::hash::hash64;
use crate::geometry::{quat_from_wxyz, quat_to_wxyz, Pose, Vec3};
use crate::nn::preprocess::Preprocess;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 12] = b"PAIRLOC-MAP\0";
pub const FORMAT_VERSION: u32 = 1;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Header {
    descriptor_len: usize,
    images: usize,
    weights_fingerprint: String,
    resize: usize,
    crop: usize,
    scenes: Vec<String>,
}

/// One mapped image.
#[derive(Clone, Debug, PartialEq)]
pub struct MapEntry {
    pub path: PathBuf,
    pub scene: String,
    pub pose: Pose,
    pub descriptor: Vec<f32>,
}

/// A map: posed images with their descriptors, made by one set of weights.
#[derive(Clone, Debug, PartialEq)]
pub struct Map {
    pub descriptor_len: usize,
    pub weights_fingerprint: String,
    pub preprocess: Preprocess,
    pub entries: Vec<MapEntry>,
}

impl Map {
    pub fn new(descriptor_len: usize, weights_fingerprint: &str, preprocess: Preprocess) -> Self {
        Map { descriptor_len, weights_fingerprint: weights_fingerprint.to_string(), preprocess, entries: Vec::new() }
    }

    /// Scene names in order of first appearance.
    pub fn scenes(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for e in &self.entries {
            if !out.contains(&e.scene) {
                out.push(e.scene.clone());
            }
        }
        out
    }

    /// Descriptors, row by row.
    pub fn descriptors(&self) -> Vec<f32> {
        self.entries.iter().flat_map(|e| e.descriptor.iter().copied()).collect()
    }

    /// A clear error unless the map was made by weights with this fingerprint.
    pub fn check_weights(&self, fingerprint: &str, path: &Path) -> Result<()> {
        if self.weights_fingerprint != fingerprint {
            return Err(Error::Invalid(format!(
                "{}: the map was made with other weights (fingerprint {}, these weights {fingerprint}); rebuild it with `pairloc map build`",
                path.display(),
                self.weights_fingerprint
            )));
        }
        Ok(())
    }

    pub fn encode(&self) -> Result<Vec<u8>> {
        let scenes = self.scenes();
        let header = Header {
            descriptor_len: self.descriptor_len,
            images: self.entries.len(),
            weights_fingerprint: self.weights_fingerprint.clone(),
            resize: self.preprocess.resize,
            crop: self.preprocess.crop,
            scenes: scenes.clone(),
        };
        let json = serde_json::to_vec(&header).map_err(|e| Error::Invalid(e.to_string()))?;
        let mut out = Vec::new();
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(json.len() as u64).to_le_bytes());
        out.extend_from_slice(&json);
        for e in &self.entries {
            if e.descriptor.len() != self.descriptor_len {
                return Err(Error::Invalid(format!("{}: descriptor of {} values, the map's are {}", e.path.display(), e.descriptor.len(), self.descriptor_len)));
            }
            let path = e.path.to_string_lossy();
            out.extend_from_slice(&(path.len() as u32).to_le_bytes());
            out.extend_from_slice(path.as_bytes());
            let scene = scenes.iter().position(|s| *s == e.scene).expect("scene listed") as u32;
            out.extend_from_slice(&scene.to_le_bytes());
            let q = quat_to_wxyz(&e.pose.rotation);
            for v in q.iter().chain(e.pose.center.iter()) {
                out.extend_from_slice(&v.to_le_bytes());
            }
            for v in &e.descriptor {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        let sum = hash64(&out);
        out.extend_from_slice(&sum.to_le_bytes());
        Ok(out)
    }

    pub fn decode(bytes: &[u8]) -> std::result::Result<Self, String> {
        if bytes.len() < MAGIC.len() + 4 + 8 + 8 || &bytes[..MAGIC.len()] != MAGIC {
            return Err("not a pairloc map file".into());
        }
        let (body, sum) = bytes.split_at(bytes.len() - 8);
        let version = u32::from_le_bytes(bytes[12..16].try_into().expect("4 bytes"));
        if version > FORMAT_VERSION {
            return Err(format!("map format version {version} is newer than this pairloc reads ({FORMAT_VERSION}); upgrade pairloc"));
        }
        if hash64(body) != u64::from_le_bytes(sum.try_into().expect("8 bytes")) {
            return Err("the file is damaged (checksum mismatch): rebuild it".into());
        }
        let mut r = Reader { bytes: body, at: 16 };
        let header_len = r.u64()? as usize;
        let header: Header = serde_json::from_slice(r.take(header_len)?).map_err(|e| format!("bad header: {e}"))?;
        let mut entries = Vec::with_capacity(header.images.min(body.len()));
        for i in 0..header.images {
            let path_len = r.u32()? as usize;
            let path = std::str::from_utf8(r.take(path_len)?).map_err(|_| format!("image {i}: path is not UTF-8"))?.to_string();
            let scene = header.scenes.get(r.u32()? as usize).ok_or(format!("image {i}: scene index out of range"))?.clone();
            let mut pose = [0.0f64; 7];
            for v in &mut pose {
                *v = f64::from_le_bytes(r.take(8)?.try_into().expect("8 bytes"));
            }
            let rotation = quat_from_wxyz([pose[0], pose[1], pose[2], pose[3]]).ok_or(format!("image {i}: bad rotation"))?;
            if !pose[4..].iter().all(|v| v.is_finite()) {
                return Err(format!("image {i} ({path}): non-finite position {:?}", &pose[4..]));
            }
            let bytes = header.descriptor_len.checked_mul(4).ok_or("descriptor length out of range")?;
            let descriptor: Vec<f32> = r
                .take(bytes)?
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
                .collect();
            if let Some(j) = descriptor.iter().position(|v| !v.is_finite()) {
                return Err(format!("image {i} ({path}): descriptor value {j} is not finite"));
            }
            entries.push(MapEntry {
                path: PathBuf::from(path),
                scene,
                pose: Pose::new(rotation, Vec3::new(pose[4], pose[5], pose[6])),
                descriptor,
            });
        }
        if r.at != body.len() {
            return Err(format!("{} unexpected bytes after the last image", body.len() - r.at));
        }
        Ok(Map {
            descriptor_len: header.descriptor_len,
            weights_fingerprint: header.weights_fingerprint,
            preprocess: Preprocess { resize: header.resize, crop: header.crop },
            entries,
        })
    }

    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::decode(&bytes).map_err(|reason| Error::Invalid(format!("map {}: {reason}", path.display())))
    }

    /// The checksum a map file ends with (of everything before it): a
    /// 64-bit identity of its contents. Reads the last 8 bytes only; that
    /// they match the contents is checked when the map is read.
    pub fn stored_checksum(path: &Path) -> Result<u64> {
        use std::io::{Read, Seek, SeekFrom};
        let err = |e| Error::io(path, e);
        let mut file = std::fs::File::open(path).map_err(err)?;
        file.seek(SeekFrom::End(-8)).map_err(|_| Error::Invalid(format!("map {}: not a pairloc map file", path.display())))?;
        let mut sum = [0u8; 8];
        file.read_exact(&mut sum).map_err(err)?;
        Ok(u64::from_le_bytes(sum))
    }

    /// Writes atomically ([`write_atomically`]).
    pub fn write(&self, path: &Path) -> Result<()> {
        let bytes = self.encode()?;
        write_atomically(path, |out| out.write_all(&bytes))
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> std::result::Result<&'a [u8], String> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or("the file is truncated")?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }
    fn u32(&mut self) -> std::result::Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    fn u64(&mut self) -> std::result::Result<u64, String> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
}
