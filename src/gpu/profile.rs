//! Where a submission's device time goes, kernel by kernel: each recorded
//! launch in a compute pass of its own, between two timestamps (wgpu's
//! `TIMESTAMP_QUERY`, which lavapipe has), the times summed by the name
//! the caller gives each launch.
//!
//! For benchmarks and tools, never the hot path: a pass per launch adds a
//! barrier and two timestamp writes to each, so the sum exceeds the time
//! of the same launches in one pass by that overhead (on lavapipe every
//! dispatch already waits for its threads, so it is small there).

use super::{Gpu, Launch};
use crate::error::{Error, Result};

/// Timestamps one query set may hold (wgpu's `QUERY_SET_MAX_QUERIES`).
const MAX_QUERIES: usize = 4096;

/// The device time of the launches of one name.
#[derive(Clone, Debug, PartialEq)]
pub struct KernelTime {
    pub name: &'static str,
    /// Launches of this name.
    pub launches: usize,
    /// Their device time together, milliseconds.
    pub ms: f64,
}

/// Whether [`profile`] can run on this device.
pub fn can_profile(gpu: &Gpu) -> bool {
    gpu.device.features().contains(wgpu::Features::TIMESTAMP_QUERY)
}

/// Runs `launches` in one submission, each in its own pass, and returns
/// the device time by name, in the order the names first appear.
/// `before` records into the encoder ahead of the passes (clearing
/// counters that the launches append to, say).
pub fn profile(gpu: &Gpu, launches: &[(&'static str, &Launch)], before: impl FnOnce(&mut wgpu::CommandEncoder)) -> Result<Vec<KernelTime>> {
    if !can_profile(gpu) {
        return Err(Error::Gpu(format!("{} has no timestamp queries (wgpu's TIMESTAMP_QUERY): kernels cannot be timed apart there", gpu.info.name)));
    }
    let queries = 2 * launches.len();
    if queries == 0 {
        return Ok(Vec::new());
    }
    if queries > MAX_QUERIES {
        return Err(Error::Invalid(format!("{} launches to profile; one query set times at most {}", launches.len(), MAX_QUERIES / 2)));
    }
    let set = gpu.device.create_query_set(&wgpu::QuerySetDescriptor { label: Some("profile"), ty: wgpu::QueryType::Timestamp, count: queries as u32 });
    let bytes = 8 * queries as u64;
    let resolved = gpu.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("profile timestamps"),
        size: bytes,
        usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    });
    let readback = gpu.readback_buffer(bytes);
    let mut encoder = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("profile") });
    before(&mut encoder);
    for (i, (name, launch)) in launches.iter().enumerate() {
        let timestamps = wgpu::ComputePassTimestampWrites {
            query_set: &set,
            beginning_of_pass_write_index: Some(2 * i as u32),
            end_of_pass_write_index: Some(2 * i as u32 + 1),
        };
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(name), timestamp_writes: Some(timestamps) });
        launch.record(&mut pass);
    }
    encoder.resolve_query_set(&set, 0..queries as u32, &resolved, 0);
    encoder.copy_buffer_to_buffer(&resolved, 0, &readback, 0, bytes);
    gpu.queue.submit([encoder.finish()]);
    let words = gpu.read_f32(&readback, 2 * queries)?;
    let ticks: Vec<u64> = words.chunks_exact(2).map(|w| w[0].to_bits() as u64 | (w[1].to_bits() as u64) << 32).collect();
    let ns_per_tick = gpu.queue.get_timestamp_period() as f64;
    let mut times: Vec<KernelTime> = Vec::new();
    for (i, (name, _)) in launches.iter().enumerate() {
        // A clock that steps back (a driver's bug) counts as zero, not as
        // a wrapped-around eternity.
        let ms = ticks[2 * i + 1].saturating_sub(ticks[2 * i]) as f64 * ns_per_tick * 1e-6;
        match times.iter_mut().find(|t| t.name == *name) {
            Some(t) => {
                t.launches += 1;
                t.ms += ms;
            }
            None => times.push(KernelTime { name, launches: 1, ms }),
        }
    }
    Ok(times)
}
