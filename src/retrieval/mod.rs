//! Retrieval on the GPU: the map's descriptors live in device buffers, split
//! so that no binding exceeds the adapter's limit; a batch of queries is
//! scored against all of them and only the top N indices and scores come
//! back (`shaders/topk.wgsl`).

use crate::error::{Error, Result};
use crate::gpu::{Dispatch, Gpu};
use std::sync::Arc;
use wgpu::util::DeviceExt;

/// Rows scaled to unit length (zero rows stay zero): the dot product of
/// normalised descriptors is their cosine similarity. Raw ResNet features
/// differ in norm by image brightness and texture, and unnormalised dot
/// products let the largest-norm map images win every query.
pub fn normalized(rows: &[f32], dim: usize) -> Vec<f32> {
    rows.chunks(dim)
        .flat_map(|r| {
            let n = r.iter().map(|v| v * v).sum::<f32>().sqrt();
            let s = if n > 0.0 { 1.0 / n } else { 0.0 };
            r.iter().map(move |v| v * s)
        })
        .collect()
}

/// Largest N the kernel keeps.
pub const MAX_TOP: usize = 32;
/// Label meaning "any scene".
const ANY_LABEL: u32 = u32::MAX;
const NO_INDEX: u32 = u32::MAX;
/// Invocations that scan one chunk for one query, at most: enough to fill
/// any device, few enough that the candidates stay small.
const MAX_SCAN_INVOCATIONS: usize = 4096;
/// Rows one invocation scans, at least.
const MIN_ROWS_PER_INVOCATION: usize = 16;
const SCAN_WORKGROUP: usize = 64;

/// Queries one subgroup of the batched scan scores at once (its width).
const BATCH_QUERIES: usize = crate::gpu::conv::SUBGROUP_WIDTH as usize;

/// Which pass 1 scores the map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScanKernel {
    /// One query per workgroup, rows over its invocations: any adapter.
    Plain,
    /// `BATCH_QUERIES` queries per subgroup sharing each map read
    /// (topk_subgroup.wgsl): adapters with 8-wide subgroups, batches of two
    /// queries or more.
    Batched,
    /// One query per subgroup, each row's vec4s split over the lanes and the
    /// query held in registers (topk_subgroup.wgsl): the same adapters,
    /// single queries.
    Split,
}

/// `topk.wgsl` as compiled, with the host's constants; with `subgroups`,
/// `topk_subgroup.wgsl` after it, for maps of `d4` vec4s per row.
pub fn shader_source(subgroups: bool, d4: usize) -> String {
    let constants = [
        ("MAX_TOP", MAX_TOP as u32),
        ("SCAN_WORKGROUP", SCAN_WORKGROUP as u32),
        ("SUBGROUP_WIDTH", BATCH_QUERIES as u32),
        ("D4_PER_LANE", d4.div_ceil(BATCH_QUERIES) as u32),
    ];
    let plain = include_str!("../../shaders/topk.wgsl");
    if subgroups {
        crate::gpu::wgsl::assemble(&constants, &[plain, include_str!("../../shaders/topk_subgroup.wgsl")])
    } else {
        crate::gpu::wgsl::assemble(&constants, &[plain])
    }
}

/// The pass-1 pipelines and the merge for maps of `d4` vec4s per row stored
/// in `precision`: the subgroup scans (batched, split) only where `subgroups`.
fn pipelines(gpu: &Gpu, precision: Precision, d4: usize, subgroups: bool) -> Pipelines {
    let module = gpu.shader("topk.wgsl", &shader_source(subgroups, d4));
    let half = [("HALF", if precision == Precision::F16 { 1.0 } else { 0.0 })];
    let scan_pipeline = |entry: &str| {
        gpu.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: None,
            module: &module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions { constants: &half, ..Default::default() },
            cache: None,
        })
    };
    Pipelines {
        scan: scan_pipeline("scan"),
        subgroup_scans: subgroups.then(|| (scan_pipeline("scan_batched"), scan_pipeline("scan_split"))),
        merge: gpu.pipeline(&module, "merge"),
        normalize: gpu.pipeline(&gpu.shader("normalize.wgsl", &normalize_source()), "normalize_rows"),
    }
}

/// Invocations that normalise one descriptor row (a power of two: the
/// reduction halves it).
const NORMALIZE_WORKGROUP: u32 = 64;
const _: () = assert!(NORMALIZE_WORKGROUP.is_power_of_two());

