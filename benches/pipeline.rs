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

/// Per-frame latency of the real-time API on a 224 x 224 crop of a photo
/// against a map of 1000 images, with the split by stage printed.
fn localizer(c: &mut Criterion) {
    use pairloc::data::map_file::{Map, MapEntry};
    use pairloc::localizer::{Localizer, LocalizerOptions, StageTimes};
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    let (backbone, head) = pairloc::nn::weights::load_model("synthetic:resnet34").unwrap();
    let mut map = Map::new(512, "bench", Default::default());
    let mut rng = SplitMix64(9);
    for i in 0..1000 {
        let mut f = || rng.next_signed_unit() as f64;
        let pose = Pose::new(Rot::from_euler_angles(f(), f(), f()), Vec3::new(f(), f(), f()) * 5.0);
        map.entries.push(MapEntry { path: format!("{i}.png").into(), scene: "s".into(), pose, descriptor: random(512, i) });
    }
    let mut loc = Localizer::new(gpu.clone(), &backbone, head.as_ref(), &map, LocalizerOptions::default()).unwrap();
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/images/coffee.png")).unwrap();
    let mut group = c.benchmark_group(format!("localizer per frame [{}]", gpu.info.name));
    group.sample_size(10).measurement_time(Duration::from_secs(10));
    let mut totals = StageTimes::default();
    let (mut decode, mut frames) = (Duration::ZERO, 0u32);
    group.bench_function("decode + localize (frames)", |b| {
        b.iter(|| {
            let t = std::time::Instant::now();
            let image = pairloc::nn::preprocess::decode(&bytes).unwrap();
            decode += t.elapsed();
            let r = loc.localize(&image).unwrap();
            totals.preprocess += r.times.preprocess;
            totals.encode += r.times.encode;
            totals.retrieve += r.times.retrieve;
            totals.head += r.times.head;
            totals.fuse += r.times.fuse;
            frames += 1;
        })
    });
    group.finish();
    let ms = |d: Duration| d.as_secs_f64() * 1e3 / frames.max(1) as f64;
    eprintln!(
        "localizer stages on {} (ms per frame, mean of {frames}): decode {:.2}, preprocess {:.2}, encode {:.2}, retrieve {:.2}, head {:.2}, fuse {:.3}",
        gpu.info.name,
        ms(decode),
        ms(totals.preprocess),
        ms(totals.encode),
        ms(totals.retrieve),
        ms(totals.head),
        ms(totals.fuse)
    );
}

criterion_group!(benches, retrieval, head, fusion, localizer);
criterion_main!(benches);
