//! `pairloc fuse`: the fusion stage over JSON Lines.

use clap::Args;
use pairloc::data::fuse_jsonl::{error_line, fuse_line};
use pairloc::fusion::{Compat, FusionOptions};
use pairloc::{Error, Result};
use std::io::{BufRead, BufWriter, Write};
use std::path::PathBuf;

#[derive(Args)]
pub struct FuseArgs {
    /// JSON Lines input, one query a line; `-` for stdin.
    #[arg(long)]
    pub input: PathBuf,
    /// Output file (default: stdout).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Neighbours used per query (the first ones).
    #[arg(long, default_value_t = pairloc::fusion::FusionOptions::default().neighbours)]
    pub neighbours: usize,
    /// Translation vote threshold, degrees (a line's `threshold_deg` overrides both).
    #[arg(long, default_value_t = pairloc::fusion::FusionOptions::default().translation_threshold_deg)]
    pub translation_threshold: f64,
    /// Rotation consensus threshold, degrees.
    #[arg(long, default_value_t = pairloc::fusion::FusionOptions::default().rotation_threshold_deg)]
    pub rotation_threshold: f64,
    /// Reproduce the authors' MATLAB fusion (rays as lines, 2 acos(|cos|) test,
    /// quaternion-mean ties) to compare with published figures.
    #[arg(long)]
    pub matlab_compat: bool,
    /// Write an error object on a malformed line's output line (and exit 0)
    /// instead of leaving the line out and exiting 1.
    #[arg(long)]
    pub skip_bad: bool,
}

pub fn run(args: &FuseArgs) -> Result<()> {
    let options = FusionOptions {
        neighbours: args.neighbours.max(1),
        translation_threshold_deg: args.translation_threshold,
        rotation_threshold_deg: args.rotation_threshold,
        compat: if args.matlab_compat { Compat::Matlab } else { Compat::Paper },
    };
    let name = args.input.display().to_string();
    let input: Box<dyn BufRead> = if name == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        let f = std::fs::File::open(&args.input).map_err(|e| Error::Invalid(format!("{name}: {e}")))?;
        Box::new(std::io::BufReader::new(f))
    };
    let sink: Box<dyn Write> = match &args.out {
        Some(p) => Box::new(std::fs::File::create(p).map_err(|e| Error::io(p, e))?),
        None => Box::new(std::io::stdout().lock()),
    };
    let mut out = BufWriter::new(sink);
    let mut failures = 0usize;
    for (i, line) in input.lines().enumerate() {
        let number = i + 1;
        let line = line.map_err(|e| Error::Invalid(format!("{name}: line {number}: {e}")))?;
        if line.trim().is_empty() {
            continue;
        }
        let answer = match fuse_line(&line, &options) {
            Ok(json) => Some(json),
            Err(msg) => {
                failures += 1;
                eprintln!("{name}: line {number}: {msg}");
                args.skip_bad.then(|| error_line(number, &msg))
            }
        };
        if let Some(a) = answer {
            // Line by line, so a pipe sees each answer as soon as it is made.
            writeln!(out, "{a}").and_then(|_| out.flush()).map_err(|e| Error::Invalid(format!("writing output: {e}")))?;
        }
    }
    out.flush().map_err(|e| Error::Invalid(format!("writing output: {e}")))?;
    if failures > 0 && !args.skip_bad {
        return Err(Error::Invalid(format!("{failures} line(s) of {name} could not be fused (see above)")));
    }
    Ok(())
}
