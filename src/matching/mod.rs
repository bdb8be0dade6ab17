//! Feature matching on the GPU (`shaders/match.wgsl`, and
//! `shaders/match_subgroup.wgsl` on adapters with 8-wide subgroups): for every keypoint
//! of one image, its two nearest descriptors in another; then Lowe's ratio
//! test and the mutual check (`shaders/match_mutual.wgsl`) against each B
//! row's best A row, which both kernels form in their forward pass
//! (reverse keys). Every pair of a batch in
//! one submission, one word per keypoint read back; where the batch's
//! descriptors or reverse keys pass one storage binding (128 MiB on
//! lavapipe and WebGPU's default: about 500 pairs of 1024-keypoint
//! images, 50 queries' rounds), a submission per run of pairs that fits.
//!
//! Scores are integer dot products of the u8 RootSIFT descriptors (exact in
//! f32, see the shader), so [`nearest_two_cpu`] is a reference the GPU
//! equals exactly. A score `s` is the cosine `s / 255^2` of the dequantised
//! descriptors; distances for the ratio test are `sqrt(2 - 2 cos)` (RootSIFT
//! vectors have unit length).

use crate::error::{Error, Result};
use crate::features::{Features, DESCRIPTOR_LEN};
use crate::gpu::conv::SUBGROUP_WIDTH;
use crate::gpu::{bind_numbered, bind_resources, split_blocks, submit, Dispatch, Gpu};
use std::sync::Arc;

pub mod store;

/// u32 words per descriptor; the kernel holds a row in 8 vec4<u32> registers.
const D4: usize = DESCRIPTOR_LEN / 4;
const _: () = assert!(D4 == 32, "shaders/match.wgsl unrolls a descriptor as 8 x vec4<u32>");
/// Rows of A per workgroup (one invocation each).
const WORKGROUP: usize = 64;
/// B rows staged in workgroup memory at a time: 32 x 128 bytes = 4 KiB,
/// and their reverse keys, 32 x KEY_STRIDE words, with the reduction's
/// WORKGROUP partial keys 8.4 KiB: together within the 16 KiB a
/// workgroup may hold on every WebGPU adapter.
const TILE_ROWS: usize = 32;
/// Words between the tiled kernel's keys of two B rows in workgroup
/// memory: one per lane and one more, so that the lanes that reduce
/// different B rows read different banks (shaders/match.wgsl).
const KEY_STRIDE: usize = WORKGROUP + 1;
const _: () = assert!(WORKGROUP.is_multiple_of(TILE_ROWS), "the tiled kernel's lanes reduce a tile's keys in whole parts of a B row each");
const _: () = assert!((TILE_ROWS * DESCRIPTOR_LEN + (TILE_ROWS * KEY_STRIDE + WORKGROUP) * 4) <= 16 * 1024, "the tiled kernel's workgroup memory within WebGPU's default limit");
/// Invocations per workgroup of the per-row kernels (ratio test and mutual
/// check: a few dozen instructions each): llvmpipe pays per workgroup, so
/// many rows to one.
const ROW_GROUP: usize = 256;
/// The subgroup kernel's register tile: `lane_rows` A rows each lane
/// holds (`a{r}_{j}` in shaders/match_subgroup.wgsl, unrolled there by
/// name), so that each B row a lane gathers (a scalar loop over the lanes
/// on llvmpipe) is scored against that many rows of every lane; and
/// `pass_rows` B rows of the block scored per pass, `lane_rows x
/// pass_rows` accumulators, each A value loaded once for `pass_rows`
/// products (the block's SUBGROUP_WIDTH rows take SUBGROUP_WIDTH /
/// pass_rows passes, each gathering its texels again). The best tile is
/// the host's: llvmpipe's JIT code holds the accumulators in vector
/// registers, 32 with AVX-512 and 16 without ([`SubgroupTile::for_adapter`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SubgroupTile {
    pub lane_rows: usize,
    pub pass_rows: usize,
}

/// "6 x 1": A rows a lane x B rows a pass, as reports name the tile.
impl std::fmt::Display for SubgroupTile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} x {}", self.lane_rows, self.pass_rows)
    }
}

