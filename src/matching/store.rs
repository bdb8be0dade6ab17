//! Map images' descriptors kept on the device between matching calls.
//!
//! A camera's frames retrieve mostly the same map images, and a small
//! map's images all fit: with its candidates kept, a round uploads only
//! its queries' rows and the map images it meets for the first time.
//!
//! ```text
//! one storage buffer, and for the subgroup kernel a texture of the same rows:
//!   [ slot 0 | slot 1 | ... | slot S-1 | the call's fresh sets ]
//!     slot_rows rows each, one map image    uploaded every call
//!     in each, least recently used out      (queries, overflow)
//! ```
//!
//! The kernels are the ones of [`Matcher::match_pairs`], on the same rows
//! at other offsets: the matches are the same (tests/matching.rs).

use super::{plan_tasks, Batch, MatchKernel, MatchOptions, Matcher, Matches, TEXTURE_ROW_DESCRIPTORS};
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::features::{Features, DESCRIPTOR_LEN};
use std::collections::HashMap;
use std::hash::Hash;
use std::sync::Arc;

/// The kept sets take at most 1 / this of the adapter's storage binding:
/// the rest is the calls' fresh rows.
const KEPT_SHARE_OF_BINDING: u64 = 2;
/// And at most this many bytes (each copy), whatever the binding: 2 048
/// images of 1 024 keypoints. A frame's candidates are a few dozen and a
/// camera's frames retrieve mostly the same ones, so more would hold
/// device memory that a stream seldom reads (on a GPU whose bindings
/// reach gigabytes).
const KEPT_BYTES_MAX: u64 = 256 << 20;

/// Where one of a call's keys lies after [`KeptSets::admit`].
pub enum Placed<T> {
    /// In this slot of the store.
    Kept(usize),
    /// Loaded for this call only: every slot holds a set of this call, or
    /// the set is larger than a slot. Pass it as a [`CallSet::Fresh`].
    Loaded(T),
    /// The loader has no such set.
    Missing,
}

/// One set of a [`Matcher::match_kept_async`] call.
#[derive(Clone, Copy)]
pub enum CallSet<'a> {
    /// In this slot of the store ([`Placed::Kept`]).
    Kept(usize),
    /// Uploaded for this call (a query, or a [`Placed::Loaded`] set).
    Fresh(&'a Features),
}

struct Slot<K, T> {
    key: K,
    payload: T,
    last_used: u64,
}

/// Sets (a map image's features and whatever the caller keeps with them,
/// `T`) under keys `K`, their descriptors on the matcher's device.
pub struct KeptSets<K, T> {
    /// The device of the matcher that made the store, the only one that may use it.
    gpu: Arc<Gpu>,
    slot_rows: usize,
    slots: Vec<Option<Slot<K, T>>>,
    where_is: HashMap<K, usize>,
    /// Admissions so far: a slot used by the current one is not evicted.
    clock: u64,
    /// Rows after the slots that the buffers hold now; grown as calls need.
    tail_rows: usize,
    descriptors: wgpu::Buffer,
    /// Where the adapter runs the subgroup kernel (kept whichever kernel
    /// is on, so that the matcher may switch).
    texels: Option<wgpu::Texture>,
}

impl<K: Eq + Hash + Clone, T: AsRef<Features>> KeptSets<K, T> {
    /// Rows of one slot.
    pub fn slot_rows(&self) -> usize {
        self.slot_rows
    }

    /// Slots in the store.
    pub fn slots(&self) -> usize {
        self.slots.len()
    }

    /// Descriptor rows the device buffers hold now: the slots' and the
    /// room after them that the largest call so far needed.
    pub fn rows(&self) -> usize {
        self.tail_start() + self.tail_rows
    }

    /// What slot `slot` holds (a [`Placed::Kept`] slot of the last
    /// admission); `None` for an empty slot or one past the store's.
    pub fn payload(&self, slot: usize) -> Option<&T> {
        self.slots.get(slot)?.as_ref().map(|s| &s.payload)
    }

    /// An error unless `matcher` made the store (its buffers are that
    /// device's).
    fn check_matcher(&self, matcher: &Matcher) -> Result<()> {
        if Arc::ptr_eq(&self.gpu, &matcher.gpu) {
            Ok(())
        } else {
            Err(Error::Invalid("a store of kept sets used with a matcher of another device than the one that made it".into()))
        }
    }

