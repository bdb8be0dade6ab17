//! Non-cryptographic hashes with fixed definitions: map and feature file
//! checksums, the model fingerprint maps record, and the per-tensor seeds of
//! the synthetic weights. Their outputs are stored in files, so they must
//! never change.

/// A 64-bit hash (FNV-1a over 8-byte words, then a final mix): fast enough
/// for 100 MB of weights, stable across platforms.
pub fn hash64(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64 ^ bytes.len() as u64;
    let mut words = bytes.chunks_exact(8);
    for w in &mut words {
        h = (h ^ u64::from_le_bytes(w.try_into().expect("8 bytes"))).wrapping_mul(0x100_0000_01b3);
    }
    for &b in words.remainder() {
        h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
    }
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
    h ^ (h >> 33)
}

/// FNV-1a, 64 bits, byte by byte (as `weights-tools/make_fixtures.py` has it).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
}
