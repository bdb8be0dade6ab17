//! Benchmarks of the stages after the backbone: retrieval at M = 10k, 100k
//! and 1M (queries/s and GB/s of map read), the head (per pair), feature
//! matching (per pair, GPU beside kornia's CPU matcher in the same run),
//! SIFT and two-view RANSAC (per image / pair, CPU), the fusion and the
//! multi-view solve (per query, CPU). The adapter is named in each group.
//! Titles are kept short enough for criterion to keep whole (common/).
//! Retrieval's throughput is the map's bytes read per query; matching
//! runs the ratio test (0.8) and the mutual check, a benchmark's pairs in
//! one submission, kornia's CPU matcher on 2 threads beside it; a frame's
//! time includes decoding its PNG, and the hybrid frame's RANSAC runs on
//! the CPU.

mod common;

use common::{longest, Group};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use pairloc::fusion::{fuse, FusionOptions, Neighbour};
use pairloc::geometry::{Pose, Rot, Vec3};
use pairloc::gpu::Gpu;
use pairloc::nn::head::Head;
use pairloc::nn::head_weights::HeadWeights;
use pairloc::nn::synthetic::head_state_dict;
use pairloc::rng::SplitMix64;
use pairloc::localizer::{Localizer, StageTimes};
use pairloc::retrieval::{MapIndex, Precision, Query};
use std::sync::Arc;
use std::time::Duration;

/// A file of the repository: in the checkout this binary was built from,
/// else in one at the current folder (the benches run away from their
/// build: scripts/gpu-bundle.sh's, on a GPU machine with a copy of the
/// repository).
fn checkout_file(path: &str) -> String {
    let built_from = format!("{}/{path}", env!("CARGO_MANIFEST_DIR"));
    if std::path::Path::new(&built_from).exists() {
        built_from
    } else {
        path.to_string()
    }
}

fn random(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = SplitMix64(seed);
    (0..len).map(|_| rng.next_signed_unit()).collect()
}

fn retrieval(c: &mut Criterion) {
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    let heap = gpu.limits.max_buffer_size;
    let name = Group::new("retrieval top-5, 512-d", &gpu);
    let mut group = c.benchmark_group(&name.name);
    group.sample_size(10).measurement_time(Duration::from_secs(5)).warm_up_time(Duration::from_millis(500));
    for (rows, precision) in [(10_000, Precision::F32), (100_000, Precision::F32), (100_000, Precision::F16), (1_000_000, Precision::F16)] {
        let map = random(rows * 512, 1);
        let mut index = match MapIndex::new(gpu.clone(), &map, 512, None, precision) {
            Ok(i) => i,
            Err(e) => {
                eprintln!("skipping {rows} rows {precision:?} (device heap {} MiB): {e}", heap >> 20);
                continue;
            }
        };
        drop(map);
        let qs: Vec<Vec<f32>> = (0..8).map(|i| random(512, 2 + i)).collect();
        for batch in [1usize, 8] {
            let queries: Vec<Query> = qs[..batch].iter().map(|q| Query { descriptor: q, exclude: &[], scene: None }).collect();
            // Throughput in bytes of map read per query: GB/s; queries/s =
            // that / bytes per query. The plain pass 1 beside the subgroup one.
            for subgroups in [false, true] {
                index.use_subgroup_scans(subgroups);
                let kernel = format!("{:?}", index.scan_kernel(batch)).to_lowercase();
                group.throughput(Throughput::Bytes(index.bytes_per_query() * batch as u64));
                group.bench_function(name.title(format!("M={rows} {precision:?} batch {batch} {kernel}")), |b| b.iter(|| index.search(&queries, 5).unwrap()));
            }
        }
    }
    group.finish();
    copy_bandwidth(c, &gpu);
}

