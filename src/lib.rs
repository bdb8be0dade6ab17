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
//!
//! Weights are torchvision state dicts in safetensors ([`nn::weights`]).

pub mod data;
pub mod error;
pub mod gpu;
pub mod nn;

pub use error::{Error, Result};