impl SubgroupTile {
    /// 3 x 8 where llvmpipe has 32 vector registers: on the 2-core Xeon
    /// with AVX-512 (LLVM 15, 256 bits), 2026-12-22, 30 real pairs of the
    /// bench room (`match_pairs`, fastest of 8, three runs alternating)
    /// 70.6-72.2 ms against 3 x 4's 74.4-75.6; the hybrid bench's matching
    /// in six runs alternating 80.6-92.6 ms against 85.1-119.7. Before,
    /// on 2026-12-21, 3 x 4 against the 4 x 2 of before: the hybrid
    /// bench's matching, eight runs each alternating with the other
    /// variants in a noisy hour, 89-118 ms (median 103) against 123-152
    /// (median 136); 3 x 8 84-111, 2 x 8 96-105, 2 x 4 102-107; 10 pairs of
    /// 1024 x 1024 (fastest of 16 each, 5 rounds): 3 x 4 35.6-59, 3 x 8
    /// 33-43, 2 x 8 39-56, 4 x 4 48-78, 5 x 4 51-71, 4 x 2 50-64; 1 x 4,
    /// 1 x 8 and 3 x 2 slower than 4 x 2. (x 1 tiles were not tried there.)
    pub const WIDE: SubgroupTile = SubgroupTile { lane_rows: 3, pass_rows: 8 };
    /// 6 x 1 where it has 16: on the 2-core AMD EPYC with AVX2 and no
    /// AVX-512 (LLVM 15, 256 bits), 2026-12-23, 30 pairs of the demo's map
    /// features (727 keypoints on average; fastest of 10, runs alternating)
    /// 45.1-47.1 ms against 3 x 8's 52.0-52.4 (and 53.5-54.1 in a busier
    /// stretch against 45.8-46.1), 5 x 1 46.0-49.3, 7 x 1 45.2, 8 x 1
    /// 45.8-46.6, 4 x 1 47.9-48.5, 6 x 2 47.7-48.3, 5 x 2 48.7, 4 x 2
    /// 49.4-49.9, 4 x 4 50.1-50.5, 3 x 4 51.3-52.0, 6 x 4 50.9-52.8, 2 x 8
    /// 55.4-55.7, 10 x 1 54.3, the same matches. With 16 registers the 3 x
    /// 8 accumulators spill; one B row a pass needs six and its
    /// broadcast, and a pass's texel fetches again cost less than that.
    pub const NARROW: SubgroupTile = SubgroupTile { lane_rows: 6, pass_rows: 1 };

    /// The tile for `gpu`: on a CPU adapter (llvmpipe, whose JIT targets
    /// this host) by the host's vector registers, else [`SubgroupTile::WIDE`]
    /// (no GPU measured).
    pub fn for_adapter(gpu: &Gpu) -> SubgroupTile {
        if gpu.info.device_type == wgpu::DeviceType::Cpu && !host_has_32_vector_registers() {
            SubgroupTile::NARROW
        } else {
            SubgroupTile::WIDE
        }
    }

    /// A rows of one task (one subgroup).
    fn task_rows(self) -> usize {
        self.lane_rows * SUBGROUP_WIDTH as usize
    }
}

/// Whether the host's vector unit has 32 registers for llvmpipe's 256-bit
/// code: AVX-512VL (ymm0-31) on x86-64; elsewhere counted as 16 (NEON's
/// 32 are 128 bits: a 256-bit value takes two).
fn host_has_32_vector_registers() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512vl")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Texels (four packed words) per descriptor in the subgroup kernel's
/// texture of the sets.
const DESCRIPTOR_TEXELS: usize = D4 / 4;
/// Descriptors per row of that texture: 2048 texels, a quarter of the
/// 8192 a side every WebGPU adapter allows, so that a row never needs
/// the adapter's own limit; a chunk's rows are checked against it.
const TEXTURE_ROW_DESCRIPTORS: usize = 256;
/// The score of a descriptor with itself, 255^2 (a unit vector quantised
/// to bytes); the WGSL reads it as a u32.
const FULL_SCORE_U32: u32 = 255 * 255;
const FULL_SCORE: f32 = FULL_SCORE_U32 as f32;
// Every partial sum of a score is an integer below this, which f32 (and
// the subgroup kernel's f32 multiply-adds) holds exactly: the GPU's scores
// equal the CPU reference's bit for bit.
const _: () = assert!((DESCRIPTOR_LEN as u32) * FULL_SCORE_U32 < 1 << f32::MANTISSA_DIGITS, "scores must stay exact in f32");
/// Bits of a reverse key (shaders/match.wgsl, `reverse_keys`) that name
/// the row within its task, below the score's: a task's rows must fit,
/// and with them every score.
const REVERSE_ROW_BITS: u32 = 6;
const _: () = assert!((DESCRIPTOR_LEN as u32) * FULL_SCORE_U32 < 1 << (32 - REVERSE_ROW_BITS), "a score and a task's row must share one u32 key");

