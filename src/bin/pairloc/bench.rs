//! `pairloc bench`: warm-up, then timed forwards of the descriptor network;
//! with `--localize`, timed frames of the whole `Localizer` on a large map;
//! with `--localize --relpose geometric|hybrid`, on a rendered room mapped
//! with its local features.

use crate::DeviceArgs;
use clap::Args;
use pairloc::batch::OnBadImage;
use pairloc::data::feature_file::{self, FeatureFile};
use pairloc::data::map_file::{Map, MapEntry};
use pairloc::data::seven_scenes::{self, Split};
use pairloc::features::FeatureOptions;
use pairloc::geometry::{Pose, Rot, Vec3};
use pairloc::localizer::{Localizer, LocalizerOptions, RelPoseMode, StageTimes};
use pairloc::nn::head_weights::HeadWeights;
use pairloc::nn::model::{load_backbone, Model};
use pairloc::nn::resnet::Engine;
use pairloc::rng::SplitMix64;
use pairloc::{Error, Result};
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct BenchArgs {
    /// Weights (safetensors), or `synthetic:resnet34[:SEED]` [default:
    /// synthetic:resnet34; with --localize, the bundled model].
    #[arg(long)]
    pub weights: Option<String>,
    /// Input height and width.
    #[arg(long, default_value_t = 224)]
    pub size: usize,
    /// Images per forward.
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Timed forwards.
    #[arg(long, default_value_t = 20)]
    pub iters: usize,
    /// Untimed forwards first.
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// Time whole frames of the real-time `Localizer` instead (learned
    /// relative poses; --weights then defaults to the bundled model):
    /// decode, preprocess, encode, retrieve, head, fuse per frame, p50 and
    /// p95, on a map of --map-size images, --iters frames.
    #[arg(long)]
    pub localize: bool,
    /// Map images for --localize (random unit descriptors and poses: the
    /// retrieval and fusion cost is that of a real map of this size).
    #[arg(long, default_value_t = 10_000)]
    pub map_size: usize,
    /// Relative poses for --localize: learned (on the random map), or
    /// geometric or hybrid: then a rendered room of 640x480 frames, mapped
    /// from four walks (every 4th frame) with local features, its fifth
    /// walk the timed frames, at the default candidate count; the map's
    /// and the query's SIFT as `--sift` says.
    #[arg(long, default_value = "learned")]
    pub relpose: String,
    /// Map images retrieved and verified at most per frame with --relpose
    /// geometric|hybrid (as `localize --candidates`): the frame's latency
    /// against its accuracy, both printed.
    #[arg(long, default_value_t = pairloc::relpose::GeometryOptions::default().candidates)]
    pub candidates: usize,
    // The map's and the timed frames' SIFT, with --relpose geometric|hybrid.
    #[command(flatten)]
    pub sift: crate::SiftArgs,
    #[command(flatten)]
    pub two_view: crate::TwoViewArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
}

