//! The network: weights, the descriptor backbone, preprocessing.

pub mod preprocess;
pub mod resnet;
pub mod synthetic;
pub mod weights;
