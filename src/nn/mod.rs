//! The network, leaves first: host tensors and BatchNorm folding
//! ([`tensor`]), the backbone's and the head's weights, the deterministic
//! synthetic weights, a model file as a whole ([`model`]), preprocessing,
//! and the GPU runtimes of the backbone ([`resnet`]) and the head ([`head`]).

pub mod head;
pub mod head_weights;
pub mod model;
pub mod preprocess;
pub mod resnet;
pub mod stem;
pub mod synthetic;
pub mod tensor;
pub mod weights;