    /// Each of a call's sets, an error naming a kept slot that holds no set.
    fn features_of<'a>(&'a self, sets: &[CallSet<'a>]) -> Result<Vec<&'a Features>> {
        sets.iter()
            .map(|s| match *s {
                CallSet::Kept(slot) => self.payload(slot).map(AsRef::as_ref).ok_or_else(|| Error::Invalid(format!("a call names kept slot {slot}, which holds no set ({} slots)", self.slots.len()))),
                CallSet::Fresh(f) => Ok(f),
            })
            .collect()
    }

    /// Places every key of a call: a kept one where it is; another one,
    /// `load`ed, into a free slot or the least recently used one that this
    /// call's other keys do not hold, its descriptors uploaded there.
    pub fn admit(&mut self, matcher: &Matcher, keys: &[K], mut load: impl FnMut(&K) -> Result<Option<T>>) -> Result<Vec<Placed<T>>> {
        self.check_matcher(matcher)?;
        self.clock += 1;
        let mut placed = Vec::with_capacity(keys.len());
        for key in keys {
            if let Some(&slot) = self.where_is.get(key) {
                self.slots[slot].as_mut().expect("indexed slots are full").last_used = self.clock;
                placed.push(Placed::Kept(slot));
                continue;
            }
            let Some(payload) = load(key)? else {
                placed.push(Placed::Missing);
                continue;
            };
            let rows = payload.as_ref().len();
            match self.free_slot().filter(|_| rows <= self.slot_rows) {
                Some(slot) => {
                    self.upload(matcher, slot, payload.as_ref());
                    if let Some(old) = self.slots[slot].take() {
                        self.where_is.remove(&old.key);
                    }
                    self.where_is.insert(key.clone(), slot);
                    self.slots[slot] = Some(Slot { key: key.clone(), payload, last_used: self.clock });
                    placed.push(Placed::Kept(slot));
                }
                None => placed.push(Placed::Loaded(payload)),
            }
        }
        Ok(placed)
    }

    /// An empty slot, else the least recently used one not used by the
    /// current admission.
    fn free_slot(&self) -> Option<usize> {
        if let Some(empty) = self.slots.iter().position(Option::is_none) {
            return Some(empty);
        }
        self.slots
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.as_ref().map(|s| (i, s.last_used)))
            .filter(|&(_, used)| used < self.clock)
            .min_by_key(|&(_, used)| used)
            .map(|(i, _)| i)
    }

    /// A set's descriptors into its slot.
    fn upload(&self, matcher: &Matcher, slot: usize, features: &Features) {
        self.write_rows(matcher, slot * self.slot_rows, &features.descriptors);
    }

    /// Descriptors (DESCRIPTOR_LEN bytes each) into both copies from row `first_row` on.
    fn write_rows(&self, matcher: &Matcher, first_row: usize, bytes: &[u8]) {
        matcher.gpu.queue.write_buffer(&self.descriptors, (first_row * DESCRIPTOR_LEN) as u64, bytes);
        if let Some(texels) = &self.texels {
            matcher.write_set_texels(texels, first_row, bytes);
        }
    }

    /// Where a call's sets start (kept ones in their slots, fresh ones in
    /// order after the slots) and the fresh ones' descriptors, as uploaded.
    fn layout(&self, sets: &[CallSet]) -> (Vec<u32>, Vec<u8>) {
        let mut first_row = Vec::with_capacity(sets.len());
        let mut fresh: Vec<u8> = Vec::new();
        for s in sets {
            first_row.push(match *s {
                CallSet::Kept(slot) => (slot * self.slot_rows) as u32,
                CallSet::Fresh(f) => {
                    let row = self.tail_start() + fresh.len() / DESCRIPTOR_LEN;
                    fresh.extend_from_slice(&f.descriptors);
                    row as u32
                }
            });
        }
        (first_row, fresh)
    }

    /// Rows of the slots, where the tail starts.
    fn tail_start(&self) -> usize {
        self.slots.len() * self.slot_rows
    }