pub fn run(args: &BenchArgs) -> Result<()> {
    if args.localize {
        return match RelPoseMode::parse(&args.relpose) {
            Some(RelPoseMode::Learned) => localize(args),
            Some(mode) => localize_geometric(args, mode),
            None => Err(Error::Invalid(format!("--relpose must be learned, geometric or hybrid, not {:?}", args.relpose))),
        };
    }
    let start = Instant::now();
    let spec = args.weights.as_deref().unwrap_or("synthetic:resnet34");
    let weights = load_backbone(spec)?;
    let gpu = args.device.open()?;
    let mut engine = Engine::new(gpu, &weights)?;
    let (n, s) = (args.batch.max(1), args.size);
    let input: Vec<f32> = (0..n * 3 * s * s).map(|i| ((i % 97) as f32 / 48.0) - 1.0).collect();
    let first = Instant::now();
    engine.embed_nchw(&input, n, s, s)?;
    let first_ms = first.elapsed().as_secs_f64() * 1e3;
    let to_first_ms = start.elapsed().as_secs_f64() * 1e3;
    for _ in 0..args.warmup {
        engine.embed_nchw(&input, n, s, s)?;
    }
    let mut ms: Vec<f64> = (0..args.iters.max(1))
        .map(|_| {
            let t = Instant::now();
            engine.embed_nchw(&input, n, s, s).map(|_| t.elapsed().as_secs_f64() * 1e3 / n as f64)
        })
        .collect::<Result<_>>()?;
    ms.sort_by(f64::total_cmp);
    let median = ms[ms.len() / 2];
    let gflop = 2.0 * engine.macs_per_image(s, s)? as f64 / 1e9;
    println!("adapter:          {}", engine.gpu().info.name);
    println!("conv kernel:      {}", engine.gpu().conv_variant.describe(engine.gpu().subgroup_pixels));
    println!("input:            {n} x 3 x {s} x {s} ({spec} blocks {:?})", weights.block_counts());
    println!("first forward:    {first_ms:.1} ms ({to_first_ms:.1} ms from start, weights and pipelines included)");
    println!("ms per image:     median {median:.2}, min {:.2}, max {:.2} ({} forwards)", ms[0], ms[ms.len() - 1], ms.len());
    println!("images/s:         {:.2}", 1e3 / median);
    println!("GFLOP/s:          {:.2} ({gflop:.2} GFLOP per image)", gflop / (median / 1e3));
    Ok(())
}

/// `--localize`'s weights: `--weights`, else the bundled model.
fn localize_weights(args: &BenchArgs) -> Result<String> {
    match &args.weights {
        Some(w) => Ok(w.clone()),
        None => crate::demo::bundled_model(),
    }
}

/// One frame through `localizer`, its decode timed as a camera's would be.
fn timed_frame(localizer: &mut Localizer, path: &std::path::Path) -> Result<(TimedFrame, pairloc::localizer::Localization)> {
    let cpu = process_cpu_time();
    let readbacks = pairloc::gpu::readbacks();
    let t = Instant::now();
    let image = pairloc::nn::preprocess::load(path)?;
    let decode = t.elapsed();
    let found = localizer.localize(&image)?;
    let wall = t.elapsed();
    let cpu = cpu.zip(process_cpu_time()).map(|(before, after)| CpuUse { cpu: after.saturating_sub(before), wall });
    Ok(((decode, found.times, cpu, pairloc::gpu::readbacks() - readbacks), found))
}

/// The CPU time of a frame (every thread of the process: ours, rayon's
/// and a software driver's) beside its wall time: on a CPU adapter it
/// tells a kernel that could run faster from a frame whose cores are
/// already busy.
#[derive(Clone, Copy)]
struct CpuUse {
    cpu: Duration,
    wall: Duration,
}

/// The process's CPU time so far (`CLOCK_PROCESS_CPUTIME_ID`); `None`
/// where the OS has no such clock (or it fails).
#[cfg(unix)]
fn process_cpu_time() -> Option<Duration> {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    let ok = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) } == 0;
    ok.then(|| Duration::new(t.tv_sec as u64, t.tv_nsec as u32))
}

#[cfg(not(unix))]
fn process_cpu_time() -> Option<Duration> {
    None
}

