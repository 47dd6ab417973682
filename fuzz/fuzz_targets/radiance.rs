//! The OpenEXR, Radiance `.hdr` and PFM readers behind `tonemap` and `score`
//! (`sharphdr::io::read::read_radiance_bytes`), each tried on the same bytes, with a
//! 1-megapixel limit.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sharphdr::io::read::read_radiance_bytes;
use std::path::Path;

const MAX_PIXELS: usize = 1 << 20;

fuzz_target!(|data: &[u8]| {
    for name in ["fuzz.exr", "fuzz.hdr", "fuzz.pfm"] {
        if let Ok(img) = read_radiance_bytes(Path::new(name), data, MAX_PIXELS) {
            assert_eq!(img.n_channels(), 3);
            assert!(img.width() * img.height() <= MAX_PIXELS);
            let _ = sharphdr::io::count_non_finite(&img);
        }
    }
});
