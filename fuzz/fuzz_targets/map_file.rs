//! The map file decoder on arbitrary bytes, and on bytes resealed with a
//! valid checksum so that the parser behind the checksum is reached.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pairloc::data::map_file::Map;

fuzz_target!(|data: &[u8]| {
    let _ = Map::decode(data);
    if data.len() > 24 {
        let mut sealed = b"PAIRLOC-MAP\0".to_vec();
        sealed.extend_from_slice(&data[12.min(data.len())..]);
        let sum = pairloc::hash::hash64(&sealed);
        sealed.extend_from_slice(&sum.to_le_bytes());
        if let Ok(map) = Map::decode(&sealed) {
            // What decodes is whole: every descriptor has the stated length.
            assert!(map.entries.iter().all(|e| e.descriptor.len() == map.descriptor_len));
        }
    }
});
