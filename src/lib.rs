//! # pairloc
//!
//! Camera relocalization from one RGB photo, after Laskar et al., "Camera
//! Relocalization by Computing Pairwise Relative Poses Using CNN" (ICCV-W 2017).
//!
//! The pipeline, one way:
//! 1. [`nn::preprocess`] decodes a photo and prepares it as torchvision does
//!    (resize the short side, centre crop, ImageNet normalisation).
//! 2. [`nn::resnet::Engine`] runs a ResNet34 truncated after global average
//!    pooling on the GPU (hand-written WGSL through wgpu, any Vulkan device,
//!    lavapipe included) and returns a 512-d descriptor per image.
//! 3. [`retrieval::MapIndex`] holds a map's descriptors on the GPU and
//!    returns the top N map images per query by dot product.
//! 4. [`nn::head::Head`] predicts the relative pose of each (map image,
//!    query) pair: a unit quaternion `dR = R_map^T R_query` and the unit
//!    direction of `C_query - C_map` in the world frame.
//! 5. [`fusion::fuse`] turns the N relative poses into the query's pose
//!    (CPU), with inlier counts and spreads as confidence.
//! 6. [`multiview::solve`] (geometric modes) then estimates the query pose
//!    from every inlier match of every verified map image, fusion's
//!    rotation and centre its start, with a covariance as confidence.
//!
//! Each stage is usable alone. Pose conventions: [`geometry`].
//!
//! Weights are torchvision state dicts in safetensors ([`nn::weights`]).
//!
//! ```
//! use pairloc::gpu::Gpu;
//! use pairloc::nn::{preprocess::{Preprocess, Rgb8}, resnet::Engine, model::load_backbone};
//! use std::sync::Arc;
//!
//! # fn main() -> pairloc::Result<()> {
//! // Deterministic stand-in weights; use a safetensors path for real ones.
//! let weights = load_backbone("synthetic:resnet18")?;
//! let mut engine = Engine::new(Arc::new(Gpu::new(None)?), &weights)?;
//! // A 96 x 64 test image, resized to 72 (short side), centre 64 x 64 crop.
//! let pixels = (0..96 * 64 * 3).map(|i| (i * 7 % 251) as u8).collect();
//! let image = Rgb8 { width: 96, height: 64, pixels };
//! let tensor = Preprocess { resize: 72, crop: 64 }.tensor(&image)?;
//! let descriptor = engine.embed_nchw(&tensor, 1, 64, 64)?;
//! assert_eq!(descriptor.len(), 512);
//! # Ok(())
//! # }
//! ```

// In a browser the `Arc<Gpu>` that stages share never crosses a thread
// (there is one), though wgpu's types are not `Send` there.
#![cfg_attr(target_arch = "wasm32", allow(clippy::arc_with_non_send_sync))]

pub mod batch;
pub mod data;
pub mod error;
pub mod eval;
pub mod features;
pub mod fusion;
pub mod geometry;
pub mod gpu;
pub mod hash;
pub mod localizer;
pub mod mapping;
pub mod matching;
pub mod multiview;
pub mod nn;
pub mod par;
pub mod relpose;
pub mod resume;
pub mod retrieval;
pub mod rng;
pub mod synth;

pub use error::{Error, Result};
