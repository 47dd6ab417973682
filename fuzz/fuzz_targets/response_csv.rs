//! The response-curve CSV reader (`sharphdr::ResponseCurve::from_csv`, `merge --response`).
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(s) = std::str::from_utf8(data) else {
        return; // the CLI reads the file with read_to_string, which refuses non-UTF-8
    };
    for n in [1, 3] {
        if let Ok(c) = sharphdr::ResponseCurve::from_csv(s, Path::new("fuzz.csv"), n) {
            assert_eq!(c.g.len(), n);
            for t in &c.g {
                assert!(t.iter().all(|v| v.is_finite()));
                assert!(t.windows(2).all(|w| w[1] >= w[0] - 1e-9));
            }
        }
    }
});