/// `normalize.wgsl` as compiled, with the host's constants.
pub fn normalize_source() -> String {
    crate::gpu::wgsl::assemble(&[("NORMALIZE_WORKGROUP", NORMALIZE_WORKGROUP)], &[include_str!("../../shaders/normalize.wgsl")])
}

struct Pipelines {
    scan: wgpu::ComputePipeline,
    /// `scan_batched` and `scan_split`, where the adapter runs them.
    subgroup_scans: Option<(wgpu::ComputePipeline, wgpu::ComputePipeline)>,
    merge: wgpu::ComputePipeline,
    /// Unit length for queries on the device (`normalize.wgsl`).
    normalize: wgpu::ComputePipeline,
}

/// Whether the adapter runs the subgroup scans: subgroups exactly
/// `BATCH_QUERIES` wide, as the kernels are written for.
fn subgroup_scans_supported(gpu: &Gpu) -> bool {
    gpu.has_subgroups_of_width(BATCH_QUERIES as u32)
}

/// How the map's descriptors are stored on the device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    F32,
    /// Half the memory and bandwidth; scores change by ~1e-3 relative.
    F16,
}

/// One query of a search.
#[derive(Clone, Copy, Debug)]
pub struct Query<'a> {
    pub descriptor: &'a [f32],
    /// Map indices never returned (the query itself when it is in the map).
    pub exclude: &'a [u32],
    /// Only map rows with this scene label.
    pub scene: Option<u32>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub index: u32,
    pub score: f32,
}

/// A search recorded for the caller's submission.
pub struct RecordedSearch {
    pub dispatches: Vec<Dispatch>,
    /// `queries x top_n` (score: f32, index: u32) pairs, best first per
    /// query; index `u32::MAX` where fewer rows were eligible.
    pub hits: wgpu::Buffer,
}

/// Hits per query from a [`RecordedSearch::hits`] buffer read back as
/// floats (`top_n` pairs per query); the "no hit" slots left out.
pub fn parse_hits(raw: &[f32], top_n: usize) -> Vec<Vec<Hit>> {
    raw.chunks(top_n * 2)
        .map(|q| q.chunks(2).map(|c| Hit { score: c[0], index: c[1].to_bits() }).filter(|h| h.index != NO_INDEX).collect())
        .collect()
}

