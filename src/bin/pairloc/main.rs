//! The `pairloc` command line: argument parsing and printing only; the work
//! is library calls.

mod bench;
mod demo;
mod embed;
mod eval;
mod features;
mod fuse;
mod head;
mod inputs;
mod localize;
mod map;
mod plot;
mod synth;

use clap::{Args, Parser, Subcommand};
use pairloc::gpu::Gpu;
use std::process::ExitCode;
use std::sync::Arc;

#[derive(Parser)]
#[command(name = "pairloc", version, about = "Camera relocalization from one RGB photo, on WGSL compute shaders")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The whole system on a synthetic building: render (cached), map, localize, evaluate.
    Demo(demo::DemoArgs),
    /// Print the chosen Vulkan adapter, its limits and the kernel variants.
    Info(DeviceArgs),
    /// Write one 512-d descriptor per image to a .npy file.
    Embed(embed::EmbedArgs),
    /// Write SIFT keypoints and descriptors of images to .npy files.
    Features(features::FeaturesArgs),
    /// Time forwards of the descriptor network.
    Bench(bench::BenchArgs),
    /// Fuse relative poses to absolute poses (JSON Lines in and out).
    Fuse(fuse::FuseArgs),
    /// Localize images against a map; results are written as they are computed.
    Localize(localize::LocalizeArgs),
    /// Evaluate localization on a dataset split with ground-truth poses.
    Eval(eval::EvalArgs),
    /// Run the relative-pose head on descriptor pairs (.npy in, .npy out).
    Head(head::HeadArgs),
    /// Render a posed multi-room image set (7-Scenes layout).
    Synth(synth::SynthArgs),
    /// Build, extend and inspect map files.
    #[command(subcommand)]
    Map(map::MapCommand),
}

#[derive(Args, Clone)]
pub struct DeviceArgs {
    /// Use the first Vulkan adapter whose name contains this (case-insensitive);
    /// default: $PAIRLOC_ADAPTER, else discrete GPU, integrated GPU, CPU.
    #[arg(long, value_name = "SUBSTRING")]
    pub adapter: Option<String>,
}

/// N and the fusion thresholds, for `localize` and `eval`.
#[derive(Args, Clone)]
pub struct FusionArgs {
    /// Neighbours retrieved and fused.
    #[arg(long, default_value_t = pairloc::fusion::FusionOptions::default().neighbours)]
    pub top: usize,
    /// Fusion threshold for both stages, degrees.
    #[arg(long, default_value_t = pairloc::fusion::FusionOptions::default().translation_threshold_deg)]
    pub threshold: f64,
    /// The authors' MATLAB fusion (rays as lines, 2 acos(|cos|) test,
    /// quaternion-mean ties), to set results beside published ones.
    #[arg(long)]
    pub matlab_compat: bool,
}

impl FusionArgs {
    pub fn options(&self) -> pairloc::localizer::LocalizerOptions {
        let mut options = pairloc::localizer::LocalizerOptions { top_n: self.top, ..Default::default() };
        options.fusion.neighbours = self.top;
        options.fusion.translation_threshold_deg = self.threshold;
        options.fusion.rotation_threshold_deg = self.threshold;
        if self.matlab_compat {
            options.fusion.compat = pairloc::fusion::Compat::Matlab;
        }
        options
    }
}

/// Where relative poses come from, and the geometric path's settings.
#[derive(Args, Clone)]
pub struct RelPoseArgs {
    /// learned (the paper's head), geometric (local features, 5-point
    /// RANSAC) or hybrid (geometric where a query's pairs verify, two rays
    /// or more; the head fills in otherwise). Default: hybrid when the map
    /// has features, else learned.
    #[arg(long)]
    pub relpose: Option<String>,
    /// The query camera: fx,fy,cx,cy (the photos' pixels),
    /// fx,fy,cx,cy,width,height, the preset 7scenes, or an intrinsics.txt.
    /// Default: the map's camera, when it holds one at the photo's size.
    #[arg(long)]
    pub intrinsics: Option<String>,
    /// Map images retrieved per query in the geometric modes, verified in
    /// rounds of 10 until a good all-matches pose (--good-sigma,
    /// --good-min-inliers) stands on 3 of them; the solve reads every verified one, and the --top
    /// fused are those with most inliers whose rays cross at 10 degrees or
    /// more.
    #[arg(long, default_value_t = pairloc::relpose::GeometryOptions::default().candidates)]
    pub candidates: usize,
    /// How the geometric modes make the pose: all-matches (every inlier
    /// match of every verified map image in one solve; fusion where that
    /// cannot fix a centre) or fusion (the paper's, one relative pose per
    /// pair, for its figures).
    #[arg(long, default_value = "all-matches")]
    pub pose: String,
    /// A pose counts as good (the `good` field of every output) when the
    /// all-matches solve made it with a position sigma at most this, metres.
    #[arg(long, default_value_t = pairloc::localizer::GOOD_SIGMA_M)]
    pub good_sigma: f64,
    /// ... and on at least this many inlier matches.
    #[arg(long, default_value_t = pairloc::localizer::GOOD_MIN_INLIERS)]
    pub good_min_inliers: usize,
    // The query's SIFT (the map's features may come from either backend).
    #[command(flatten)]
    pub sift: SiftArgs,
    #[command(flatten)]
    pub two_view: TwoViewArgs,
}

