//! Feature matching on the GPU (`shaders/match.wgsl`, and
//! `shaders/match_subgroup.wgsl` on adapters with 8-wide subgroups): for every keypoint
//! of one image, its two nearest descriptors in another, every pair of a
//! batch in one submission; then Lowe's ratio test and the mutual check on
//! the host, whose backward pass (a second submission) scores only the rows
//! the forward one picked.
//!
//! Scores are integer dot products of the u8 RootSIFT descriptors (exact in
//! f32, see the shader), so [`nearest_two_cpu`] is a reference the GPU
//! equals exactly. A score `s` is the cosine `s / 255^2` of the dequantised
//! descriptors; distances for the ratio test are `sqrt(2 - 2 cos)` (RootSIFT
//! vectors have unit length).

use crate::error::{Error, Result};
use crate::features::{Features, DESCRIPTOR_LEN};
use crate::gpu::conv::SUBGROUP_WIDTH;
use crate::gpu::{bind_buffers, split_blocks, submit, Dispatch, Gpu};
use std::sync::Arc;
use wgpu::util::DeviceExt;

/// u32 words per descriptor; the kernel holds a row in 8 vec4<u32> registers.
const D4: usize = DESCRIPTOR_LEN / 4;
const _: () = assert!(D4 == 32, "shaders/match.wgsl unrolls a descriptor as 8 x vec4<u32>");
/// Rows of A per workgroup (one invocation each).
const WORKGROUP: usize = 64;
/// B rows staged in workgroup memory at a time: 64 x 128 bytes = 8 KiB,
/// a quarter of the 32 KiB a workgroup may hold on every adapter wgpu targets.
const TILE_ROWS: usize = 64;
/// A rows each lane of the subgroup kernel holds (`lo` and `hi` in
/// shaders/match_subgroup.wgsl, written out there by name).
const SUBGROUP_ROWS_PER_LANE: usize = 2;
/// Largest score: 128 products of bytes.
const FULL_SCORE: f32 = 255.0 * 255.0;

/// The WGSL as the matcher compiles it: the shared constants, then the
/// tiled kernel; with `subgroups`, the subgroup kernel after it.
pub fn shader_source(subgroups: bool) -> String {
    let constants = [("D4", D4 as u32), ("TILE_ROWS", TILE_ROWS as u32), ("WORKGROUP", WORKGROUP as u32), ("SUBGROUP_WIDTH", SUBGROUP_WIDTH)];
    let tiled = include_str!("../../shaders/match.wgsl");
    if subgroups {
        crate::gpu::wgsl::assemble(&constants, &[tiled, include_str!("../../shaders/match_subgroup.wgsl")])
    } else {
        crate::gpu::wgsl::assemble(&constants, &[tiled])
    }
}

/// Which kernel scores the pairs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MatchKernel {
    /// WORKGROUP rows of A per workgroup, B staged in workgroup memory (any adapter).
    Tiled,
    /// 2 x SUBGROUP_WIDTH rows of A per subgroup (two per lane), each B row
    /// gathered by one lane and broadcast (adapters with 8-wide subgroups:
    /// llvmpipe).
    Subgroup,
}

impl MatchKernel {
    /// Rows of A one task (one workgroup) serves.
    fn rows_per_task(self) -> usize {
        match self {
            MatchKernel::Tiled => WORKGROUP,
            MatchKernel::Subgroup => SUBGROUP_ROWS_PER_LANE * SUBGROUP_WIDTH as usize,
        }
    }
}

/// The two best scores of one descriptor against a set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NearestTwo {
    /// Row of the best score in the other set; `u32::MAX` when it is empty.
    pub index: u32,
    /// Integer dot products of the bytes (see the module docs).
    pub best: f32,
    /// -1 when the other set has a single row.
    pub second: f32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Task {
    a_first: u32,
    a_rows: u32,
    b_first: u32,
    b_rows: u32,
    out_first: u32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    tasks: u32,
    _pad: [u32; 3],
}

/// Matching rules.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MatchOptions {
    /// Lowe's ratio: keep a match when its distance is under `ratio` times
    /// the second best's. 0.8, Lowe's (IJCV 2004) value.
    pub ratio: f32,
    /// Keep only matches that are each other's best in both directions.
    pub mutual: bool,
}

impl Default for MatchOptions {
    fn default() -> Self {
        MatchOptions { ratio: 0.8, mutual: true }
    }
}

/// Matches of one pair: `(keypoint in a, keypoint in b)`.
pub type Matches = Vec<(u32, u32)>;

/// Two nearest neighbours of every row of `a` in `b`, on the CPU (the
/// reference of the GPU kernel: same scores, ties to the lower index).
pub fn nearest_two_cpu(a: &Features, b: &Features) -> Vec<NearestTwo> {
    (0..a.len())
        .map(|i| {
            let (mut best, mut second, mut index) = (-1.0f32, -1.0f32, u32::MAX);
            for j in 0..b.len() {
                let s = a.descriptor(i).iter().zip(b.descriptor(j)).map(|(&x, &y)| x as u32 * y as u32).sum::<u32>() as f32;
                if s > best {
                    second = best;
                    best = s;
                    index = j as u32;
                } else if s > second {
                    second = s;
                }
            }
            NearestTwo { index, best, second }
        })
        .collect()
}

