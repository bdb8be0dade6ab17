//! `pairloc bench`: warm-up, then timed forwards of the descriptor network.

use crate::DeviceArgs;
use clap::Args;
use pairloc::nn::resnet::Engine;
use pairloc::nn::model::load_backbone;
use pairloc::Result;
use std::time::Instant;

#[derive(Args)]
pub struct BenchArgs {
    /// Backbone weights (safetensors), or `synthetic:resnet34[:SEED]`.
    #[arg(long, default_value = "synthetic:resnet34")]
    pub weights: String,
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
    #[command(flatten)]
    pub device: DeviceArgs,
}

pub fn run(args: &BenchArgs) -> Result<()> {
    let start = Instant::now();
    let weights = load_backbone(&args.weights)?;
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
    println!("input:            {n} x 3 x {s} x {s} ({} blocks {:?})", args.weights, weights.block_counts());
    println!("first forward:    {first_ms:.1} ms ({to_first_ms:.1} ms from start, weights and pipelines included)");
    println!("ms per image:     median {median:.2}, min {:.2}, max {:.2} ({} forwards)", ms[0], ms[ms.len() - 1], ms.len());
    println!("images/s:         {:.2}", 1e3 / median);
    println!("GFLOP/s:          {:.2} ({gflop:.2} GFLOP per image)", gflop / (median / 1e3));
    Ok(())
}
