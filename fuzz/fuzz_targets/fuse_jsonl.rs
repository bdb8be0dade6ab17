//! One line of `pairloc fuse` input: an answer line or an error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(line) = std::str::from_utf8(data) {
        let _ = pairloc::data::fuse_jsonl::fuse_line(line, &Default::default());
    }
});
