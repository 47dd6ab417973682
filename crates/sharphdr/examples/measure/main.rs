//! Measurement harnesses: they print timings and errors to read, and assert nothing (the
//! tests are in `tests/it`). One binary, a subcommand per harness; run optimised:
//!
//! ```text
//! cargo run --release -p sharphdr --example measure -- SUBCOMMAND [ARGS]
//!   align-big CASE            alignment time of a big case (bench.py build big)
//!   deblur-explore            deblurring errors for prior weights (env KORD, LAMS, BLIND)
//!   io-big CASE               decode and EXR write timings of a big five-frame JPEG case
//!   io-xcheck DIR             writes EXR/HDR/PFM samples to cross-check with Python
//!   response-static5 [DEV]    curve and radiance errors on the dev brackets (env LAMBDAS)
//!   response-big CASE         recover and merge timings of a big case
//!   tonemap-look [DEV] OUT    global and local tone maps of the dev scenes side by side
//!   tonemap-speed [EXR]       the default preview's time on 24 MP, per thread count
//! ```
//!
//! `CASE` is a folder such as `bench.py build big`'s `stilllife-2000x1500-shake5`; `DEV` the
//! dev evaluation brackets (default `$SHARPHDR_EVAL_DEV`). `deblur-explore` reads
//! `../shared/data` beside the checkout.

mod align;
mod deblur;
mod io;
mod response;
mod tonemap;

// the integration tests' fixtures, shared rather than copied
#[path = "../../tests/it/response_data.rs"]
mod response_data;
#[path = "../../tests/it/deblur_sim.rs"]
mod sim;

use std::path::PathBuf;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize| args.get(i).map(PathBuf::from);
    let dev = |i: usize| {
        arg(i)
            .or_else(|| std::env::var_os("SHARPHDR_EVAL_DEV").map(PathBuf::from))
            .unwrap_or_else(|| usage("give DEV or set SHARPHDR_EVAL_DEV"))
    };
    let need = |i: usize| arg(i).unwrap_or_else(|| usage("missing argument"));
    match args.first().map(String::as_str) {
        Some("align-big") => align::big_case_timing(&need(1)),
        Some("deblur-explore") => deblur::explore(),
        Some("io-big") => io::timing_big_decode_and_exr_write(&need(1)),
        Some("io-xcheck") => io::xcheck_write_samples(&need(1)),
        Some("response-static5") => response::measure_static5(&dev(1)),
        Some("response-big") => response::time_big(&need(1)),
        Some("tonemap-look") => match args.len() {
            2 => tonemap::look_at_eval_scenes(&dev(9), &need(1)),
            _ => tonemap::look_at_eval_scenes(&dev(1), &need(2)),
        },
        Some("tonemap-speed") => tonemap::preview_speed(arg(1).as_deref()),
        _ => usage("unknown subcommand"),
    }
}

fn usage(why: &str) -> ! {
    let doc = include_str!("main.rs");
    let text: Vec<&str> = doc
        .lines()
        .skip_while(|l| !l.contains("```text"))
        .skip(1)
        .take_while(|l| !l.contains("```"))
        .map(|l| l.trim_start_matches("//! "))
        .collect();
    eprintln!("measure: {why}\n{}", text.join("\n"));
    std::process::exit(2);
}
