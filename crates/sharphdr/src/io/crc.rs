//! CRC-32 (ISO-HDLC: PNG's and zlib's polynomial 0xEDB88320, reflected), for the PNG chunks
//! written or checked beside the image crates (the command line's `eXIf` chunk, hand-built
//! test files).

/// The CRC-32 of `bytes` (PNG's: over a chunk's type and data). Bit by bit: meant for
/// headers and metadata chunks, not for megabytes of pixels.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

#[cfg(test)]
mod tests {
    #[test]
    fn matches_the_reference_values() {
        // PNG's IEND chunk, and the standard check value of "123456789"
        assert_eq!(super::crc32(b"IEND"), 0xAE42_6082);
        assert_eq!(super::crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(super::crc32(b""), 0);
    }
}