/// The adapter's memory bandwidth as a copy kernel measures it (bytes read
/// plus written), the yardstick for the retrieval scan's map reads.
fn copy_bandwidth(c: &mut Criterion, gpu: &Arc<Gpu>) {
    const COPY_WORKGROUP: u32 = 64;
    let bytes = gpu.limits.max_storage_buffer_binding_size.min(128 << 20);
    let source = pairloc::gpu::wgsl::assemble(&[("COPY_WORKGROUP", COPY_WORKGROUP)], &[include_str!("../shaders/copy.wgsl")]);
    let module = gpu.shader("copy.wgsl", &source);
    let pipeline = gpu.pipeline(&module, "copy");
    let src = gpu.storage_init("copy src", &random((bytes / 4) as usize, 4)).unwrap();
    let dst = gpu.storage("copy dst", bytes).unwrap();
    let bind_group = pairloc::gpu::bind_buffers(gpu, &pipeline, &[&src, &dst]);
    let (y, z) = pairloc::gpu::split_blocks(((bytes / 16) as u32).div_ceil(COPY_WORKGROUP));
    let dispatch = pairloc::gpu::Dispatch { pipeline, bind_group, workgroups: [y, z, 1] };
    let name = Group::new("copy kernel", &gpu);
    let mut group = c.benchmark_group(&name.name);
    group.sample_size(10).measurement_time(Duration::from_secs(3));
    group.throughput(Throughput::Bytes(2 * bytes));
    group.bench_function(name.title(format!("{} MiB read + written (bytes)", bytes >> 20)), |b| {
        b.iter(|| {
            pairloc::gpu::submit(gpu, std::slice::from_ref(&dispatch), |_| {});
            gpu.wait().unwrap();
        })
    });
    group.finish();
}