struct Chunk {
    first_row: usize,
    rows: usize,
    descriptors: wgpu::Buffer,
    labels: wgpu::Buffer,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ScanParams {
    rows: u32,
    first_row: u32,
    d4: u32,
    top_n: u32,
    rows_per_invocation: u32,
    invocations: u32,
    first_invocation: u32,
    queries: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct NormalizeParams {
    rows: u32,
    d4: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct MergeParams {
    invocations: u32,
    top_n: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct QueryInfo {
    label: u32,
    exclude_offset: u32,
    exclude_count: u32,
    _pad: u32,
}

/// A map of descriptors on the GPU.
pub struct MapIndex {
    gpu: Arc<Gpu>,
    dim: usize,
    d4: usize,
    precision: Precision,
    rows: usize,
    chunks: Vec<Chunk>,
    pipelines: Pipelines,
}

impl MapIndex {
    /// Uploads `descriptors` (rows of `dim` floats) with optional per-row
    /// scene labels.
    pub fn new(gpu: Arc<Gpu>, descriptors: &[f32], dim: usize, labels: Option<&[u32]>, precision: Precision) -> Result<Self> {
        Self::with_chunk_rows(gpu, descriptors, dim, labels, precision, usize::MAX)
    }

    /// As [`MapIndex::new`], with at most `max_chunk_rows` rows per device
    /// buffer (besides the binding limit); tests use it to split small maps.
    pub fn with_chunk_rows(
        gpu: Arc<Gpu>,
        descriptors: &[f32],
        dim: usize,
        labels: Option<&[u32]>,
        precision: Precision,
        max_chunk_rows: usize,
    ) -> Result<Self> {
        if dim == 0 || !descriptors.len().is_multiple_of(dim) {
            return Err(Error::Invalid(format!("map holds {} floats, not whole {dim}-d rows", descriptors.len())));
        }
        let rows = descriptors.len() / dim;
        if rows == 0 {
            return Err(Error::Invalid("the map is empty".into()));
        }
        if rows >= NO_INDEX as usize {
            return Err(Error::Invalid(format!("{rows} map rows is more than 2^32 - 1")));
        }
        if let Some(l) = labels {
            if l.len() != rows {
                return Err(Error::Invalid(format!("{} scene labels for {rows} map rows", l.len())));
            }
            if l.contains(&ANY_LABEL) {
                return Err(Error::Invalid(format!("scene label {ANY_LABEL} is reserved")));
            }
        }
        if let Some(i) = descriptors.iter().position(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!("map row {} holds a non-finite value", i / dim)));
        }
        // f16 rows are vec2<u32> of 4 halves; f32 rows vec4s: both 4 values.
        let d4 = dim.div_ceil(4);
        let row_bytes = match precision {
            Precision::F32 => d4 * 16,
            Precision::F16 => d4 * 8,
        };
        let limit = gpu.limits.max_storage_buffer_binding_size.min(gpu.limits.max_buffer_size) as usize;
        let rows_per_chunk = (limit / row_bytes).clamp(1, max_chunk_rows.max(1));
        let mut chunks = Vec::new();
        for first_row in (0..rows).step_by(rows_per_chunk) {
            let n = rows_per_chunk.min(rows - first_row);
            let bytes = encode_rows(&descriptors[first_row * dim..(first_row + n) * dim], dim, d4, precision);
            let chunk_labels: Vec<u32> = match labels {
                Some(l) => l[first_row..first_row + n].to_vec(),
                None => vec![0; n],
            };
            chunks.push(Chunk {
                first_row,
                rows: n,
                descriptors: init_buffer(&gpu, "map descriptors", &bytes),
                labels: init_buffer(&gpu, "map labels", bytemuck::cast_slice(&chunk_labels)),
            });
        }
        let pipelines = pipelines(&gpu, precision, d4, subgroup_scans_supported(&gpu));
        Ok(MapIndex { gpu, dim, d4, precision, rows, chunks, pipelines })
    }

    pub fn len(&self) -> usize {
        self.rows
    }

    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The pass 1 a batch of `queries` takes: where the adapter runs the
    /// subgroup scans, batched for two queries or more and split for one.
    pub fn scan_kernel(&self, queries: usize) -> ScanKernel {
        match (&self.pipelines.subgroup_scans, queries) {
            (None, _) => ScanKernel::Plain,
            (Some(_), 1) => ScanKernel::Split,
            (Some(_), _) => ScanKernel::Batched,
        }
    }

    /// Turns the subgroup scans off (`false`) or back on where the adapter
    /// runs them; benchmarks and tests compare them with the plain scan.
    pub fn use_subgroup_scans(&mut self, on: bool) {
        self.pipelines = pipelines(&self.gpu, self.precision, self.d4, on && subgroup_scans_supported(&self.gpu));
    }

    /// Number of device buffers the map is split into.
    pub fn chunk_count(&self) -> usize {
        self.chunks.len()
    }

    /// Bytes of descriptors read per query.
    pub fn bytes_per_query(&self) -> u64 {
        self.chunks.iter().map(|c| c.descriptors.size()).sum()
    }

    /// The `top_n` best map rows per query by dot product, best first; fewer
    /// where fewer rows are eligible. One submission for the whole batch.
    pub fn search(&self, queries: &[Query<'_>], top_n: usize) -> Result<Vec<Vec<Hit>>> {
        if top_n == 0 || top_n > MAX_TOP {
            return Err(Error::Invalid(format!("top N must be 1..={MAX_TOP}, got {top_n}")));
        }
        let per_submission = self.max_queries_per_search(top_n);
        let mut out = Vec::with_capacity(queries.len());
        for batch in queries.chunks(per_submission) {
            out.extend(self.search_batch(batch, top_n)?);
        }
        Ok(out)
    }

    fn search_batch(&self, queries: &[Query<'_>], top_n: usize) -> Result<Vec<Vec<Hit>>> {
        let gpu = &self.gpu;
        let (query_data, infos, excluded) = self.encode_queries(queries)?;
        let query_buf = init_buffer(gpu, "queries", bytemuck::cast_slice(&query_data));
        let search = self.record_scan(&query_buf, &infos, &excluded, top_n)?;
        let bytes = search.hits.size();
        let readback = gpu.readback_buffer(bytes);
        crate::gpu::submit(gpu, &search.dispatches, |enc| enc.copy_buffer_to_buffer(&search.hits, 0, &readback, 0, bytes));
        Ok(parse_hits(&gpu.read_f32(&readback, queries.len() * top_n * 2)?, top_n))
    }

    /// The most queries one search submission takes: as many as the
    /// candidates' binding and the grid allow (the plain scan's shape has the
    /// most slots of any pass 1, so the bound holds for every kernel).
    pub fn max_queries_per_search(&self, top_n: usize) -> usize {
        let invocations: usize = self.chunks.iter().map(|c| scan_shape(c.rows, false).0).sum();
        let limit = self.gpu.limits.max_storage_buffer_binding_size.min(self.gpu.limits.max_buffer_size) as usize;
        (limit / (invocations * top_n.max(1) * 8)).clamp(1, crate::gpu::MAX_WORKGROUPS_PER_DIM as usize)
    }

    /// Records the normalisation of `rows` descriptors that lie on the
    /// device (`descriptors`: rows of [`MapIndex::dim`] floats padded to
    /// whole vec4s, as the engine's pooling writes them) into a new query
    /// buffer, for [`MapIndex::record_search`].
    pub fn record_normalize(&self, descriptors: &wgpu::Buffer, rows: usize) -> Result<(Dispatch, wgpu::Buffer)> {
        let gpu = &self.gpu;
        let bytes = (rows * self.d4 * 16) as u64;
        if rows == 0 || rows > crate::gpu::MAX_WORKGROUPS_PER_DIM as usize || descriptors.size() < bytes {
            return Err(Error::Invalid(format!("{rows} descriptor rows to normalise in a {}-byte buffer", descriptors.size())));
        }
        let queries = gpu.storage("unit queries", bytes)?;
        let params = NormalizeParams { rows: rows as u32, d4: self.d4 as u32, _pad: [0; 2] };
        let uniform = gpu.uniform("normalize params", &params);
        let pipeline = &self.pipelines.normalize;
        let bind_group = crate::gpu::bind_buffers(gpu, pipeline, &[descriptors, &queries, &uniform]);
        Ok((Dispatch { pipeline: pipeline.clone(), bind_group, workgroups: [rows as u32, 1, 1] }, queries))
    }

    /// Records a search of `queries` unit descriptors already on the device
    /// (from [`MapIndex::record_normalize`]), no exclusions or scene labels:
    /// the top `top_n` per query stay on the device as (score, index) pairs
    /// for the caller's submission; [`parse_hits`] reads them back.
    pub fn record_search(&self, unit_queries: &wgpu::Buffer, queries: usize, top_n: usize) -> Result<RecordedSearch> {
        if top_n == 0 || top_n > MAX_TOP {
            return Err(Error::Invalid(format!("top N must be 1..={MAX_TOP}, got {top_n}")));
        }
        let most = self.max_queries_per_search(top_n);
        if queries == 0 || queries > most {
            return Err(Error::Invalid(format!("{queries} queries in one search; at most {most}")));
        }
        let infos = vec![QueryInfo { label: ANY_LABEL, exclude_offset: 0, exclude_count: 0, _pad: 0 }; queries];
        self.record_scan(unit_queries, &infos, &[NO_INDEX], top_n)
    }

    /// Pass 1 over every chunk and the merge, for `infos.len()` queries.
    fn record_scan(&self, query_buf: &wgpu::Buffer, infos: &[QueryInfo], excluded: &[u32], top_n: usize) -> Result<RecordedSearch> {
        let gpu = &self.gpu;
        let n_queries = infos.len();
        let info_buf = init_buffer(gpu, "query info", bytemuck::cast_slice(infos));
        let excluded_buf = init_buffer(gpu, "excluded", bytemuck::cast_slice(excluded));

        // Invocation slots per query: each chunk gets its own range.
        let kernel = self.scan_kernel(n_queries);
        let batched = kernel == ScanKernel::Batched;
        let plans: Vec<(usize, usize)> = self.chunks.iter().map(|c| scan_shape(c.rows, batched)).collect();
        let invocations: usize = plans.iter().map(|p| p.0).sum();
        let candidate_bytes = (n_queries * invocations * top_n * 8) as u64;
        let candidates = gpu.storage("candidates", candidate_bytes)?;
        let mut dispatches = Vec::new();
        let mut first_invocation = 0;
        for (chunk, &(count, rows_per_invocation)) in self.chunks.iter().zip(&plans) {
            let params = ScanParams {
                rows: chunk.rows as u32,
                first_row: chunk.first_row as u32,
                d4: self.d4 as u32,
                top_n: top_n as u32,
                rows_per_invocation: rows_per_invocation as u32,
                invocations: invocations as u32,
                first_invocation: first_invocation as u32,
                queries: n_queries as u32,
            };
            let uniform = gpu.uniform("scan params", &params);
            let (pipeline, workgroups) = match (&self.pipelines.subgroup_scans, kernel) {
                (Some((p, _)), ScanKernel::Batched) => (p, [count as u32, n_queries.div_ceil(BATCH_QUERIES) as u32, 1]),
                (Some((_, p)), ScanKernel::Split) => (p, [count as u32, n_queries as u32, 1]),
                _ => (&self.pipelines.scan, [count.div_ceil(SCAN_WORKGROUP) as u32, n_queries as u32, 1]),
            };
            let bind_group = crate::gpu::bind_buffers(
                gpu,
                pipeline,
                &[query_buf, &info_buf, &excluded_buf, &chunk.labels, &candidates, &uniform, &chunk.descriptors, &chunk.descriptors],
            );
            dispatches.push(Dispatch { pipeline: pipeline.clone(), bind_group, workgroups });
            first_invocation += count;
        }
        let hits = gpu.storage("top n", (n_queries * top_n * 8) as u64)?;
        let params = MergeParams { invocations: invocations as u32, top_n: top_n as u32, _pad: [0; 2] };
        let uniform = gpu.uniform("merge params", &params);
        let bind_group = crate::gpu::bind_buffers(gpu, &self.pipelines.merge, &[&candidates, &hits, &uniform]);
        dispatches.push(Dispatch { pipeline: self.pipelines.merge.clone(), bind_group, workgroups: [n_queries as u32, 1, 1] });
        Ok(RecordedSearch { dispatches, hits })
    }

    fn encode_queries(&self, queries: &[Query<'_>]) -> Result<(Vec<f32>, Vec<QueryInfo>, Vec<u32>)> {
        let mut data = Vec::with_capacity(queries.len() * self.d4 * 4);
        let mut infos = Vec::with_capacity(queries.len());
        let mut excluded = vec![NO_INDEX]; // never empty: a binding needs bytes
        for (i, q) in queries.iter().enumerate() {
            if q.descriptor.len() != self.dim {
                return Err(Error::Invalid(format!("query {i} has {} values, the map {}", q.descriptor.len(), self.dim)));
            }
            if q.scene == Some(ANY_LABEL) {
                return Err(Error::Invalid(format!("scene label {ANY_LABEL} is reserved")));
            }
            data.extend_from_slice(q.descriptor);
            data.resize(data.len() + self.d4 * 4 - self.dim, 0.0);
            infos.push(QueryInfo {
                label: q.scene.unwrap_or(ANY_LABEL),
                exclude_offset: excluded.len() as u32,
                exclude_count: q.exclude.len() as u32,
                _pad: 0,
            });
            excluded.extend_from_slice(q.exclude);
        }
        Ok((data, infos, excluded))
    }
}

/// (invocation slots, rows per slot) for a chunk of `rows`: one slot per
/// invocation of the plain scan, per subgroup of the batched one (whose
/// slots hold whole blocks of `BATCH_QUERIES` rows).
fn scan_shape(rows: usize, batched: bool) -> (usize, usize) {
    let mut per = rows.div_ceil(MAX_SCAN_INVOCATIONS).max(MIN_ROWS_PER_INVOCATION);
    if batched {
        per = per.next_multiple_of(BATCH_QUERIES);
    }
    (rows.div_ceil(per), per)
}

/// Rows padded to whole vec4s, as f32 or as packed f16 pairs.
fn encode_rows(rows: &[f32], dim: usize, d4: usize, precision: Precision) -> Vec<u8> {
    let mut out = Vec::with_capacity(rows.len() / dim * d4 * 16);
    for row in rows.chunks(dim) {
        let padded = row.iter().copied().chain(std::iter::repeat(0.0)).take(d4 * 4);
        match precision {
            Precision::F32 => padded.for_each(|v| out.extend_from_slice(&v.to_le_bytes())),
            Precision::F16 => padded.for_each(|v| out.extend_from_slice(&half::f16::from_f32(v).to_le_bytes())),
        }
    }
    out
}

fn init_buffer(gpu: &Gpu, label: &str, bytes: &[u8]) -> wgpu::Buffer {
    let mut contents = bytes.to_vec();
    contents.resize(contents.len().max(16).next_multiple_of(16), 0);
    gpu.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents: &contents, usage: wgpu::BufferUsages::STORAGE })
}
