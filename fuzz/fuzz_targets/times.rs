//! The `--times` parser (`sharphdr::io::parse_times`).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(s) = std::str::from_utf8(data) else {
        return; // the CLI only ever passes UTF-8 arguments
    };
    if let Ok(times) = sharphdr::io::parse_times(s) {
        assert_eq!(times.len(), s.split(',').count());
        assert!(times.iter().all(|t| t.0.is_finite() && t.0 > 0.0));
    }
});
