//! One feature-file record (the part behind its checksum) on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(record) = pairloc::data::feature_file::decode_record(data) {
        assert_eq!(record.features.descriptors.len(), record.features.keypoints.len() * pairloc::features::DESCRIPTOR_LEN);
    }
});