/// `--sift`, one declaration for every command that runs SIFT.
#[derive(Args, Clone, Copy)]
pub struct SiftArgs {
    /// Where SIFT runs: gpu (the WGSL kernels on the engine's device), cpu
    /// (kornia-imgproc, OpenCV's recipe: the reference) or auto (the WGSL
    /// kernels on any adapter, software ones included). `localize` and
    /// `eval` run it on the queries, `map`, `features`, `demo` and `bench`
    /// on every image.
    #[arg(id = "sift", long = "sift", value_name = "BACKEND", default_value = "auto", value_parser = parse_sift_backend)]
    pub backend: pairloc::features::Backend,
}

/// `--two-view`, one declaration for every command with geometric poses.
#[derive(Args, Clone, Copy)]
pub struct TwoViewArgs {
    /// The two-view solver of the geometric modes: rust (pairloc's own,
    /// the one the browser runs, 3-4x faster) or kornia (kornia-3d's, the
    /// reference; the same pipeline, tests/twoview.rs).
    #[arg(id = "two_view", long = "two-view", value_name = "SOLVER", default_value = "rust", value_parser = parse_two_view)]
    pub solver: pairloc::geometry::twoview::Solver,
}

/// `--two-view` values.
pub fn parse_two_view(s: &str) -> std::result::Result<pairloc::geometry::twoview::Solver, String> {
    pairloc::geometry::twoview::Solver::parse(s).ok_or_else(|| format!("--two-view must be kornia or rust, not {s:?}"))
}

impl RelPoseArgs {
    pub fn apply(&self, mut options: pairloc::localizer::LocalizerOptions) -> pairloc::Result<pairloc::localizer::LocalizerOptions> {
        if let Some(m) = &self.relpose {
            let mode = pairloc::localizer::RelPoseMode::parse(m)
                .ok_or_else(|| pairloc::Error::Invalid(format!("--relpose must be learned, geometric or hybrid, not {m:?}")))?;
            options.relpose = Some(mode);
        }
        options.geometry.query_camera = self.intrinsics.as_deref().map(pairloc::geometry::camera::Camera::parse_arg).transpose()?;
        options.geometry.candidates = checked_candidates(self.candidates)?;
        options.pose = pairloc::localizer::PoseMethod::parse(&self.pose)
            .ok_or_else(|| pairloc::Error::Invalid(format!("--pose must be all-matches or fusion, not {:?}", self.pose)))?;
        if !(self.good_sigma.is_finite() && self.good_sigma > 0.0) {
            return Err(pairloc::Error::Invalid(format!("--good-sigma must be a positive number of metres, got {}", self.good_sigma)));
        }
        options.good_sigma_m = self.good_sigma;
        options.good_min_inliers = self.good_min_inliers;
        options.geometry.features.backend = self.sift.backend;
        options.geometry.twoview.solver = self.two_view.solver;
        Ok(options)
    }
}

/// `--candidates`, within what retrieval returns.
pub fn checked_candidates(n: usize) -> pairloc::Result<usize> {
    pairloc::relpose::checked_candidates("--candidates", n)
}

/// Says which relative poses a run uses, and how to get geometric ones
/// when the map has no features.
pub fn report_mode(localizer: &pairloc::localizer::Localizer, map: &std::path::Path) {
    let features = pairloc::data::feature_file::path_for_map(map);
    if localizer.mode() == pairloc::localizer::RelPoseMode::Learned && !features.is_file() {
        eprintln!(
            "relative poses: learned ({} has no local features {}; `pairloc map add --map {} --dataset ...` adds them for geometric poses)",
            map.display(),
            features.display(),
            map.display()
        );
    } else {
        eprintln!("relative poses: {}", localizer.mode().name());
    }
    let Some(file) = localizer.verifier().map(pairloc::relpose::Verifier::feature_file) else { return };
    let unposed = file.records_without_pose();
    if unposed > 0 {
        eprintln!(
            "warning: feature file {}: {unposed} of its {} records hold no pose (an older pairloc made them), so nothing checks that they are this map's images and not another map's of the same names; `pairloc map build` rebuilds them",
            file.path().display(),
            file.images()
        );
    }
}

/// `--sift` values.
pub fn parse_sift_backend(s: &str) -> std::result::Result<pairloc::features::Backend, String> {
    pairloc::features::Backend::parse(s).ok_or_else(|| format!("--sift must be auto, gpu or cpu, not {s:?}"))
}

/// `--split` and `--format` values.
pub fn parse_split(s: &str) -> pairloc::Result<pairloc::data::seven_scenes::Split> {
    pairloc::data::seven_scenes::Split::parse(s).ok_or_else(|| pairloc::Error::Invalid(format!("--split must be train or test, not {s:?}")))
}

pub fn parse_format(s: Option<&str>) -> pairloc::Result<Option<pairloc::data::dataset::Format>> {
    s.map(|f| {
        pairloc::data::dataset::Format::parse(f)
            .ok_or_else(|| pairloc::Error::Invalid(format!("unknown --format {f:?} (7scenes, cambridge, colmap, csv)")))
    })
    .transpose()
}

impl DeviceArgs {
    pub fn open(&self) -> pairloc::Result<Arc<Gpu>> {
        Gpu::new(self.adapter.as_deref()).map(Arc::new)
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(args) => info(&args),
        Command::Demo(args) => demo::run(&args),
        Command::Embed(args) => embed::run(&args),
        Command::Features(args) => features::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Fuse(args) => fuse::run(&args),
        Command::Map(cmd) => map::run(&cmd),
        Command::Localize(args) => localize::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Synth(args) => synth::run(&args),
        Command::Head(args) => head::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn info(args: &DeviceArgs) -> pairloc::Result<()> {
    let gpu = args.open()?;
    print!("{}", gpu.describe());
    Ok(())
}
