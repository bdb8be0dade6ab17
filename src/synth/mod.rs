//! `pairloc synth`: posed image sequences of procedural rooms in one world
//! frame, rendered with wgpu on the engine's device and written in the
//! 7-Scenes layout, with `intrinsics.txt` and optional depth.

pub mod render;
pub mod scene;
pub mod trajectory;

use crate::data::seven_scenes::write_pose;
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use render::{Intrinsics, Renderer};
use std::path::Path;

/// The renderer's version, named by caches of its renders (`pairloc
/// demo`'s building and its features): raised whenever the same options
/// render other pixels, so that a cache made before is not taken for
/// this renderer's. 2: `shaders/synth.wgsl`'s `hash2` is Wellons'
/// lowbias32 of the point's bits (version 1's repeated every 50 lattice cells).
pub const RENDERER_VERSION: u32 = 2;

#[derive(Clone, Copy, Debug)]
pub struct SynthOptions {
    pub rooms: usize,
    /// Frames per room, split over its sequences.
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    /// Training sequences per room (the rest are test sequences).
    pub train_sequences: usize,
    pub test_sequences: usize,
    pub depth: bool,
    /// Render frames 0, n, 2n, ... of each training walk, 1 = all. The walk
    /// (poses and frame numbers) is the same whatever n is; the frames
    /// between are not rendered, for a consumer that reads every n-th frame
    /// only (`pairloc demo`'s map). Test walks are always whole.
    pub train_stride: usize,
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions { rooms: 5, frames: 300, width: 320, height: 240, seed: 1, train_sequences: 2, test_sequences: 1, depth: false, train_stride: 1 }
    }
}

/// Renders the building and writes it under `out`; `progress` gets
/// (frames done, frames in all).
pub fn generate(gpu: &Gpu, out: &Path, options: &SynthOptions, mut progress: impl FnMut(usize, usize)) -> Result<()> {
    if options.rooms == 0 || options.frames == 0 || options.train_sequences + options.test_sequences == 0 || options.train_stride == 0 {
        return Err(Error::Invalid("synth needs at least one room, one frame, one sequence and a train stride of at least 1".into()));
    }
    let scene = scene::building(options.rooms, options.seed);
    let intrinsics = Intrinsics::default_for(options.width, options.height);
    let mut renderer = Renderer::new(gpu, &scene, options.width, options.height)?;
    let io = |p: &Path, e: std::io::Error| Error::io(p, e);
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    let k = &intrinsics;
    let text = format!("{} {} {} {} {} {}\n", k.fx, k.fy, k.cx, k.cy, options.width, options.height);
    std::fs::write(out.join("intrinsics.txt"), text).map_err(|e| io(out, e))?;
    let sequences = options.train_sequences + options.test_sequences;
    let per_sequence = options.frames.div_ceil(sequences);
    let stride_of = |s: usize| if s < options.train_sequences { options.train_stride } else { 1 };
    let total = options.rooms * (0..sequences).map(|s| per_sequence.div_ceil(stride_of(s))).sum::<usize>();
    let mut done = 0;
    // PNG encoding on a second thread while the next frame renders.
    let (tx, rx) = std::sync::mpsc::sync_channel::<(std::path::PathBuf, render::Frame, bool)>(4);
    std::thread::scope(|scope| {
        let writer = scope.spawn(move || -> Result<()> {
            for (stem, frame, depth) in rx {
                frame.write_color(&stem.with_extension("color.png"))?;
                if depth {
                    frame.write_depth_mm(&stem.with_extension("depth.png"))?;
                }
            }
            Ok(())
        });
        for (r, room) in scene.rooms.iter().enumerate() {
            let dir = out.join(&room.name);
            let split = |range: std::ops::Range<usize>| range.map(|s| format!("sequence{}\n", s + 1)).collect::<String>();
            std::fs::create_dir_all(&dir).map_err(|e| io(&dir, e))?;
            std::fs::write(dir.join("TrainSplit.txt"), split(0..options.train_sequences)).map_err(|e| io(&dir, e))?;
            std::fs::write(dir.join("TestSplit.txt"), split(options.train_sequences..sequences)).map_err(|e| io(&dir, e))?;
            for s in 0..sequences {
                let seq_dir = dir.join(format!("seq-{:02}", s + 1));
                std::fs::create_dir_all(&seq_dir).map_err(|e| io(&seq_dir, e))?;
                let seed = options.seed ^ ((r as u64) << 32) ^ ((s as u64 + 1) << 48);
                let poses = trajectory::walk(room, per_sequence, seed);
                let lighting = render::Lighting::for_sequence(room, seed);
                for (f, pose) in poses.iter().enumerate().step_by(stride_of(s)) {
                    let frame = renderer.render(gpu, pose, &intrinsics, &lighting)?;
                    let stem = seq_dir.join(format!("frame-{f:06}"));
                    write_pose(&stem.with_extension("pose.txt"), pose)?;
                    if tx.send((stem, frame, options.depth)).is_err() {
                        break;
                    }
                    done += 1;
                    progress(done, total);
                }
            }
        }
        drop(tx);
        writer.join().map_err(|_| Error::Invalid("the PNG writer thread failed".into()))?
    })
}