/// `--localize`: frames of a rendered room through the whole `Localizer`.
fn localize(args: &BenchArgs) -> Result<()> {
    let spec = localize_weights(args)?;
    let model = Model::load(&spec)?;
    let head = model.require_head(&spec)?;
    let gpu = args.device.open()?;
    let map = random_map(&model, args.map_size);
    let frames = rendered_frames(&gpu, args.warmup + args.iters.max(1))?;
    println!("adapter:          {}", gpu.info.name);
    println!("model:            {spec}");
    println!("map:              {} images (random descriptors), learned relative poses, top {}", map.entries.len(), LocalizerOptions::default().fusion.neighbours);
    println!("frames:           {} timed after {} warm-up, {}x{} renders", args.iters.max(1), args.warmup, FRAME_SIZE.0, FRAME_SIZE.1);
    // The default path and the staged one (which times each stage apart),
    // frame by frame in turn, so that the machine's drift hits both alike.
    let open = |resident: bool| {
        let options = LocalizerOptions { relpose: Some(RelPoseMode::Learned), gpu_resident: resident, ..LocalizerOptions::default() };
        Localizer::new(gpu.clone(), &model.backbone, Some(head), &map, options)
    };
    let mut paths = [(open(true)?, Vec::new()), (open(false)?, Vec::new())];
    for (i, path) in frames.iter().enumerate() {
        for (localizer, per_frame) in paths.iter_mut() {
            let (timed, _) = timed_frame(localizer, path)?;
            if i >= args.warmup {
                per_frame.push(timed);
            }
        }
    }
    let [(_, resident), (_, staged)] = &paths;
    println!("GPU-resident path (backbone, normalisation, retrieval and head in one submission):");
    print_stages(resident, &[("decode", |f| f.0), ("preprocess", |f| f.1.preprocess), ("gpu submission", |f| f.1.resident), ("fuse", |f| f.1.fuse)]);
    print_round_trips(&gpu, resident)?;
    println!("staged path (one submission per stage), the same frames in turn:");
    print_stages(
        staged,
        &[
            ("decode", |f| f.0),
            ("preprocess", |f| f.1.preprocess),
            ("encode", |f| f.1.encode),
            ("retrieve", |f| f.1.retrieve),
            ("head", |f| f.1.head),
            ("fuse", |f| f.1.fuse),
        ],
    );
    print_round_trips(&gpu, staged)?;
    Ok(())
}

/// Empty round trips timed for [`print_round_trips`] (after one untimed).
const EMPTY_ROUND_TRIPS: usize = 50;

/// The rendered room `--relpose geometric|hybrid` maps and localizes in:
/// four mapping walks of 100 frames (every 4th rendered, as `pairloc demo`
/// maps) and a fifth, the timed one, all 640x480.
fn bench_room() -> pairloc::synth::SynthOptions {
    pairloc::synth::SynthOptions { rooms: 1, frames: 500, width: FRAME_SIZE.0, height: FRAME_SIZE.1, train_sequences: 4, test_sequences: 1, train_stride: 4, ..Default::default() }
}