/// The WGSL as the matcher compiles it: the shared constants, then the
/// tiled kernel; with a subgroup tile, the subgroup kernel after it; then
/// the ratio test and mutual check.
pub fn shader_source(subgroup_tile: Option<SubgroupTile>) -> String {
    let tile = subgroup_tile.unwrap_or(SubgroupTile::WIDE);
    let constants = [
        ("D4", D4 as u32),
        ("TILE_ROWS", TILE_ROWS as u32),
        ("WORKGROUP", WORKGROUP as u32),
        ("KEY_STRIDE", KEY_STRIDE as u32),
        ("SUBGROUP_WIDTH", SUBGROUP_WIDTH),
        ("FULL_SCORE", FULL_SCORE_U32),
        ("ROW_GROUP", ROW_GROUP as u32),
        ("LANE_ROWS", tile.lane_rows as u32),
        ("PASS_ROWS", tile.pass_rows as u32),
        ("PASSES", SUBGROUP_WIDTH / tile.pass_rows as u32),
        ("DESCRIPTOR_TEXELS", DESCRIPTOR_TEXELS as u32),
        ("TEXTURE_ROW_DESCRIPTORS", TEXTURE_ROW_DESCRIPTORS as u32),
        ("MAX_WORKGROUPS_PER_DIM", crate::gpu::MAX_WORKGROUPS_PER_DIM),
        ("REVERSE_ROW_BITS", REVERSE_ROW_BITS),
        ("REVERSE_ROW_MASK", (1 << REVERSE_ROW_BITS) - 1),
        ("MUTUAL_OFF", MutualCheck::Off as u32),
        ("MUTUAL_BY_KEYS", MutualCheck::ReverseKeys as u32),
    ];
    let tiled = include_str!("../../shaders/match.wgsl");
    let mutual = include_str!("../../shaders/match_mutual.wgsl");
    assert!((SUBGROUP_WIDTH as usize).is_multiple_of(tile.pass_rows), "a block of SUBGROUP_WIDTH B rows takes whole passes of {tile:?}");
    assert!(tile.task_rows() <= 1 << REVERSE_ROW_BITS, "the reverse keys name a row of a task of {tile:?} in {REVERSE_ROW_BITS} bits");
    if subgroup_tile.is_some() {
        crate::gpu::wgsl::assemble(&constants, &[tiled, include_str!("../../shaders/match_subgroup.wgsl"), mutual])
    } else {
        crate::gpu::wgsl::assemble(&constants, &[tiled, mutual])
    }
}

/// Which kernel scores the pairs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MatchKernel {
    /// WORKGROUP rows of A per workgroup, B staged in workgroup memory (any adapter).
    Tiled,
    /// [`SubgroupTile`]`::lane_rows` x SUBGROUP_WIDTH rows of A per subgroup, each B row
    /// gathered by one lane and broadcast, scored in f32 (adapters with
    /// 8-wide subgroups: llvmpipe).
    Subgroup,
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

/// Rows of A of one pair for one workgroup (see shaders/match.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct Task {
    a_first: u32,
    a_rows: u32,
    b_first: u32,
    b_rows: u32,
    out_first: u32,
    a_start: u32,
    key_first: u32,
    pair_a_rows: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    tasks: u32,
    ratio_sq: f32,
    mutual: u32,
    task_rows: u32,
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

