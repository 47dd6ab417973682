//! The `sharphdr` binary: a thin layer over the library (argument parsing, messages, exit
//! codes). Exit codes: 0 success, 1 failure, 2 usage error, 128 + N interrupted by signal N
//! (130 SIGINT, 143 SIGTERM; nothing partial is left behind, see `signal.rs`).

mod batch;
mod bytes;
pub mod extras;
pub mod font;
pub mod hint;
pub mod html;
mod merge;
pub mod metadata;
pub mod params;
pub mod plots;
pub mod progress;
mod score;
mod signal;
mod simulate;
mod tonemap;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "sharphdr",
    version,
    about = "Sharp HDR images from hand-held exposure brackets"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Merge an exposure bracket into an HDR image.
    Merge(merge::Args),
    /// Render a synthetic hand-held bracket from a ground-truth HDR image.
    Simulate(simulate::Args),
    /// Score an HDR result against ground truth (PSNR-mu, SSIM-mu, log2 RMSE).
    Score(score::Args),
    /// Tone-map an HDR image (.exr, .hdr, .pfm) to a display image (.png, .jpg, .tif).
    Tonemap(tonemap::Args),
    /// Find the brackets in a folder of photos and merge each (resumable, keeps going past a
    /// bad bracket, prints a summary; exit 1 if any failed).
    Batch(batch::Args),
}

/// An error that carries its exit code.
#[derive(Debug)]
pub struct Failure {
    pub code: u8,
    pub error: anyhow::Error,
}

impl From<anyhow::Error> for Failure {
    fn from(error: anyhow::Error) -> Self {
        let code = match error.downcast_ref::<sharphdr::Error>() {
            Some(sharphdr::Error::Cancelled) => return signal::interrupted(),
            Some(e) if e.is_usage() => 2,
            _ => 1,
        };
        let error = hint::add(error);
        Failure { code, error }
    }
}

impl From<sharphdr::Error> for Failure {
    fn from(e: sharphdr::Error) -> Self {
        Failure::from(anyhow::Error::from(e))
    }
}

/// A usage error (exit 2) with a message.
pub fn usage(msg: impl Into<String>) -> Failure {
    Failure {
        code: 2,
        error: anyhow::anyhow!(msg.into()),
    }
}

/// Sizes the global worker pool from `--threads` (None: all cores). Results do not depend on
/// it (the library's reductions use fixed chunking).
pub fn init_threads(threads: Option<usize>) -> Result<(), Failure> {
    if let Some(t) = threads {
        if t == 0 {
            return Err(usage("--threads 0: expected at least 1"));
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build_global()
            .map_err(|e| usage(format!("--threads {t}: {e}")))?;
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    // merge, batch and tonemap stop cleanly on SIGINT / SIGTERM (see signal.rs)
    if matches!(
        cli.command,
        Command::Merge(_) | Command::Batch(_) | Command::Tonemap(_)
    ) {
        if let Err(f) = signal::install() {
            eprintln!("error: {}", f.error);
            return ExitCode::from(f.code);
        }
    }
    let result = match cli.command {
        Command::Merge(a) => merge::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Score(a) => score::run(a),
        Command::Tonemap(a) => tonemap::run(a),
        Command::Batch(a) => batch::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) if f.code >= 128 => {
            // interrupted: not an error in the data or the command line
            eprintln!("sharphdr: {}", f.error);
            ExitCode::from(f.code)
        }
        Err(f) => {
            eprintln!("error: {}", f.error);
            for cause in f.error.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::from(f.code)
        }
    }
}