/// Does the best score pass the ratio test against the second?
fn passes_ratio(n: &NearestTwo, ratio: f32) -> bool {
    if n.index == u32::MAX {
        return false;
    }
    if n.second < 0.0 {
        return true;
    }
    let distance_sq = |s: f32| (2.0 - 2.0 * s / FULL_SCORE).max(0.0);
    distance_sq(n.best) < ratio * ratio * distance_sq(n.second)
}

/// Matches of `a` to `b` from both directions' nearest neighbours.
pub fn select_matches(forward: &[NearestTwo], backward: &[NearestTwo], options: &MatchOptions) -> Matches {
    forward
        .iter()
        .enumerate()
        .filter(|(_, n)| passes_ratio(n, options.ratio))
        .filter(|(i, n)| !options.mutual || backward.get(n.index as usize).is_some_and(|b| b.index == *i as u32))
        .map(|(i, n)| (i as u32, n.index))
        .collect()
}

/// The GPU matcher: its pipelines, built once.
pub struct Matcher {
    gpu: Arc<Gpu>,
    tiled: wgpu::ComputePipeline,
    /// Where the adapter has 8-wide subgroups.
    subgroup: Option<wgpu::ComputePipeline>,
    use_subgroup: bool,
}

impl Matcher {
    /// The subgroup kernel where the adapter runs it (measured faster on
    /// llvmpipe, see docs/performance.md), else the tiled one.
    pub fn new(gpu: Arc<Gpu>) -> Self {
        let subgroups = gpu.has_subgroups_of_width(SUBGROUP_WIDTH);
        let module = gpu.shader("match", &shader_source(subgroups));
        let tiled = gpu.pipeline(&module, "nearest_two");
        let subgroup = subgroups.then(|| gpu.pipeline(&module, "nearest_two_subgroup"));
        Matcher { gpu, tiled, subgroup, use_subgroup: true }
    }

    /// Whether the subgroup kernel runs where the adapter has it (default
    /// true; false runs the tiled one, for comparisons and tests).
    pub fn use_subgroup_kernel(&mut self, on: bool) {
        self.use_subgroup = on;
    }

    /// The kernel that scores the pairs now.
    pub fn kernel(&self) -> MatchKernel {
        self.active().0
    }

    /// That kernel and its pipeline: the subgroup one where the adapter has
    /// it and it is on.
    fn active(&self) -> (MatchKernel, &wgpu::ComputePipeline) {
        match (&self.subgroup, self.use_subgroup) {
            (Some(p), true) => (MatchKernel::Subgroup, p),
            _ => (MatchKernel::Tiled, &self.tiled),
        }
    }

    /// Matches of every pair `(a, b)` of indices into `sets`, in one submission.
    pub fn match_pairs(&self, sets: &[&Features], pairs: &[(usize, usize)], options: &MatchOptions) -> Result<Vec<Matches>> {
        crate::gpu::block_on(self.match_pairs_async(sets, pairs, options))
    }

    /// [`Matcher::match_pairs`], awaiting the device (a browser's readback).
    ///
    /// Two submissions: every row of `a` against `b`, then, for the mutual
    /// check, only the rows of `b` that some row of `a` picked and kept
    /// through the ratio test, against `a`. The check reads the backward
    /// best of no other row, so the matches equal those of both full
    /// directions; the second pass scores a fraction of `b` (the rows a
    /// wrong candidate image leaves are few) instead of all of it.
    pub async fn match_pairs_async(&self, sets: &[&Features], pairs: &[(usize, usize)], options: &MatchOptions) -> Result<Vec<Matches>> {
        let forward = self.nearest_two_async(sets, pairs).await?;
        if !options.mutual {
            return Ok(forward.iter().map(|f| select_matches(f, &[], options)).collect());
        }
        let picked: Vec<Vec<u32>> = forward.iter().map(|f| picked_rows(f, options.ratio)).collect();
        let subsets: Vec<Features> = pairs.iter().zip(&picked).map(|(&(_, b), rows)| rows_of(sets[b], rows)).collect();
        let mut back_sets: Vec<&Features> = subsets.iter().collect();
        back_sets.extend(sets);
        let back_pairs: Vec<(usize, usize)> = pairs.iter().enumerate().map(|(p, &(a, _))| (p, subsets.len() + a)).collect();
        let backward = self.nearest_two_async(&back_sets, &back_pairs).await?;
        Ok(pairs
            .iter()
            .zip(forward.iter().zip(&picked).zip(&backward))
            .map(|(&(_, b), ((f, rows), back))| {
                // The backward bests at their rows of b; rows never picked stay empty.
                let mut full = vec![empty_nearest(); sets[b].len()];
                for (&row, n) in rows.iter().zip(back) {
                    full[row as usize] = *n;
                }
                select_matches(f, &full, options)
            })
            .collect())
    }