/// Does the best score pass the ratio test against the second? Squared
/// distances of unit vectors are `2 (FULL_SCORE - s) / FULL_SCORE`; the
/// common factor is left out, so both sides are exact integers in f32 and
/// the one product rounds as on the device (shaders/match_mutual.wgsl
/// runs this test on the same f32s).
fn passes_ratio(n: &NearestTwo, ratio: f32) -> bool {
    if n.index == u32::MAX {
        return false;
    }
    if n.second < 0.0 {
        return true;
    }
    (FULL_SCORE - n.best).max(0.0) < (ratio * ratio) * (FULL_SCORE - n.second).max(0.0)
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

/// Whether a submission checks that its matches are mutual, and so
/// whether its forward pass writes reverse keys. The discriminant is
/// `Params::mutual`, which the WGSL reads as MUTUAL_OFF and MUTUAL_BY_KEYS.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
enum MutualCheck {
    /// No check ([`MatchOptions::mutual`] off).
    Off = 0,
    /// Against the reverse keys (shaders/match.wgsl), written by the
    /// forward pass: a word per task and B row, in a buffer of their own.
    /// Measured against the way back they replaced (the picked B rows
    /// scored against A again) on llvmpipe: docs/performance.md.
    ReverseKeys = 1,
}

/// Reverse keys of a batch's tasks: one per task and B row.
fn reverse_key_count(tasks: &[Task]) -> usize {
    tasks.last().map_or(0, |t| (t.key_first + t.b_rows) as usize)
}

/// The buffer the forward kernels write the reverse keys of `tasks` to
/// under `check`; one word, bound and never written, without a check.
fn reverse_keys_buffer(gpu: &Gpu, tasks: &[Task], check: MutualCheck) -> Result<wgpu::Buffer> {
    let keys = if check == MutualCheck::ReverseKeys { reverse_key_count(tasks) } else { 1 };
    gpu.storage("match reverse keys", (keys * 4) as u64)
}

/// The GPU matcher: its pipelines, built once.
pub struct Matcher {
    gpu: Arc<Gpu>,
    tiled: wgpu::ComputePipeline,
    /// Where the adapter has 8-wide subgroups.
    subgroup: Option<wgpu::ComputePipeline>,
    use_subgroup: bool,
    /// The subgroup kernel's tile ([`SubgroupTile::for_adapter`] unless set).
    tile: SubgroupTile,
    keep_matches: wgpu::ComputePipeline,
}

/// A batch's descriptors on the device and its forward tasks.
struct Batch {
    descriptors: wgpu::Buffer,
    /// The sets' descriptors as the subgroup kernel gathers B rows (see
    /// shaders/match_subgroup.wgsl); None for the tiled kernel.
    set_texels: Option<wgpu::TextureView>,
    tasks: Vec<Task>,
    /// Rows of A over all pairs (results of the forward pass).
    outputs: usize,
}

impl Matcher {
    /// The subgroup kernel where the adapter runs it (measured faster on
    /// llvmpipe, see docs/performance.md), else the tiled one.
    pub fn new(gpu: Arc<Gpu>) -> Self {
        let tile = gpu.has_subgroups_of_width(SUBGROUP_WIDTH).then(|| SubgroupTile::for_adapter(&gpu));
        let module = gpu.shader("match", &shader_source(tile));
        let tiled = gpu.pipeline(&module, "nearest_two");
        let subgroup = tile.map(|_| gpu.pipeline(&module, "nearest_two_subgroup"));
        let keep_matches = gpu.pipeline(&module, "keep_matches");
        let tile = tile.unwrap_or(SubgroupTile::WIDE);
        Matcher { gpu, tiled, subgroup, use_subgroup: true, tile, keep_matches }
    }

    /// Whether the subgroup kernel runs where the adapter has it (default
    /// true; false runs the tiled one, for comparisons and tests).
    pub fn use_subgroup_kernel(&mut self, on: bool) {
        self.use_subgroup = on;
    }

    /// The subgroup kernel with `tile` from now on, where the adapter runs
    /// it (comparisons and tests: each tile's matches are the same).
    pub fn use_subgroup_tile(&mut self, tile: SubgroupTile) {
        if self.subgroup.is_some() && tile != self.tile {
            let module = self.gpu.shader("match", &shader_source(Some(tile)));
            self.subgroup = Some(self.gpu.pipeline(&module, "nearest_two_subgroup"));
            self.tile = tile;
        }
    }

    /// The subgroup kernel's tile.
    pub fn subgroup_tile(&self) -> SubgroupTile {
        self.tile
    }

    /// Rows of A one task (one workgroup) of the active kernel serves.
    fn rows_per_task(&self) -> usize {
        match self.kernel() {
            MatchKernel::Tiled => WORKGROUP,
            MatchKernel::Subgroup => self.tile.task_rows(),
        }
    }

    /// The mutual check that `options` ask for.
    fn mutual_check(options: &MatchOptions) -> MutualCheck {
        if options.mutual {
            MutualCheck::ReverseKeys
        } else {
            MutualCheck::Off
        }
    }

    /// Bytes one storage binding holds on this adapter.
    fn binding_bytes(&self) -> u64 {
        let limits = &self.gpu.limits;
        limits.max_storage_buffer_binding_size.min(limits.max_buffer_size)
    }

    /// Whether the reverse keys of `tasks` (where `options` need them) fit one binding.
    fn reverse_keys_fit(&self, tasks: &[Task], options: &MatchOptions) -> bool {
        Matcher::mutual_check(options) != MutualCheck::ReverseKeys || 4 * reverse_key_count(tasks) as u64 <= self.binding_bytes()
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
    /// One submission: every row of `a` against `b`; the ratio test; for
    /// the mutual check, the reverse keys (each row of `b`'s best in `a`,
    /// formed while the forward pass scores it); then one word per row of
    /// `a` read back. The matches equal those of both full directions
    /// (tests/matching.rs).
    pub async fn match_pairs_async(&self, sets: &[&Features], pairs: &[(usize, usize)], options: &MatchOptions) -> Result<Vec<Matches>> {
        check_pairs(sets.len(), pairs)?;
        self.match_pairs_within(sets, pairs, options, u64::MAX).await
    }

    /// Bytes of descriptors one submission holds: one storage binding,
    /// and for the subgroup kernel as many sets' rows as its texture's
    /// rows hold.
    fn submission_bytes(&self) -> u64 {
        let binding = self.binding_bytes();
        match self.kernel() {
            MatchKernel::Tiled => binding,
            MatchKernel::Subgroup => binding.min(self.gpu.limits.max_texture_dimension_2d as u64 * (TEXTURE_ROW_DESCRIPTORS * DESCRIPTOR_LEN) as u64),
        }
    }

    /// [`Matcher::match_pairs_async`] with at most `limit` bytes of
    /// descriptors to a submission (unbounded there; smaller in tests),
    /// and never more than the adapter holds ([`Matcher::submission_bytes`]).
    async fn match_pairs_within(&self, sets: &[&Features], pairs: &[(usize, usize)], options: &MatchOptions, limit: u64) -> Result<Vec<Matches>> {
        let limit = limit.min(self.submission_bytes());
        let chunks = fitting_chunks(sets, pairs, Matcher::mutual_check(options), self.rows_per_task(), limit);
        if chunks.len() == 1 {
            return self.match_in_one_submission(sets, pairs, options).await;
        }
        // More descriptors than one binding holds: a submission per chunk,
        // each uploading only the sets its pairs name.
        let mut out = Vec::with_capacity(pairs.len());
        for chunk in chunks {
            let (chunk_sets, chunk_pairs) = renumbered(sets, &pairs[chunk]);
            out.extend(self.match_in_one_submission(&chunk_sets, &chunk_pairs, options).await?);
        }
        Ok(out)
    }

    /// [`Matcher::match_pairs_async`] for pairs whose descriptors and
    /// reverse keys fit one storage binding each.
    async fn match_in_one_submission(&self, sets: &[&Features], pairs: &[(usize, usize)], options: &MatchOptions) -> Result<Vec<Matches>> {
        let batch = self.upload(sets, pairs)?;
        self.matches_of(&batch, sets, pairs, options).await
    }

    /// The matches of `pairs` of a batch's `sets` (on the device already).
    async fn matches_of(&self, batch: &Batch, sets: &[&Features], pairs: &[(usize, usize)], options: &MatchOptions) -> Result<Vec<Matches>> {
        if batch.tasks.is_empty() {
            return Ok(vec![Matches::new(); pairs.len()]);
        }
        let matched = self.run_matching(batch, options).await?;
        let mut rows = matched.into_iter();
        Ok(pairs
            .iter()
            .map(|&(a, b)| {
                if sets[b].is_empty() {
                    return Matches::new();
                }
                rows.by_ref()
                    .take(sets[a].len())
                    .enumerate()
                    .filter(|&(_, m)| m != NO_MATCH)
                    .map(|(i, m)| (i as u32, m))
                    .collect()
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
        check_pairs(sets.len(), pairs)?;
        let batch = self.upload(sets, pairs)?;
        if batch.tasks.is_empty() {
            return Ok(pairs.iter().map(|&(a, _)| vec![empty_nearest(); sets[a].len()]).collect());
        }
        let nearest = self.run_nearest(&batch).await?;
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

    /// The sets' descriptors on the device (packed four bytes to a word),
    /// and the forward tasks of `pairs` (checked by the caller: [`check_pairs`]).
    fn upload(&self, sets: &[&Features], pairs: &[(usize, usize)]) -> Result<Batch> {
        let mut first_row = Vec::with_capacity(sets.len());
        let mut words: Vec<u32> = Vec::new();
        for s in sets {
            first_row.push((words.len() / D4) as u32);
            words.extend(s.descriptors.chunks_exact(4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])));
        }
        let (tasks, outputs) = plan_tasks(sets, pairs, &first_row, self.rows_per_task());
        let descriptors = self.gpu.storage("match descriptors", (words.len() * 4) as u64)?;
        self.gpu.queue.write_buffer(&descriptors, 0, bytemuck::cast_slice(&words));
        let set_texels = (self.kernel() == MatchKernel::Subgroup).then(|| self.set_texture(&words)).transpose()?;
        Ok(Batch { descriptors, set_texels, tasks, outputs })
    }

    /// The sets' descriptor words (`upload`'s) as the subgroup kernel's
    /// texture: TEXTURE_ROW_DESCRIPTORS descriptors a row, the last row
    /// partly written (its tail is never read).
    fn set_texture(&self, words: &[u32]) -> Result<wgpu::TextureView> {
        let texture = self.set_texels_texture(words.len() / D4)?;
        self.write_set_texels(&texture, 0, bytemuck::cast_slice(words));
        Ok(texture.create_view(&Default::default()))
    }

    /// A texture for `rows` descriptors, TEXTURE_ROW_DESCRIPTORS to a row
    /// (an error naming the adapter where its 2D textures hold fewer rows).
    fn set_texels_texture(&self, rows: usize) -> Result<wgpu::Texture> {
        let height = rows.div_ceil(TEXTURE_ROW_DESCRIPTORS).max(1);
        let limit = self.gpu.limits.max_texture_dimension_2d as usize;
        if height > limit {
            return Err(Error::Invalid(format!(
                "matching {rows} descriptors at once: the {} adapter's 2D textures hold {limit} rows of {TEXTURE_ROW_DESCRIPTORS} descriptors",
                self.gpu.info.name
            )));
        }
        let width = (TEXTURE_ROW_DESCRIPTORS * DESCRIPTOR_TEXELS) as u32;
        Ok(self.gpu.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("match set texels"),
            size: wgpu::Extent3d { width, height: height as u32, depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba32Uint,
            // COPY_SRC: a store of kept sets (store.rs) copies its rows when it grows.
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        }))
    }

    /// Writes descriptors (`bytes`, DESCRIPTOR_LEN each: as the GPU reads
    /// u32 words, little-endian) into `texture` from descriptor row
    /// `first_row` on: the part of a texture row it starts in, the whole
    /// rows after in one write, then the last row's part.
    fn write_set_texels(&self, texture: &wgpu::Texture, first_row: usize, bytes: &[u8]) {
        let rows = bytes.len() / DESCRIPTOR_LEN;
        let row_bytes = TEXTURE_ROW_DESCRIPTORS * DESCRIPTOR_LEN;
        let mut done = 0;
        while done < rows {
            let (texture_row, column) = ((first_row + done) / TEXTURE_ROW_DESCRIPTORS, (first_row + done) % TEXTURE_ROW_DESCRIPTORS);
            let whole_rows = if column == 0 { (rows - done) / TEXTURE_ROW_DESCRIPTORS } else { 0 };
            let (width, height) = match whole_rows {
                0 => ((TEXTURE_ROW_DESCRIPTORS - column).min(rows - done), 1),
                n => (TEXTURE_ROW_DESCRIPTORS, n),
            };
            let data = &bytes[done * DESCRIPTOR_LEN..(done + width * height) * DESCRIPTOR_LEN];
            let layout = wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(row_bytes.min(width * DESCRIPTOR_LEN) as u32), rows_per_image: None };
            let origin = wgpu::Origin3d { x: (column * DESCRIPTOR_TEXELS) as u32, y: texture_row as u32, z: 0 };
            let copy = wgpu::TexelCopyTextureInfo { texture, mip_level: 0, origin, aspect: wgpu::TextureAspect::All };
            let size = wgpu::Extent3d { width: (width * DESCRIPTOR_TEXELS) as u32, height: height as u32, depth_or_array_layers: 1 };
            self.gpu.queue.write_texture(copy, data, layout, size);
            done += width * height;
        }
    }

    /// The forward kernel over a batch's tasks (in `task_buffer`), writing
    /// `nearest`, and `reverse_keys` where `params` ask for mutual matches.
    fn forward(&self, batch: &Batch, task_buffer: &wgpu::Buffer, nearest: &wgpu::Buffer, params: &wgpu::Buffer, reverse_keys: &wgpu::Buffer) -> Dispatch {
        let (y, z) = split_blocks(batch.tasks.len() as u32);
        let (_, pipeline) = self.active();
        let mut resources = vec![
            (0, batch.descriptors.as_entire_binding()),
            (1, task_buffer.as_entire_binding()),
            (2, nearest.as_entire_binding()),
            (3, params.as_entire_binding()),
        ];
        if let Some(texels) = &batch.set_texels {
            resources.push((12, wgpu::BindingResource::TextureView(texels)));
        }
        resources.push((13, reverse_keys.as_entire_binding()));
        Dispatch {
            bind_group: bind_resources(&self.gpu, pipeline, resources),
            pipeline: pipeline.clone(),
            workgroups: [1, y, z],
        }
    }

    async fn run_nearest(&self, batch: &Batch) -> Result<Vec<NearestTwo>> {
        let gpu = &self.gpu;
        let task_buffer = task_buffer(gpu, "match tasks", &batch.tasks)?;
        let out_bytes = (batch.outputs * 16) as u64;
        let out = gpu.storage("match nearest", out_bytes)?;
        // Not mutual: the forward kernels write no reverse keys.
        let params = gpu.uniform("match params", &Params { tasks: batch.tasks.len() as u32, mutual: MutualCheck::Off as u32, ..Params::default() });
        let no_keys = reverse_keys_buffer(gpu, &batch.tasks, MutualCheck::Off)?;
        let staging = gpu.readback_buffer(out_bytes);
        submit(gpu, &[self.forward(batch, &task_buffer, &out, &params, &no_keys)], |encoder| {
            encoder.copy_buffer_to_buffer(&out, 0, &staging, 0, out_bytes.next_multiple_of(16).min(out.size()))
        });
        let raw = gpu.read_f32_async(&staging, batch.outputs * 4).await?;
        Ok(raw
            .chunks_exact(4)
            .map(|r| NearestTwo { index: r[0].to_bits(), best: r[1], second: r[2] })
            .collect())
    }

    /// Forward (with the reverse keys where `options` ask for mutual
    /// matches), then the ratio test and the mutual check, in one
    /// submission: per row of A (pairs in order), its match in B or
    /// [`NO_MATCH`].
    async fn run_matching(&self, batch: &Batch, options: &MatchOptions) -> Result<Vec<u32>> {
        let gpu = &self.gpu;
        let task_rows = self.rows_per_task();
        let tasks = task_buffer(gpu, "match tasks", &batch.tasks)?;
        let nearest = gpu.storage("match nearest", (batch.outputs * 16) as u64)?;
        let out_bytes = (batch.outputs * 4) as u64;
        let matched = gpu.storage("match matched", out_bytes)?;
        let check = Matcher::mutual_check(options);
        let params = Params { tasks: batch.tasks.len() as u32, ratio_sq: options.ratio * options.ratio, mutual: check as u32, task_rows: task_rows as u32 };
        let params = gpu.uniform("match params", &params);
        let reverse_keys = reverse_keys_buffer(gpu, &batch.tasks, check)?;
        let forward = self.forward(batch, &tasks, &nearest, &params, &reverse_keys);
        let (y, z) = split_blocks((batch.tasks.len() * task_rows).div_ceil(ROW_GROUP) as u32);
        let keep = [(1, &tasks), (2, &nearest), (3, &params), (9, &matched), (13, &reverse_keys)];
        let keep = Dispatch { bind_group: bind_numbered(gpu, &self.keep_matches, &keep), pipeline: self.keep_matches.clone(), workgroups: [1, y, z] };
        let staging = gpu.readback_buffer(out_bytes);
        submit(gpu, &[forward, keep], |encoder| encoder.copy_buffer_to_buffer(&matched, 0, &staging, 0, out_bytes.next_multiple_of(16).min(matched.size())));
        let raw = gpu.read_f32_async(&staging, batch.outputs).await?;
        Ok(raw.iter().map(|w| w.to_bits()).collect())
    }
}

/// A task list on the device (`Gpu::storage_init`: padded, never empty,
/// its size checked against the binding limit).
fn task_buffer(gpu: &Gpu, label: &str, tasks: &[Task]) -> Result<wgpu::Buffer> {
    gpu.storage_init(label, bytemuck::cast_slice(tasks))
}

/// Every pair names two of the `sets`.
fn check_pairs(sets: usize, pairs: &[(usize, usize)]) -> Result<()> {
    match pairs.iter().find(|&&(a, b)| a >= sets || b >= sets) {
        Some(&(a, b)) => Err(Error::Invalid(format!("pair ({a}, {b}) names a set beyond the {sets} given"))),
        None => Ok(()),
    }
}

/// Consecutive runs of `pairs` whose sets' descriptors, and apart from
/// them their reverse keys (see [`plan_tasks`]; where `check` needs them,
/// tasks of `task_rows`), fit `limit` bytes, as many pairs to a run as
/// fit (one run where all do: the usual case; a pair too large alone is a
/// run of its own, which the upload then refuses with the sizes).
fn fitting_chunks(sets: &[&Features], pairs: &[(usize, usize)], check: MutualCheck, task_rows: usize, limit: u64) -> Vec<std::ops::Range<usize>> {
    let row_bytes = DESCRIPTOR_LEN as u64;
    let key_bytes = |a: usize, b: usize| match check {
        MutualCheck::ReverseKeys if !sets[b].is_empty() => (sets[a].len().div_ceil(task_rows) * sets[b].len() * 4) as u64,
        _ => 0,
    };
    let mut chunks = Vec::new();
    let (mut start, mut bytes, mut keys) = (0usize, 0u64, 0u64);
    let mut uploaded = vec![false; sets.len()];
    for (i, &(a, b)) in pairs.iter().enumerate() {
        // Rows this pair adds: its sets not uploaded yet (a set paired
        // with itself once).
        let cost = |uploaded: &[bool]| {
            let mut rows = if uploaded[a] { 0 } else { sets[a].len() };
            if b != a && !uploaded[b] {
                rows += sets[b].len();
            }
            rows as u64 * row_bytes
        };
        if i > start && (bytes + cost(&uploaded) > limit || keys + key_bytes(a, b) > limit) {
            chunks.push(start..i);
            start = i;
            bytes = 0;
            keys = 0;
            uploaded.iter_mut().for_each(|u| *u = false);
        }
        bytes += cost(&uploaded);
        keys += key_bytes(a, b);
        uploaded[a] = true;
        uploaded[b] = true;
    }
    chunks.push(start..pairs.len());
    chunks
}

/// The sets `pairs` name, in first-named order, and the pairs renumbered into them.
fn renumbered<'a>(sets: &[&'a Features], pairs: &[(usize, usize)]) -> (Vec<&'a Features>, Vec<(usize, usize)>) {
    let mut index = vec![usize::MAX; sets.len()];
    let mut named = Vec::new();
    let mut renumber = |s: usize| {
        if index[s] == usize::MAX {
            index[s] = named.len();
            named.push(sets[s]);
        }
        index[s]
    };
    let pairs = pairs.iter().map(|&(a, b)| (renumber(a), renumber(b))).collect();
    (named, pairs)
}