fn head(c: &mut Criterion) {
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    let weights = HeadWeights::from_tensors(&head_state_dict(512, 1024, 1)).unwrap();
    let mut head = Head::new(gpu.clone(), &weights).unwrap();
    let name = Group::new("head 1024-1024-7", &gpu);
    let mut group = c.benchmark_group(&name.name);
    group.sample_size(20).measurement_time(Duration::from_secs(3));
    for pairs in [5usize, 40] {
        let rows = random(pairs * 1024, 3);
        group.throughput(Throughput::Elements(pairs as u64));
        group.bench_function(name.title(format!("{pairs} pairs (pairs)")), |b| b.iter(|| head.predict_raw(&rows, pairs).unwrap()));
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
    // The multi-view solve beside it: 10 map images of 150 inlier matches
    // each (a verified candidate's typical count), 0.5 px noise, 10 % wrong.
    use pairloc::multiview::{solve, Correspondence, SolveOptions, View};
    let see = |p: &Pose, x: &Vec3| {
        let c = p.rotation.inverse() * (x - p.center);
        (c.z > 0.1).then(|| [c.x / c.z, c.y / c.z])
    };
    let mut rng = SplitMix64(8);
    let views: Vec<View> = (0..10)
        .map(|_| {
            let mut f = || rng.next_signed_unit() as f64;
            let pose = Pose::new(query.rotation * Rot::from_euler_angles(0.1 * f(), 0.1 * f(), 0.1 * f()), query.center + query.rotation * Vec3::new(f(), f(), f()) * 0.5);
            let mut matches = Vec::new();
            while matches.len() < 150 {
                let depth = 2.0 + 3.0 * (f() + 1.0);
                let x = query.rotation * Vec3::new(f() * 0.5 * depth, f() * 0.4 * depth, depth) + query.center;
                if let (Some(mut a), Some(mut b)) = (see(&pose, &x), see(&query, &x)) {
                    if matches.len() % 10 == 0 {
                        b = [f() * 0.6, f() * 0.45];
                    }
                    for v in a.iter_mut().chain(b.iter_mut()) {
                        *v += 0.5 / 525.0 * f();
                    }
                    matches.push(Correspondence { map: a, query: b });
                }
            }
            View { pose, matches }
        })
        .collect();
    group.bench_function("multi-view solve, 10 map images x 150 matches (queries)", |b| {
        b.iter(|| solve(&views, query.rotation, None, 525.0, &SolveOptions::default()).unwrap())
    });
    group.finish();
}

/// Map images in the real-time benchmark (random unit descriptors and
/// poses: retrieval and fusion cost what a real map of this size costs).
const LOCALIZER_MAP_IMAGES: usize = 10_000;

/// Per-frame latency of the real-time API (decode of a photo included),
/// the GPU-resident path and the staged one, against a map of
/// `LOCALIZER_MAP_IMAGES`, with the split by stage printed.
fn localizer(c: &mut Criterion) {
    use pairloc::data::map_file::{Map, MapEntry};
    use pairloc::localizer::{LocalizerOptions, RelPoseMode};
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    // The bundled model, as an app would ship it.
    let model = pairloc::nn::model::Model::load(&checkout_file("models/pairloc-synth-r18.safetensors")).unwrap();
    let mut map = Map::new(512, &model.fingerprint, model.preprocess_or(None, None));
    let mut rng = SplitMix64(9);
    for i in 0..LOCALIZER_MAP_IMAGES {
        let mut f = || rng.next_signed_unit() as f64;
        let pose = Pose::new(Rot::from_euler_angles(f(), f(), f()), Vec3::new(f(), f(), f()) * 5.0);
        map.entries.push(MapEntry { path: format!("{i}.png").into(), scene: "s".into(), pose, descriptor: random(512, i as u64) });
    }
    let bytes = std::fs::read(&checkout_file("tests/fixtures/images/coffee.png")).unwrap();
    let name = Group::new(&format!("learned frame, {LOCALIZER_MAP_IMAGES}-image map"), &gpu);
    let mut group = c.benchmark_group(&name.name);
    group.sample_size(10).measurement_time(Duration::from_secs(10));
    for (resident, path) in [(true, "GPU-resident"), (false, "staged")] {
        let options = LocalizerOptions { relpose: Some(RelPoseMode::Learned), gpu_resident: resident, ..LocalizerOptions::default() };
        let mut loc = Localizer::new(gpu.clone(), &model.backbone, model.head.as_ref(), &map, options).unwrap();
        let label = format!("learned, {path}, on {}", gpu.info.name);
        time_frames(&mut group, &name.title(format!("{path} path")), &mut loc, std::slice::from_ref(&bytes), &label);
    }
    group.finish();
}

/// Criterion timing of `loc` on encoded `frames` (cycled), decode
/// included, then the mean per stage on stderr under `label` (where any
/// frame ran).
fn time_frames(group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>, name: &str, loc: &mut Localizer, frames: &[Vec<u8>], label: &str) {
    let mut totals = StageTimes::default();
    let (mut decode, mut count) = (Duration::ZERO, 0usize);
    group.bench_function(name, |b| {
        b.iter(|| {
            let t = std::time::Instant::now();
            let image = pairloc::nn::preprocess::decode(&frames[count % frames.len()]).unwrap();
            decode += t.elapsed();
            totals += loc.localize(&image).unwrap().times;
            count += 1;
        })
    });
    // A filter that left this benchmark out ran no frame: nothing to report.
    if count == 0 {
        return;
    }
    let ms = |d: Duration| d.as_secs_f64() * 1e3 / count as f64;
    let stages: Vec<String> = totals.stages().iter().map(|(name, t)| format!("{name} {:.2}", ms(*t))).collect();
    eprintln!("localizer stages, {label} (ms per frame, mean of {count}): decode {:.2}, {}", ms(decode), stages.join(", "));
}

/// `n` random RootSIFT-like descriptors (sparse histograms, as u8).
fn random_features(n: usize, seed: u64) -> pairloc::features::Features {
    let mut rng = SplitMix64(seed);
    let mut descriptors = Vec::with_capacity(n * 128);
    for _ in 0..n {
        let raw: Vec<f32> = (0..128).map(|_| if rng.next_u64().is_multiple_of(3) { (rng.next_u64() % 1000) as f32 } else { 0.0 }).collect();
        descriptors.extend(pairloc::features::root_sift_u8(&raw));
    }
    pairloc::features::Features { width: 640, height: 480, keypoints: vec![[0.0, 0.0]; n], descriptors }
}

/// A neighbouring image's features: noisy copies (each byte +-3) of the
/// first 60 % of `query`'s rows, as a frame next to it shares them (most
/// of its rows pass the ratio test, so the mutual check has work), the
/// rest random.
fn neighbour_features(query: &pairloc::features::Features, seed: u64) -> pairloc::features::Features {
    let n = query.len();
    let mut out = random_features(n, seed);
    let mut rng = SplitMix64(seed ^ 0x5eed);
    for (byte, &q) in out.descriptors.iter_mut().zip(&query.descriptors).take(n * 6 / 10 * 128) {
        *byte = (q as i32 + (rng.next_u64() % 7) as i32 - 3).clamp(0, 255) as u8;
    }
    out
}

/// The matching kernel as a title names it: the subgroup kernel with its tile.
fn kernel_label(matcher: &pairloc::matching::Matcher) -> String {
    match matcher.kernel() {
        pairloc::matching::MatchKernel::Subgroup => format!("subgroup {}", matcher.subgroup_tile()),
        kernel => format!("{kernel:?}").to_lowercase(),
    }
}

fn matching(c: &mut Criterion) {
    use pairloc::matching::store::{CallSet, Placed};
    use pairloc::matching::{MatchKernel, MatchOptions, Matcher};
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    let mut matcher = Matcher::new(gpu.clone());
    let name = Group::new("matching", &gpu);
    let mut group = c.benchmark_group(&name.name);
    group.sample_size(10).measurement_time(Duration::from_secs(5)).warm_up_time(Duration::from_millis(500));
    for keypoints in [512usize, 1024, 2048] {
        let query = random_features(keypoints, 1);
        let maps: Vec<_> = (0..5).map(|i| random_features(keypoints, 10 + i)).collect();
        let mut sets = vec![&query];
        sets.extend(maps.iter());
        // Each kernel the adapter runs, in the same run.
        for subgroup in [true, false] {
            matcher.use_subgroup_kernel(subgroup);
            if subgroup && matcher.kernel() != MatchKernel::Subgroup {
                continue;
            }
            for pairs in [1usize, 5] {
                let list: Vec<(usize, usize)> = (1..=pairs).map(|m| (m, 0)).collect();
                group.throughput(Throughput::Elements(pairs as u64));
                group.bench_function(name.title(format!("GPU {}, {keypoints} kp, {pairs} {}", kernel_label(&matcher), if pairs == 1 { "pair" } else { "pairs" })), |b| {
                    b.iter(|| matcher.match_pairs(&sets, &list, &MatchOptions::default()).unwrap())
                });
            }
            // 5 neighbouring images, where the mutual check has most rows
            // to check (the reverse keys' cost shows).
            if keypoints == 1024 {
                let neighbours: Vec<_> = (0..5).map(|i| neighbour_features(&query, 20 + i)).collect();
                let mut near = vec![&query];
                near.extend(neighbours.iter());
                let list: Vec<(usize, usize)> = (1..=5).map(|m| (0, m)).collect();
                group.throughput(Throughput::Elements(5));
                group.bench_function(name.title(format!("GPU {}, {keypoints} kp, 5 near pairs", kernel_label(&matcher))), |b| {
                    b.iter(|| matcher.match_pairs(&near, &list, &MatchOptions::default()).unwrap())
                });
            }
            // The 5 pairs with the map's sets kept on the device
            // (matching::store), as the verifier's rounds run: only the query crosses.
            let mut store = matcher.kept_sets::<usize, pairloc::features::Features>(maps.len(), keypoints).unwrap().expect("5 sets fit");
            let keys: Vec<usize> = (0..maps.len()).collect();
            let placed = store.admit(&matcher, &keys, |&i| Ok(Some(maps[i].clone()))).unwrap();
            let mut call = vec![CallSet::Fresh(&query)];
            call.extend(placed.iter().map(|p| match p {
                Placed::Kept(slot) => CallSet::Kept(*slot),
                _ => panic!("5 sets in 5 slots"),
            }));
            let list: Vec<(usize, usize)> = (1..=maps.len()).map(|m| (m, 0)).collect();
            group.throughput(Throughput::Elements(list.len() as u64));
            group.bench_function(name.title(format!("GPU {}, {keypoints} kp, {} pairs, sets kept", kernel_label(&matcher), list.len())), |b| {
                b.iter(|| pairloc::gpu::block_on(matcher.match_kept_async(&mut store, &call, &list, &MatchOptions::default())).unwrap())
            });
        }
        // kornia's brute-force f32 matcher on the dequantised descriptors.
        let f32s = |f: &pairloc::features::Features| f.descriptors.iter().map(|&v| pairloc::features::dequantize(v)).collect::<Vec<f32>>();
        let (q, m) = (f32s(&query), f32s(&maps[0]));
        group.throughput(Throughput::Elements(1));
        group.bench_function(name.title(format!("CPU kornia, {keypoints} kp, 1 pair")), |b| {
            b.iter(|| kornia_imgproc::features::sift_match_descriptors(&m, keypoints, &q, keypoints, 0.8, true))
        });
    }
    group.finish();
}

fn sift_and_ransac(c: &mut Criterion) {
    use pairloc::features::{Backend, Extractor, FeatureOptions, Gray};
    use pairloc::geometry::camera::Intrinsics;
    use pairloc::geometry::twoview::{Solver, TwoView, TwoViewOptions};
    // A photo at 640x480 (the fixture resized), the size of 7-Scenes frames.
    let photo = image::open(&checkout_file("tests/fixtures/images/coffee.png")).unwrap().to_rgb8();
    let photo = image::imageops::resize(&photo, 640, 480, image::imageops::FilterType::Triangle);
    let gray = Gray::from_rgb(&pairloc::nn::preprocess::Rgb8 { width: 640, height: 480, pixels: photo.into_raw() });
    // SIFT on the engine's device beside kornia-imgproc's on the CPU, in one run.
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    let name = Group::new(&format!("SIFT {}x{} cap 1024", gray.width, gray.height), &gpu);
    let mut group = c.benchmark_group(&name.name);
    group.sample_size(10).measurement_time(Duration::from_secs(5));
    for (backend, label) in [(Backend::Gpu, "gpu (WGSL)"), (Backend::Cpu, "cpu (kornia-imgproc, 2 threads)")] {
        let mut extractor = Extractor::new(FeatureOptions { backend, ..FeatureOptions::default() }, &gpu);
        group.bench_function(name.title(label.to_string()), |b| b.iter(|| extractor.extract(&gray).unwrap()));
    }
    group.finish();
    // Where the kernels' time goes (each launch timed apart by timestamp
    // queries; the median of 7 images per kernel).
    if pairloc::gpu::profile::can_profile(&gpu) {
        let mut sift = pairloc::features::gpu::GpuSift::new(gpu.clone(), FeatureOptions::default());
        let runs: Vec<_> = (0..7).map(|_| sift.profile(&gray.pixels, gray.width, gray.height).unwrap()).collect();
        let median = |name: &str| {
            let mut ms: Vec<f64> = runs.iter().map(|r| r.iter().filter(|t| t.name == name).map(|t| t.ms).sum()).collect();
            ms.sort_by(f64::total_cmp);
            ms[ms.len() / 2]
        };
        let kernels: Vec<String> = runs[0].iter().map(|t| format!("{} {:.1} ({} launches)", t.name, median(t.name), t.launches)).collect();
        let total: f64 = runs[0].iter().map(|t| median(t.name)).sum();
        println!("SIFT kernels on {} (device ms per {}x{} image, median of 7): {}; sum {total:.1}", gpu.info.name, gray.width, gray.height, kernels.join(", "));
    }
    let mut group = c.benchmark_group("two-view RANSAC [CPU]");
    group.sample_size(10).measurement_time(Duration::from_secs(5));
    // 300 exact correspondences of a random scene, a fifth of them wrong.
    let k = Intrinsics { fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 };
    let mut rng = SplitMix64(5);
    let mut u = || rng.uniform();
    let (map, query) = (Pose::new(Rot::identity(), Vec3::zeros()), Pose::new(Rot::from_euler_angles(0.05, 0.2, -0.1), Vec3::new(0.4, 0.05, 0.1)));
    let (mut a, mut b) = (Vec::new(), Vec::new());
    while a.len() < 300 {
        let x = Vec3::new((u() - 0.5) * 4.0, (u() - 0.5) * 3.0, 2.0 + 4.0 * u());
        if let (Some(p), Some(q)) = (k.project(&map, &x), k.project(&query, &x)) {
            a.push([p.0, p.1]);
            b.push(if a.len() % 5 == 0 { [640.0 * u(), 480.0 * u()] } else { [q.0, q.1] });
        }
    }
    // The minimal solvers alone, on 64 five-point samples of those
    // correspondences (the exact ones; normalised coordinates): what every
    // RANSAC draw pays before it scores a match.
    let normalised = |p: &[f64; 2]| [(p[0] - k.cx) / k.fx, (p[1] - k.cy) / k.fy];
    let samples: Vec<([[f64; 2]; 5], [[f64; 2]; 5])> = (0..64)
        .map(|s| {
            let pick: [usize; 5] = std::array::from_fn(|j| (s * 37 + j * 61) % 300 / 5 * 5 + 1 + j % 4);
            (pick.map(|i| normalised(&a[i])), pick.map(|i| normalised(&b[i])))
        })
        .collect();
    group.bench_function("5-point minimal solver, 64 samples, pure Rust", |bench| {
        bench.iter(|| samples.iter().map(|(p, q)| pairloc::geometry::epipolar::five_point::essential_matrices(p, q).len()).sum::<usize>())
    });
    let kornia_samples: Vec<_> = samples.iter().map(|(p, q)| (p.map(|v| kornia_algebra::Vec2F64::new(v[0], v[1])), q.map(|v| kornia_algebra::Vec2F64::new(v[0], v[1])))).collect();
    group.bench_function("5-point minimal solver, 64 samples, kornia-3d", |bench| {
        bench.iter(|| kornia_samples.iter().map(|(p, q)| kornia_3d::pose::essential_5pt(p, q).len()).sum::<usize>())
    });
    // kornia-3d's solver (native) beside the pure-Rust one (the browser's).
    for (which, label) in [(Solver::Kornia, "kornia-3d"), (Solver::PureRust, "pure Rust")] {
        let solver = TwoView::new(TwoViewOptions { solver: which, ..Default::default() });
        group.bench_function(format!("5-point RANSAC + LM, 300 matches (20 % wrong), {label}"), |bench| bench.iter(|| solver.estimate(&a, &b, &k, &k).unwrap()));
    }
    // What a hybrid frame's pairs look like (a trace of 1 260 of them):
    // tens of matches, most of them wrong (here 24 of 60 right), so the adaptive stop draws
    // hundreds of samples.
    let (few_a, few_b): (Vec<[f64; 2]>, Vec<[f64; 2]>) = a.iter().zip(&b).take(60).enumerate().map(|(i, (p, q))| (*p, if i % 2 == 0 { [640.0 * u(), 480.0 * u()] } else { *q })).unzip();
    for (which, label) in [(Solver::Kornia, "kornia-3d"), (Solver::PureRust, "pure Rust")] {
        let solver = TwoView::new(TwoViewOptions { solver: which, ..Default::default() });
        group.bench_function(format!("5-point RANSAC + LM, 60 matches (60 % wrong), {label}"), |bench| bench.iter(|| solver.estimate(&few_a, &few_b, &k, &k).unwrap()));
    }
    group.finish();
}

/// The `Localizer` per 640x480 frame in hybrid mode, per stage: one
/// rendered room (`pairloc synth`, 16 walks x 6 frames mapped with their
/// features, one walk of 6 queried), the bundled model, 5 neighbours fused
/// and every verified pair's matches solved, of up to `candidates`
/// verified in rounds of 10.
fn geometric_localizer(c: &mut Criterion) {
    use pairloc::data::feature_file::{self, FeatureFile};
    use pairloc::data::seven_scenes::{self, Split};
    use pairloc::features::{Backend, FeatureOptions};
    use pairloc::localizer::LocalizerOptions;
    let model = checkout_file("models/pairloc-synth-r18.safetensors");
    let gpu = Arc::new(Gpu::new(None).expect("Vulkan adapter"));
    let dir = std::env::temp_dir().join(format!("pairloc-bench-geometric-{}", std::process::id()));
    let synth = pairloc::synth::SynthOptions { rooms: 1, frames: 102, width: 640, height: 480, train_sequences: 16, test_sequences: 1, ..Default::default() };
    pairloc::synth::generate(&gpu, &dir, &synth, |_, _| {}).unwrap();
    let model = pairloc::nn::model::Model::load(&model).unwrap();
    let train = seven_scenes::read(&dir, Split::Train).unwrap();
    let t = std::time::Instant::now();
    let map = pairloc::mapping::build_map(gpu.clone(), &model, model.preprocess_or(None, None), &train, &dir, 8, pairloc::batch::OnBadImage::Fail, &mut |_, _| {}).unwrap();
    let (backbone, head) = (&model.backbone, model.head.as_ref());
    let encode = t.elapsed();
    // The map's features with both SIFT backends (the default's are kept).
    let default_sift = FeatureOptions::default().backend.resolve();
    let mut records = Vec::new();
    let mut rates = Vec::new();
    for backend in [Backend::Gpu, Backend::Cpu] {
        let t = std::time::Instant::now();
        let options = FeatureOptions { backend, ..FeatureOptions::default() };
        let made = pairloc::mapping::extract_features(&gpu, &map, &train, &dir, None, options, &|_| false, &mut |_, _| {}).unwrap();
        rates.push(format!("features ({} SIFT) {:.1} images/s", backend.name(), train.len() as f64 / t.elapsed().as_secs_f64()));
        if backend == default_sift {
            records = made;
        }
    }
    let path = dir.join("m.features");
    feature_file::write(&path, None, &records).unwrap();
    eprintln!("map build of {} 640x480 images on {}: encode {:.1} images/s, {}", train.len(), gpu.info.name, train.len() as f64 / encode.as_secs_f64(), rates.join(", "));
    let queries: Vec<_> = seven_scenes::read(&dir, Split::Test).unwrap().iter().map(|q| std::fs::read(&q.path).unwrap()).collect();
    for candidates in [5usize, 10, 30] {
        let mut options = LocalizerOptions::default();
        options.geometry.candidates = candidates;
        let file = FeatureFile::open(&path).unwrap();
        let mut loc = Localizer::new(gpu.clone(), backbone, head, &map, options).unwrap().with_features(file).unwrap();
        let name = Group::with_detail("hybrid frame 640x480", &gpu, "; SIFT ", default_sift.name(), longest([Backend::Gpu, Backend::Cpu].map(Backend::name)));
        let mut group = c.benchmark_group(&name.name);
        group.sample_size(10).measurement_time(Duration::from_secs(20));
        time_frames(&mut group, &name.title(format!("{candidates} candidates")), &mut loc, &queries, &format!("hybrid, {candidates} candidates, on {}", gpu.info.name));
        group.finish();
    }
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, retrieval, head, matching, sift_and_ransac, fusion, localizer, geometric_localizer);
criterion_main!(benches);
