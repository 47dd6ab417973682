//! `sharphdr::io::parse_exif` on arbitrary bytes (JPEG APP1, TIFF IFDs, PNG eXIf).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(Some(r)) = sharphdr::io::parse_exif(data) {
        // a time marked valid must be usable: finite, positive, at most the documented cap
        if let sharphdr::io::ExifTime::Valid(t, _) = r.time {
            assert!(t.0.is_finite() && t.0 > 0.0 && t.0 <= sharphdr::io::MAX_EXIF_EXPOSURE_S);
        }
    }
});
