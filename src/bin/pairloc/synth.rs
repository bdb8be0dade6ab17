//! `pairloc synth`: a posed multi-room image set in the 7-Scenes layout.

use crate::DeviceArgs;
use clap::Args;
use pairloc::synth::{generate, SynthOptions};
use pairloc::{Error, Result};
use std::io::IsTerminal;
use std::path::PathBuf;

#[derive(Args)]
pub struct SynthArgs {
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 5)]
    pub rooms: usize,
    /// Frames per room, over its sequences (2 train, 1 test by default).
    #[arg(long, default_value_t = 300)]
    pub frames: usize,
    /// WIDTHxHEIGHT.
    #[arg(long, default_value = "320x240")]
    pub size: String,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value_t = 2)]
    pub train_sequences: usize,
    #[arg(long, default_value_t = 1)]
    pub test_sequences: usize,
    /// Also write `frame-XXXXXX.depth.png` (16-bit, millimetres).
    #[arg(long)]
    pub depth: bool,
    /// Render every N-th frame of the training walks only (the walks and the
    /// frame numbers are unchanged; `pairloc demo` maps every 4th).
    #[arg(long, default_value_t = 1)]
    pub train_stride: usize,
    #[command(flatten)]
    pub device: DeviceArgs,
}

pub fn run(args: &SynthArgs) -> Result<()> {
    let (w, h) = args
        .size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
        .ok_or_else(|| Error::Invalid(format!("--size {:?} is not WIDTHxHEIGHT", args.size)))?;
    let options = SynthOptions {
        rooms: args.rooms,
        frames: args.frames,
        width: w,
        height: h,
        seed: args.seed,
        train_sequences: args.train_sequences,
        test_sequences: args.test_sequences,
        depth: args.depth,
        train_stride: args.train_stride,
    };
    let gpu = args.device.open()?;
    let bar = if std::io::stderr().is_terminal() { indicatif::ProgressBar::new(0) } else { indicatif::ProgressBar::hidden() };
    if let Ok(style) = indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames, {per_sec}, ETA {eta}") {
        bar.set_style(style);
    }
    let start = std::time::Instant::now();
    generate(&gpu, &args.out, &options, crate::localize::follow(&bar))?;
    bar.finish_and_clear();
    eprintln!("rendered {} rooms into {} in {:.1} s", args.rooms, args.out.display(), start.elapsed().as_secs_f64());
    Ok(())
}
