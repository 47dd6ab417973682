//! The command line's integration tests, one test binary (one link instead of nine): each
//! module runs the real binary on inputs it makes itself.

mod common;

/// The binary's EXIF writer, used to make input frames with camera metadata and capture
/// times.
#[allow(dead_code)]
#[path = "../../src/metadata.rs"]
mod metadata;

mod bad_input;
mod cli;
mod determinism;
mod interrupt;
mod ux_batch;
mod ux_metadata;
mod ux_params;
mod ux_report;
mod ux_tonemap;
