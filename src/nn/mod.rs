//! The network: weights, the descriptor backbone, preprocessing.

pub mod head;
pub mod preprocess;
pub mod resnet;
pub mod synthetic;
pub mod weights;
