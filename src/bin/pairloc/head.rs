//! `pairloc head`: the relative-pose head on descriptor pairs from a .npy.

use crate::DeviceArgs;
use clap::Args;
use pairloc::data::npy;
use pairloc::nn::head::Head;
use pairloc::nn::model::Model;
use pairloc::{Error, Result};
use std::path::PathBuf;

#[derive(Args)]
pub struct HeadArgs {
    /// Weights with a head.
    #[arg(long)]
    pub weights: String,
    /// N x 2D float32 .npy: each row a map descriptor then a query descriptor.
    #[arg(long)]
    pub input: PathBuf,
    /// N x 7 float32 .npy of raw outputs: t (3) then q (4), before normalising.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub device: DeviceArgs,
}

pub fn run(args: &HeadArgs) -> Result<()> {
    let model = Model::load(&args.weights)?;
    let head = model.require_head(&args.weights)?;
    let (rows, shape) = npy::read_f32(&args.input)?;
    let width = 2 * head.descriptor_len;
    if shape.len() != 2 || shape[1] != width {
        return Err(Error::Invalid(format!("{}: shape {shape:?}, expected [N, {width}]", args.input.display())));
    }
    let mut gpu_head = Head::new(args.device.open()?, head)?;
    let raw = gpu_head.predict_raw(&rows, shape[0])?;
    let flat: Vec<f32> = raw.iter().flatten().copied().collect();
    npy::write_f32(&args.out, &flat, &[shape[0], 7])
}
