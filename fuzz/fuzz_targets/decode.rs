//! `sharphdr::io::decode_codes` (JPEG, PNG, TIFF sniffing and decoding) with tight limits:
//! at most 1 megapixel, so that a small input declaring a huge image must be refused
//! before its pixels are allocated (libFuzzer's -rss_limit_mb catches the rest).
#![no_main]
use libfuzzer_sys::fuzz_target;
use sharphdr::io::{decode_codes, Limits};
use std::path::Path;

const LIMITS: Limits = Limits {
    max_pixels: 1 << 20,
    min_side: 8,
};

fuzz_target!(|data: &[u8]| {
    if let Ok((img, bits)) = decode_codes(Path::new("fuzz.img"), data, &LIMITS) {
        assert!(bits == 8 || bits == 16);
        let (w, h) = (img.width(), img.height());
        assert!(w >= LIMITS.min_side && h >= LIMITS.min_side && w * h <= LIMITS.max_pixels);
        assert!(img.n_channels() == 1 || img.n_channels() == 3);
        for p in &img.channels {
            assert!(p.data().iter().all(|v| (0.0..=255.0).contains(v)));
        }
    }
});
