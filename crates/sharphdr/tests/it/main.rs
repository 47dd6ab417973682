//! The library's integration tests, one test binary (one link instead of six). Tests that
//! need data outside the crate (`../shared`, the dev evaluation brackets, Python's
//! cross-check packages) go through [`common`]: they skip with a message where the data are
//! missing, and fail instead under `SHARPHDR_REQUIRE_DATA=1` (as CI runs them).

mod common;

mod align;
mod deblur;
mod fuzz_regressions;
mod io;
mod orientation;
mod real_photos;
mod response_merge;
mod synth_score;

// fixtures shared with the `measure` example (which includes them by path)
mod deblur_sim;
mod response_data;