    /// Two nearest neighbours for each directed pair `(a, b)`: every row of
    /// `sets[a]` against `sets[b]`.
    pub fn nearest_two(&self, sets: &[&Features], pairs: &[(usize, usize)]) -> Result<Vec<Vec<NearestTwo>>> {
        crate::gpu::block_on(self.nearest_two_async(sets, pairs))
    }

    /// [`Matcher::nearest_two`], awaiting the device.
    pub async fn nearest_two_async(&self, sets: &[&Features], pairs: &[(usize, usize)]) -> Result<Vec<Vec<NearestTwo>>> {
        if let Some(&(a, b)) = pairs.iter().find(|&&(a, b)| a >= sets.len() || b >= sets.len()) {
            return Err(Error::Invalid(format!("pair ({a}, {b}) names a set beyond the {} given", sets.len())));
        }
        let mut first_row = Vec::with_capacity(sets.len());
        let mut words: Vec<u32> = Vec::new();
        for s in sets {
            first_row.push((words.len() / D4) as u32);
            words.extend(s.descriptors.chunks_exact(4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])));
        }
        let (tasks, outputs) = plan_tasks(sets, pairs, &first_row, self.kernel().rows_per_task());
        if tasks.is_empty() {
            return Ok(pairs.iter().map(|&(a, _)| vec![empty_nearest(); sets[a].len()]).collect());
        }
        let nearest = self.run(&words, &tasks, outputs).await?;
        let mut offset = 0usize;
        Ok(pairs
            .iter()
            .map(|&(a, b)| {
                let n = sets[a].len();
                if sets[b].is_empty() {
                    return vec![empty_nearest(); n];
                }
                let rows = nearest[offset..offset + n].to_vec();
                offset += n;
                rows
            })
            .collect())
    }

    async fn run(&self, words: &[u32], tasks: &[Task], outputs: usize) -> Result<Vec<NearestTwo>> {
        let gpu = &self.gpu;
        let descriptor_bytes = bytemuck::cast_slice::<u32, f32>(words);
        let descriptors = gpu.storage_init("match descriptors", descriptor_bytes)?;
        let task_buffer = gpu.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("match tasks"),
            contents: bytemuck::cast_slice(tasks),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let out_bytes = (outputs * 16) as u64;
        let out = gpu.storage("match nearest", out_bytes)?;
        let params = gpu.uniform("match params", &Params { tasks: tasks.len() as u32, _pad: [0; 3] });
        let (y, z) = split_blocks(tasks.len() as u32);
        let (_, pipeline) = self.active();
        let dispatch = Dispatch {
            bind_group: bind_buffers(gpu, pipeline, &[&descriptors, &task_buffer, &out, &params]),
            pipeline: pipeline.clone(),
            workgroups: [1, y, z],
        };
        let staging = gpu.readback_buffer(out_bytes);
        submit(gpu, &[dispatch], |encoder| encoder.copy_buffer_to_buffer(&out, 0, &staging, 0, out_bytes.next_multiple_of(16).min(out.size())));
        let raw = gpu.read_f32_async(&staging, outputs * 4).await?;
        Ok(raw
            .chunks_exact(4)
            .map(|r| NearestTwo { index: r[0].to_bits(), best: r[1], second: r[2] })
            .collect())
    }
}

/// The rows of the other set that rows passing the ratio test picked,
/// ascending, each once.
fn picked_rows(forward: &[NearestTwo], ratio: f32) -> Vec<u32> {
    let mut rows: Vec<u32> = forward.iter().filter(|n| passes_ratio(n, ratio)).map(|n| n.index).collect();
    rows.sort_unstable();
    rows.dedup();
    rows
}

/// The given rows of a set (their descriptors; keypoints are not read by matching).
fn rows_of(set: &Features, rows: &[u32]) -> Features {
    let mut descriptors = Vec::with_capacity(rows.len() * DESCRIPTOR_LEN);
    for &r in rows {
        descriptors.extend_from_slice(set.descriptor(r as usize));
    }
    Features { width: set.width, height: set.height, keypoints: rows.iter().map(|&r| set.keypoints[r as usize]).collect(), descriptors }
}

fn empty_nearest() -> NearestTwo {
    NearestTwo { index: u32::MAX, best: -1.0, second: -1.0 }
}

/// One task per `rows_per_task` rows of A, for every directed pair with
/// both sets non-empty; results laid out pair after pair.
fn plan_tasks(sets: &[&Features], pairs: &[(usize, usize)], first_row: &[u32], rows_per_task: usize) -> (Vec<Task>, usize) {
    let mut tasks = Vec::new();
    let mut out_first = 0usize;
    for &(a, b) in pairs {
        let (rows_a, rows_b) = (sets[a].len(), sets[b].len());
        if rows_b == 0 {
            continue;
        }
        for start in (0..rows_a).step_by(rows_per_task) {
            tasks.push(Task {
                a_first: first_row[a] + start as u32,
                a_rows: (rows_a - start).min(rows_per_task) as u32,
                b_first: first_row[b],
                b_rows: rows_b as u32,
                out_first: (out_first + start) as u32,
                _pad: [0; 3],
            });
        }
        out_first += rows_a;
    }
    (tasks, out_first)
}