/// `--localize --relpose geometric|hybrid`: the room mapped with its
/// features (shown with progress), then its test walk through the
/// `Localizer`, every stage timed.
fn localize_geometric(args: &BenchArgs, mode: RelPoseMode) -> Result<()> {
    let spec = localize_weights(args)?;
    let model = Model::load(&spec)?;
    let head = match mode {
        RelPoseMode::Hybrid => Some(model.require_head(&spec)?),
        _ => model.head.as_ref(),
    };
    let gpu = args.device.open()?;
    let dir = std::env::temp_dir().join(format!("pairloc-bench-room-{}", std::process::id()));
    let result = time_room(args, mode, &spec, &model, head, &gpu, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn time_room(args: &BenchArgs, mode: RelPoseMode, spec: &str, model: &Model, head: Option<&HeadWeights>, gpu: &std::sync::Arc<pairloc::gpu::Gpu>, dir: &std::path::Path) -> Result<()> {
    let wanted = args.warmup + args.iters.max(1);
    eprintln!("rendering the bench room into {}...", dir.display());
    let bar = crate::localize::progress_bar(0);
    pairloc::synth::generate(gpu, dir, &bench_room(), crate::localize::follow(&bar))?;
    bar.finish_and_clear();
    let train = seven_scenes::read(dir, Split::Train)?;
    let test = seven_scenes::read(dir, Split::Test)?;
    if test.len() < wanted {
        return Err(Error::Invalid(format!("the bench room's test walk has {} frames: --warmup + --iters may be at most that, not {wanted}", test.len())));
    }
    eprintln!("mapping its {} frames and their local features...", train.len());
    let sift = FeatureOptions { backend: args.sift.backend, ..FeatureOptions::default() };
    let built = crate::map::map_and_features_with_bars(gpu.clone(), model, model.preprocess_or(None, None), &train, dir, 8, OnBadImage::Fail, None, sift)?;
    let map = built.map;
    let features_path = dir.join("bench.features");
    feature_file::write(&features_path, None, &built.features?)?;
    let mut options = LocalizerOptions { relpose: Some(mode), ..LocalizerOptions::default() };
    options.geometry.features = sift;
    options.geometry.twoview.solver = args.two_view.solver;
    options.geometry.candidates = crate::checked_candidates(args.candidates)?;
    let candidates = options.geometry.candidates;
    let mut localizer = Localizer::new(gpu.clone(), &model.backbone, head, &map, options)?.with_features(FeatureFile::open(&features_path)?)?;
    println!("adapter:          {}", gpu.info.name);
    println!("model:            {spec}");
    println!("map:              {} rendered images with SIFT ({}), {} relative poses ({:?} two-view solver), {candidates} candidates", map.entries.len(), sift.backend.resolve().name(), mode.name(), args.two_view.solver);
    if let Some(verifier) = localizer.verifier() {
        let matcher = verifier.matcher();
        match matcher.kernel() {
            pairloc::matching::MatchKernel::Subgroup => println!("matching:         the subgroup kernel, a tile of {} (this host's)", matcher.subgroup_tile()),
            kernel => println!("matching:         the {kernel:?} kernel"),
        }
        if let Some((slots, rows)) = verifier.kept_capacity() {
            let mib = (slots * rows * pairloc::features::DESCRIPTOR_LEN) as f64 / (1 << 20) as f64;
            println!("kept on device:   the descriptors of up to {slots} map images between frames ({mib:.1} MiB, slots of {rows} keypoints)");
        }
    }
    println!("frames:           {} timed after {} warm-up, {}x{} renders of another walk", args.iters.max(1), args.warmup, FRAME_SIZE.0, FRAME_SIZE.1);
    let mut per_frame = Vec::new();
    let mut outcomes = Vec::new();
    for (i, frame) in test.iter().take(wanted).enumerate() {
        let (timed, found) = timed_frame(&mut localizer, &frame.path)?;
        if i >= args.warmup {
            per_frame.push(timed);
            outcomes.push(FrameOutcome::of(&found, &frame.pose));
        }
    }
    print_outcomes(&outcomes);
    let solved = outcomes.iter().filter(|o| o.solved).count();
    println!("default path, {solved} of {} frames solved over all matches:", per_frame.len());
    print_stages(
        &per_frame,
        &[
            ("decode", |f| f.0),
            ("preprocess", |f| f.1.preprocess),
            ("gpu submission", |f| f.1.resident),
            ("features", |f| f.1.features),
            ("  beside gpu", |f| f.1.overlap),
            ("matching", |f| f.1.matching),
            ("ransac", |f| f.1.ransac),
            ("solve", |f| f.1.solve),
            ("fuse", |f| f.1.fuse),
        ],
    );
    println!("  (features run on their own thread and device during the gpu submission; \"beside gpu\" is the time they overlapped, which the frame counts once)");
    print_round_trips(gpu, &per_frame)?;
    Ok(())
}

/// The frames' host round trips (readbacks, every device's), and what one
/// costs with no work in it on this adapter: the least a frame in fewer
/// submissions would save per readback it removes.
fn print_round_trips(gpu: &pairloc::gpu::Gpu, per_frame: &[TimedFrame]) -> Result<()> {
    let mut counts: Vec<u64> = per_frame.iter().map(|f| f.3).collect();
    counts.sort_unstable();
    gpu.empty_round_trip()?;
    let mut empty = (0..EMPTY_ROUND_TRIPS).map(|_| gpu.empty_round_trip()).collect::<Result<Vec<_>>>()?;
    empty.sort_unstable();
    println!(
        "  round trips:    p50 {} a frame, max {} (readbacks, every device's, each awaited before the host goes on); an empty one (a 16-byte copy submitted, then mapped) takes {:.3} ms p50 on this adapter",
        nearest_rank(&counts, 0.50),
        counts.last().copied().unwrap_or(0),
        nearest_rank(&empty, 0.50).as_secs_f64() * 1e3
    );
    Ok(())
}

/// What a timed frame of the bench room found, against its true pose.
struct FrameOutcome {
    solved: bool,
    good: bool,
    /// Candidates matched and solved (the rounds that ran).
    checked: usize,
    /// Position (m) and rotation (deg) errors.
    error: (f64, f64),
}

impl FrameOutcome {
    fn of(found: &pairloc::localizer::Localization, truth: &Pose) -> FrameOutcome {
        FrameOutcome { solved: found.solved.is_some(), good: found.good, checked: found.checked, error: pairloc::eval::pose_error(&found.pose, truth) }
    }
}

/// The timed frames' accuracy and how deep their rounds went: a change
/// that makes frames faster shows here what it costs.
fn print_outcomes(outcomes: &[FrameOutcome]) {
    let all: Vec<(f64, f64)> = outcomes.iter().map(|o| o.error).collect();
    let solved: Vec<(f64, f64)> = outcomes.iter().filter(|o| o.solved).map(|o| o.error).collect();
    let (a, s) = (pairloc::eval::stats(&all), pairloc::eval::stats(&solved));
    println!("accuracy:         median {:.3} m / {:.2} deg over all frames, {:.3} m / {:.2} deg over the {} solved; {} good", a.median_translation_m, a.median_rotation_deg, s.median_translation_m, s.median_rotation_deg, solved.len(), outcomes.iter().filter(|o| o.good).count());
    let mut checked: Vec<usize> = outcomes.iter().map(|o| o.checked).collect();
    checked.sort_unstable();
    let mean = checked.iter().sum::<usize>() as f64 / checked.len().max(1) as f64;
    println!("candidates:       {mean:.1} matched a frame on average (p50 {}, max {})", checked.get(checked.len() / 2).copied().unwrap_or(0), checked.last().copied().unwrap_or(0));
}

/// p50 and p95 of each stage, then of whole frames (decode and every stage) and frames/s.
fn print_stages(per_frame: &[TimedFrame], rows: &[(&str, StageOf)]) {
    for (name, stage) in rows {
        let (p50, p95) = percentiles(per_frame.iter().map(stage).collect());
        println!("  {name:<15} p50 {p50:8.2} ms   p95 {p95:8.2} ms");
    }
    let (p50, p95) = percentiles(per_frame.iter().map(|(decode, times, _, _)| *decode + times.total()).collect());
    println!("  {:<15} p50 {p50:8.2} ms   p95 {p95:8.2} ms", "frame");
    println!("  frames/s:       {:.2} (1 / p50)", 1e3 / p50);
    print_cpu_use(per_frame);
}

/// The frames' CPU time and how many cores it kept busy, p50 of each.
fn print_cpu_use(per_frame: &[TimedFrame]) {
    let used: Vec<CpuUse> = per_frame.iter().filter_map(|f| f.2).collect();
    if used.is_empty() || used.len() < per_frame.len() {
        println!("  cpu:            not measured (this OS has no process CPU clock)");
        return;
    }
    let (cpu, _) = percentiles(used.iter().map(|u| u.cpu).collect());
    let mut busy: Vec<f64> = used.iter().map(|u| u.cpu.as_secs_f64() / u.wall.as_secs_f64().max(1e-9)).collect();
    busy.sort_by(f64::total_cmp);
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!("  cpu:            p50 {cpu:.1} ms a frame, {:.2} of {cores} cores busy (p50 of CPU time / wall time, every thread of the process)", nearest_rank(&busy, 0.50));
}

/// A timed frame: its decode, then the Localizer's stages, its CPU use
/// where the OS measures it, and its readbacks (host round trips, every
/// device's).
type TimedFrame = (Duration, StageTimes, Option<CpuUse>, u64);

/// One stage's time of a timed frame.
type StageOf = fn(&TimedFrame) -> Duration;

/// Size of the rendered frames `--localize` decodes (640x480, a phone
/// camera's preview size).
const FRAME_SIZE: (u32, u32) = (640, 480);

/// `n` frames of a rendered room (PNG files, decoded per frame as a
/// camera's would be), in a temporary folder.
fn rendered_frames(gpu: &pairloc::gpu::Gpu, n: usize) -> Result<Vec<std::path::PathBuf>> {
    let dir = std::env::temp_dir().join(format!("pairloc-bench-frames-{}", std::process::id()));
    let options = pairloc::synth::SynthOptions { rooms: 1, frames: n.max(2), width: FRAME_SIZE.0, height: FRAME_SIZE.1, train_sequences: 1, test_sequences: 1, ..Default::default() };
    pairloc::synth::generate(gpu, &dir, &options, |_, _| {})?;
    let mut frames: Vec<_> = pairloc::data::seven_scenes::read(&dir, pairloc::data::seven_scenes::Split::Train)?
        .into_iter()
        .chain(pairloc::data::seven_scenes::read(&dir, pairloc::data::seven_scenes::Split::Test)?)
        .map(|i| i.path)
        .collect();
    frames.truncate(n);
    if frames.len() < n {
        return Err(Error::Invalid(format!("rendered {} frames, {n} needed", frames.len())));
    }
    Ok(frames)
}

/// A map of `n` images with random unit descriptors and poses in a 20 m
/// cube, made for `model`.
fn random_map(model: &Model, n: usize) -> Map {
    let mut rng = SplitMix64(5);
    let d = model.backbone.descriptor_len();
    let mut map = Map::new(d, &model.fingerprint, model.preprocess_or(None, None));
    for i in 0..n {
        let mut descriptor: Vec<f32> = (0..d).map(|_| rng.normal() as f32).collect();
        let norm = descriptor.iter().map(|v| v * v).sum::<f32>().sqrt();
        descriptor.iter_mut().for_each(|v| *v /= norm);
        let mut u = || rng.uniform() * 2.0 - 1.0;
        let pose = Pose::new(Rot::from_euler_angles(u() * 3.1, u() * 3.1, u() * 3.1), Vec3::new(u(), u(), u()) * 10.0);
        map.entries.push(MapEntry { path: format!("random/{i:06}.png").into(), scene: "random".into(), pose, descriptor });
    }
    map
}

/// (p50, p95) in milliseconds, nearest rank.
fn percentiles(mut v: Vec<Duration>) -> (f64, f64) {
    v.sort();
    let at = |q: f64| nearest_rank(&v, q).as_secs_f64() * 1e3;
    (at(0.50), at(0.95))
}

/// The nearest-rank percentile `q` of `sorted` (not empty): its value at
/// rank ceil(q n), counting from 1.
fn nearest_rank<T: Copy>(sorted: &[T], q: f64) -> T {
    sorted[((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Nearest rank: the p50 of 20 frames is the 10th, of 21 the 11th;
    /// the p95 of 20 the 19th; one value is every percentile.
    #[test]
    fn nearest_rank_counts_from_one() {
        let twenty: Vec<u32> = (1..=20).collect();
        assert_eq!((nearest_rank(&twenty, 0.50), nearest_rank(&twenty, 0.95)), (10, 19));
        let odd: Vec<u32> = (1..=21).collect();
        assert_eq!(nearest_rank(&odd, 0.50), 11);
        assert_eq!((nearest_rank(&[7.5], 0.50), nearest_rank(&[7.5], 0.95)), (7.5, 7.5));
    }

    /// The CPU clock counts this thread's work: spinning until it has
    /// advanced 20 ms ends (within a wall-clock bound), and never makes
    /// it go back.
    #[cfg(unix)]
    #[test]
    fn the_process_cpu_clock_counts_work() {
        let start = process_cpu_time().expect("a process CPU clock on unix");
        let wall = Instant::now();
        let mut last = start;
        let mut sink = 0u64;
        while last.saturating_sub(start) < Duration::from_millis(20) {
            assert!(wall.elapsed() < Duration::from_secs(20), "20 ms of spinning never reached the process CPU clock");
            sink = (0..10_000u64).fold(sink, |a, i| a.wrapping_mul(6364136223846793005).wrapping_add(i));
            let now = process_cpu_time().expect("the clock keeps answering");
            assert!(now >= last, "the CPU clock went back: {last:?} -> {now:?}");
            last = now;
        }
        std::hint::black_box(sink);
    }
}
