//! A safetensors model file on arbitrary bytes: header, tensors, and the
//! backbone and head built from whatever parses.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pairloc::nn::{head_weights::HeadWeights, tensor::parse_safetensors, weights::BackboneWeights};

fuzz_target!(|data: &[u8]| {
    if let Ok((tensors, _metadata)) = parse_safetensors(data) {
        let _ = BackboneWeights::from_tensors(&tensors);
        if HeadWeights::present(&tensors) {
            let _ = HeadWeights::from_tensors(&tensors);
        }
    }
});
