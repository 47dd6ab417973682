//! The `--params` TOML reader of the CLI (`crates/sharphdr-cli/src/params.rs`, compiled here
//! with `#[path]` so that the binary crate needs no library target), on top of each preset;
//! whatever it accepts must write back with `to_toml` and load back to the same settings.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

#[allow(dead_code)]
#[path = "../../crates/sharphdr-cli/src/params.rs"]
mod params;

/// The two items of the CLI's `main.rs` that `params.rs` uses, with the same shape.
#[allow(dead_code)]
pub struct Failure {
    pub code: u8,
    pub error: anyhow::Error,
}

/// A usage error (exit 2), as in the CLI.
pub fn usage(msg: impl Into<String>) -> Failure {
    Failure {
        code: 2,
        error: anyhow::anyhow!(msg.into()),
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return; // the CLI reads the file with read_to_string, which refuses non-UTF-8
    };
    use params::{Preset, Settings};
    for p in [Preset::Fast, Preset::Balanced, Preset::Best] {
        match Settings::preset(p).parse_over(text, Path::new("fuzz.toml")) {
            Ok(s) => {
                let back = Settings::preset(Preset::Balanced)
                    .parse_over(&s.to_toml("fuzz"), Path::new("back.toml"));
                let back = back.unwrap_or_else(|f| panic!("written settings reload: {}", f.error));
                // Debug text, so that NaN compares equal to NaN
                assert_eq!(format!("{s:?}"), format!("{back:?}"));
            }
            Err(f) => assert_eq!(f.code, 2),
        }
    }
});
