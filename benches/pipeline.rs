//! Benchmarks of the stages after the backbone: retrieval at M = 10k, 100k
//! and 1M (queries/s and GB/s of map read), the head (per pair) and the
//! fusion (per query, CPU). The adapter is named in each group.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use pairloc::fusion::{fuse, FusionOptions, Neighbour};
use pairloc::geometry::{Pose, Rot, Vec3};
use pairloc::gpu::Gpu;
use pairloc::nn::head::{Head, HeadWeights};
use pairloc::nn::synthetic::{head_state_dict, SplitMix64};
use pairloc::retrieval::{MapIndex, Precision, Query};
use std::sync::Arc;
use std::time::Duration;

fn random(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = SplitMix64(seed);
    (0..len).map(|_| rng.next_signed_unit()).collect()
}

fn retrieval(c: &mut Criterion) {
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    let heap = gpu.limits.max_buffer_size;
    let mut group = c.benchmark_group(format!("retrieval top-5, 512-d [{}]", gpu.info.name));
    group.sample_size(10).measurement_time(Duration::from_secs(5)).warm_up_time(Duration::from_millis(500));
    for (rows, precision) in [(10_000, Precision::F32), (100_000, Precision::F32), (100_000, Precision::F16), (1_000_000, Precision::F16)] {
        // Generate in slices so that 1M rows never need 2 GB on the host twice.
        let map = random(rows * 512, 1);
        let index = match MapIndex::new(gpu.clone(), &map, 512, None, precision) {
            Ok(i) => i,
            Err(e) => {
                eprintln!("skipping {rows} rows {precision:?} (device heap {} MiB): {e}", heap >> 20);
                continue;
            }
        };
        drop(map);
        let q = random(512, 2);
        for batch in [1usize, 8] {
            let queries: Vec<Query> = (0..batch).map(|_| Query { descriptor: &q, exclude: &[], scene: None }).collect();
            // Throughput in bytes of map read: GB/s; queries/s = that / bytes per query.
            group.throughput(Throughput::Bytes(index.bytes_per_query() * batch as u64));
            group.bench_function(format!("M={rows} {precision:?} batch {batch} (map bytes)"), |b| b.iter(|| index.search(&queries, 5).unwrap()));
        }
    }
    group.finish();
}

fn head(c: &mut Criterion) {
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    let weights = HeadWeights::from_tensors(&head_state_dict(512, 1024, 1)).unwrap();
    let mut head = Head::new(gpu.clone(), &weights).unwrap();
    let mut group = c.benchmark_group(format!("head 1024-1024-7 [{}]", gpu.info.name));
    group.sample_size(20).measurement_time(Duration::from_secs(3));
    for pairs in [5usize, 40] {
        let rows = random(pairs * 1024, 3);
        group.throughput(Throughput::Elements(pairs as u64));
        group.bench_function(format!("{pairs} pairs (pairs)"), |b| b.iter(|| head.predict_raw(&rows, pairs).unwrap()));
    }
    group.finish();
}

fn fusion(c: &mut Criterion) {
    let mut rng = SplitMix64(4);
    let mut f = || rng.next_signed_unit() as f64;
    let query = Pose::new(Rot::from_euler_angles(f(), f(), f()), Vec3::new(f(), f(), f()));
    let neighbours: Vec<Neighbour> = (0..5)
        .map(|_| {
            let map = Pose::new(Rot::from_euler_angles(f(), f(), f()), query.center + Vec3::new(f(), f(), f()) * 2.0);
            let (dr, dt) = map.relative_to(&query);
            Neighbour { pose: map, relative_rotation: dr * Rot::from_euler_angles(0.05 * f(), 0.05 * f(), 0.0), relative_translation: dt }
        })
        .collect();
    let mut group = c.benchmark_group("fusion (CPU)");
    group.throughput(Throughput::Elements(1));
    group.bench_function("5 neighbours (queries)", |b| b.iter(|| fuse(&neighbours, &FusionOptions::default()).unwrap()));
    group.finish();
}

criterion_group!(benches, retrieval, head, fusion);
criterion_main!(benches);