/// A row of A that matched nothing, as shaders/match.wgsl writes it.
const NO_MATCH: u32 = u32::MAX;

fn empty_nearest() -> NearestTwo {
    NearestTwo { index: u32::MAX, best: -1.0, second: -1.0 }
}

/// One task per `rows_per_task` rows of A, for every directed pair with
/// both sets non-empty; results laid out pair after pair, and each task
/// a reverse key per B row (for the mutual check) after the last task's.
/// Returns the tasks and the results.
fn plan_tasks(sets: &[&Features], pairs: &[(usize, usize)], first_row: &[u32], rows_per_task: usize) -> (Vec<Task>, usize) {
    let mut tasks = Vec::new();
    let (mut out_first, mut key_first) = (0usize, 0usize);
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
                a_start: start as u32,
                key_first: key_first as u32,
                pair_a_rows: rows_a as u32,
            });
            key_first += rows_b;
        }
        out_first += rows_a;
    }
    (tasks, out_first)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Random RootSIFT-like rows: sparse non-negative histograms.
    fn set(rows: usize, seed: u64) -> Features {
        let mut rng = crate::rng::SplitMix64(seed);
        let mut descriptors = Vec::with_capacity(rows * DESCRIPTOR_LEN);
        for _ in 0..rows {
            let raw: Vec<f32> = (0..DESCRIPTOR_LEN).map(|_| if rng.next_u64().is_multiple_of(3) { (rng.next_u64() % 1000) as f32 } else { 0.0 }).collect();
            descriptors.extend(crate::features::root_sift_u8(&raw));
        }
        Features { width: 8, height: 8, keypoints: vec![[0.0, 0.0]; rows], descriptors }
    }

    #[test]
    fn chunks_fit_the_limit_and_renumber_their_sets() {
        let sets = [set(10, 1), set(20, 2), set(0, 3), set(5, 4)];
        let refs: Vec<&Features> = sets.iter().collect();
        let pairs = [(1, 0), (3, 0), (0, 1), (2, 0), (1, 3)];
        let row = DESCRIPTOR_LEN as u64;
        // All at once: 35 rows of sets.
        assert_eq!(fitting_chunks(&refs, &pairs, MutualCheck::Off, 64, 35 * row), vec![0..5]);
        // One row fewer: (1, 0) takes 30 rows, (3, 0) would add 5; alone
        // it takes 15, and (0, 1) would add 20; then (0, 1) takes 30 and
        // (2, 0) adds none (an empty set), and (1, 3) 5 over: 25 alone.
        assert_eq!(fitting_chunks(&refs, &pairs, MutualCheck::Off, 64, 34 * row), vec![0..1, 1..2, 2..4, 4..5]);
        assert_eq!(fitting_chunks(&refs, &pairs, MutualCheck::Off, 64, 10 * row), vec![0..1, 1..2, 2..3, 3..4, 4..5]);
        // The reverse keys (20 and 5 rows of A in tasks of 4: 5 x 10 +
        // 2 x 10 + 3 x 20 + 0 + 5 x 5 = 155 keys, 620 bytes) fit too.
        assert_eq!(fitting_chunks(&refs, &pairs, MutualCheck::ReverseKeys, 4, 35 * row), vec![0..5]);
        let (named, renumbered_pairs) = renumbered(&refs, &pairs[3..5]);
        assert_eq!(renumbered_pairs, vec![(0, 1), (2, 3)]);
        assert_eq!(named.iter().map(|s| s.len()).collect::<Vec<_>>(), vec![0, 10, 20, 5]);
    }

    /// Reverse keys count apart from the descriptors: two sets of 40 rows
    /// (80 rows of descriptors) in tasks of one row hold 40 x 40 keys a pair.
    #[test]
    fn reverse_keys_split_chunks_of_their_own() {
        let sets = [set(40, 1), set(40, 2)];
        let refs: Vec<&Features> = sets.iter().collect();
        let pairs = [(0, 1), (1, 0)];
        let limit = 80 * DESCRIPTOR_LEN as u64;
        assert!(2 * 40 * 40 * 4 > limit && 40 * 40 * 4 <= limit);
        assert_eq!(fitting_chunks(&refs, &pairs, MutualCheck::Off, 1, limit), vec![0..2]);
        assert_eq!(fitting_chunks(&refs, &pairs, MutualCheck::ReverseKeys, 1, limit), vec![0..1, 1..2]);
    }

    /// Chunked submissions give the matches of one.
    #[test]
    fn chunked_matching_equals_one_submission() {
        let gpu = Arc::new(Gpu::new(None).expect("a Vulkan adapter"));
        let matcher = Matcher::new(gpu);
        // Sets sharing rows, so that the pairs match.
        let base = set(60, 5);
        let sets: Vec<Features> = (0..6)
            .map(|k| {
                let mut s = set(60, 10 + k);
                s.descriptors[..40 * DESCRIPTOR_LEN].copy_from_slice(&base.descriptors[..40 * DESCRIPTOR_LEN]);
                s
            })
            .collect();
        let refs: Vec<&Features> = sets.iter().collect();
        let pairs: Vec<(usize, usize)> = (1..6).flat_map(|m| [(m, 0), (0, m)]).collect();
        let options = MatchOptions::default();
        let whole = crate::gpu::block_on(matcher.match_pairs_within(&refs, &pairs, &options, u64::MAX)).unwrap();
        assert!(whole.iter().all(|m| m.len() >= 40), "{:?}", whole.iter().map(Vec::len).collect::<Vec<_>>());
        let limit = 200 * DESCRIPTOR_LEN as u64;
        assert!(fitting_chunks(&refs, &pairs, Matcher::mutual_check(&options), matcher.rows_per_task(), limit).len() > 2);
        assert_eq!(crate::gpu::block_on(matcher.match_pairs_within(&refs, &pairs, &options, limit)).unwrap(), whole);
    }
}
