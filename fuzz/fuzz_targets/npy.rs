//! The `.npy` reader on arbitrary bytes: what it returns fills its shape.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok((values, shape)) = pairloc::data::npy::decode_f32(data) {
        assert_eq!(values.len(), shape.iter().product::<usize>());
    }
});
