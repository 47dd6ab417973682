//! Regression tests for the findings of the fuzz targets in `fuzz/` (see `fuzz/README.md`):
//! one test per finding, named after it, feeding the exact input the fuzzer saved
//! (`fuzz/regressions/`). Each must now give an error value naming the problem, not a panic,
//! an abort or an allocation of gigabytes.
use sharphdr::io::read::read_radiance_bytes;
use sharphdr::io::{read_radiance, MAX_PIXELS};
use std::path::Path;

/// The limit the fuzz target `radiance` runs with (1 megapixel).
const FUZZ_MAX_PIXELS: usize = 1 << 20;

/// Reads `bytes` as `name` both through the in-memory entry point (fuzz limit and default
/// limit) and through `read_radiance` on a file, and returns the three error messages.
fn radiance_errors(name: &str, bytes: &[u8]) -> Vec<String> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, bytes).unwrap();
    vec![
        read_radiance_bytes(Path::new(name), bytes, FUZZ_MAX_PIXELS)
            .unwrap_err()
            .to_string(),
        read_radiance_bytes(Path::new(name), bytes, MAX_PIXELS)
            .unwrap_err()
            .to_string(),
        read_radiance(&path).unwrap_err().to_string(),
    ]
}

/// fuzz target `radiance`: a 3 KB OpenEXR whose header declares a data window of billions of
/// pixels made the `exr` decoder allocate every channel of it before reading any block:
/// 2 TB (AddressSanitizer: "requested allocation size exceeds maximum supported size") and
/// 16 GB (libFuzzer: out-of-memory). Fixed in `io/read.rs`: the header is read first and a
/// layer above the pixel limit (or above 8 samples per pixel) is refused.
#[test]
fn fuzz_exr_huge_data_window() {
    for (name, bytes) in [
        (
            "exr_huge_data_window_2tb.exr",
            &include_bytes!("../../../../fuzz/regressions/exr_huge_data_window_2tb.exr")[..],
        ),
        (
            "exr_huge_data_window_16gb.exr",
            &include_bytes!("../../../../fuzz/regressions/exr_huge_data_window_16gb.exr")[..],
        ),
    ] {
        for m in radiance_errors(name, bytes) {
            assert!(m.contains(name), "{m}");
            assert!(m.contains("above the limit"), "{m}");
        }
    }
}