    /// Room for `rows` after the slots (the kept rows copied into larger
    /// buffers on the device where there was not); false where that is
    /// more than the adapter binds at once.
    fn reserve_tail(&mut self, matcher: &Matcher, rows: usize) -> Result<bool> {
        if rows <= self.tail_rows {
            return Ok(true);
        }
        let tail_rows = rows.max(2 * self.tail_rows);
        let total = self.tail_start() + tail_rows;
        let texture_rows = total.div_ceil(TEXTURE_ROW_DESCRIPTORS);
        if (total * DESCRIPTOR_LEN) as u64 > matcher.submission_bytes() || texture_rows > matcher.gpu.limits.max_texture_dimension_2d as usize {
            return Ok(false);
        }
        let (descriptors, texels) = buffers(matcher, total)?;
        let gpu = &matcher.gpu;
        let mut encoder = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("kept sets grow") });
        let kept_bytes = (self.tail_start() * DESCRIPTOR_LEN) as u64;
        if kept_bytes > 0 {
            encoder.copy_buffer_to_buffer(&self.descriptors, 0, &descriptors, 0, kept_bytes);
            if let (Some(old), Some(new)) = (&self.texels, &texels) {
                // The texture rows the slots reach (the last one's tail is the old tail's: rewritten before it is read).
                let size = wgpu::Extent3d { width: old.width(), height: self.tail_start().div_ceil(TEXTURE_ROW_DESCRIPTORS) as u32, depth_or_array_layers: 1 };
                encoder.copy_texture_to_texture(old.as_image_copy(), new.as_image_copy(), size);
            }
        }
        gpu.queue.submit([encoder.finish()]);
        (self.descriptors, self.texels, self.tail_rows) = (descriptors, texels, tail_rows);
        Ok(true)
    }
}

/// The store's buffer and (where the subgroup kernel may run) texture for `rows` descriptors.
fn buffers(matcher: &Matcher, rows: usize) -> Result<(wgpu::Buffer, Option<wgpu::Texture>)> {
    let descriptors = matcher.gpu.storage("match kept sets", (rows * DESCRIPTOR_LEN) as u64)?;
    let texels = matcher.subgroup.is_some().then(|| matcher.set_texels_texture(rows)).transpose()?;
    Ok((descriptors, texels))
}

impl Matcher {
    /// A store of up to `slots` sets of up to `rows` keypoints each (fewer
    /// slots where they would take more than half the adapter's binding
    /// or [`KEPT_BYTES_MAX`]; `None` where not one fits, or `slots` or
    /// `rows` is 0).
    pub fn kept_sets<K: Eq + Hash + Clone, T: AsRef<Features>>(&self, slots: usize, rows: usize) -> Result<Option<KeptSets<K, T>>> {
        let slot_rows = rows;
        let slot_bytes = (slot_rows * DESCRIPTOR_LEN) as u64;
        let texture_slots = self.gpu.limits.max_texture_dimension_2d as usize / 2 * TEXTURE_ROW_DESCRIPTORS / slot_rows.max(1);
        let fitting = ((self.submission_bytes() / KEPT_SHARE_OF_BINDING).min(KEPT_BYTES_MAX) / slot_bytes.max(1)) as usize;
        let slots = slots.min(fitting).min(texture_slots);
        if slots == 0 || rows == 0 {
            return Ok(None);
        }
        let (descriptors, texels) = buffers(self, slots * slot_rows)?;
        Ok(Some(KeptSets { gpu: self.gpu.clone(), slot_rows, slots: (0..slots).map(|_| None).collect(), where_is: HashMap::new(), clock: 0, tail_rows: 0, descriptors, texels }))
    }

    /// [`Matcher::match_pairs_async`] over `sets`, kept ones read where
    /// they lie and fresh ones uploaded after the slots: one submission,
    /// the same matches. Where the fresh rows do not fit beside the kept
    /// ones in one binding, or the reverse keys in one, every set is
    /// uploaded as `match_pairs_async` does.
    pub async fn match_kept_async<K: Eq + Hash + Clone, T: AsRef<Features>>(
        &self,
        store: &mut KeptSets<K, T>,
        sets: &[CallSet<'_>],
        pairs: &[(usize, usize)],
        options: &MatchOptions,
    ) -> Result<Vec<Matches>> {
        store.check_matcher(self)?;
        super::check_pairs(sets.len(), pairs)?;
        // The call's tasks on its layout; the tail holds its fresh rows.
        let (fresh, (tasks, outputs)) = {
            let features = store.features_of(sets)?;
            let (first_row, fresh) = store.layout(sets);
            (fresh, plan_tasks(&features, pairs, &first_row, self.rows_per_task()))
        };
        let fresh_rows = fresh.len() / DESCRIPTOR_LEN;
        let fits = self.reverse_keys_fit(&tasks, options) && store.reserve_tail(self, fresh_rows)?;
        let store = &*store;
        let features = store.features_of(sets)?;
        if !fits {
            return self.match_pairs_within(&features, pairs, options, u64::MAX).await;
        }
        if !fresh.is_empty() {
            store.write_rows(self, store.tail_start(), &fresh);
        }
        let batch = Batch {
            descriptors: store.descriptors.clone(),
            set_texels: (self.kernel() == MatchKernel::Subgroup).then(|| store.texels.as_ref().map(|t| t.create_view(&Default::default()))).flatten(),
            tasks,
            outputs,
        };
        self.matches_of(&batch, &features, pairs, options).await
    }
}
