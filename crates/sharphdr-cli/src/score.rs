//! `sharphdr score`: fidelity of an HDR result against ground truth, as JSON on stdout
//! (the definitions of `../shared/eval/score.py`; see `sharphdr::score`).
//!
//! Non-finite pixels (NaN, +-Inf) in the result or the ground truth are an error by default
//! (exit 1, naming the file, how many and where the first one is), as in `tonemap`: a score
//! computed over silently zeroed pixels would hide a broken result. `--nonfinite clean`
//! scores them as black (0) and prints a warning with the count instead.
use crate::tonemap::NonFinitePolicy;
use crate::{usage, Failure};
use sharphdr::io;
use sharphdr::score::{self, ScoreParams};
use sharphdr::synth::Truth;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The HDR result to score: .exr, .hdr or .pfm.
    pub result: PathBuf,
    /// The ground truth (same size): .exr, .hdr or .pfm.
    pub gt: PathBuf,
    /// truth.json of a simulated bracket: scores only the luminance range the bracket could
    /// measure, peak = the brightest measurable value (default: 1e-4 of the 99.9th percentile
    /// of the truth up to infinity).
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// A response CSV (code,red,green,blue) to score against the true curve of --truth
    /// (adds curve_rmse_stops).
    #[arg(long)]
    pub response: Option<PathBuf>,
    /// Crop margin in pixels (default: max(40, 5% of the shorter side)).
    #[arg(long)]
    pub margin: Option<usize>,
    /// What to do with NaN and infinite pixels in either image: `error` (exit 1 naming the
    /// file and the count; the default) or `clean` (score them as 0, with a warning).
    #[arg(long, value_enum, default_value_t = NonFinitePolicy::Error)]
    pub nonfinite: NonFinitePolicy,
}

/// Refuses an image with non-finite pixels unless the policy is `clean`.
fn check_finite(
    path: &std::path::Path,
    img: &sharphdr::Image,
    policy: NonFinitePolicy,
) -> Result<(), Failure> {
    match (sharphdr::tonemap::find_nonfinite(img), policy) {
        (Some(nf), NonFinitePolicy::Error) => Err(sharphdr::Error::input(
            path,
            format!("{nf}; expected finite radiance (pass --nonfinite clean to score them as 0)"),
        )
        .into()),
        _ => Ok(()),
    }
}

pub fn run(args: Args) -> Result<(), Failure> {
    let truth = match &args.truth {
        Some(p) => Some(Truth::read(p)?),
        None => None,
    };
    if args.response.is_some() && truth.is_none() {
        return Err(usage(
            "--response needs --truth (the true curve is in truth.json)",
        ));
    }
    let result = io::read_radiance(&args.result)?;
    check_finite(&args.result, &result, args.nonfinite)?;
    let gt = io::read_radiance(&args.gt)?;
    check_finite(&args.gt, &gt, args.nonfinite)?;
    if (result.width(), result.height()) != (gt.width(), gt.height()) {
        return Err(sharphdr::Error::input(
            &args.result,
            format!(
                "result is {}x{} but the ground truth {} is {}x{}; expected the same size",
                result.width(),
                result.height(),
                args.gt.display(),
                gt.width(),
                gt.height()
            ),
        )
        .into());
    }
    let params = ScoreParams {
        margin: args.margin,
        lum_range: truth.as_ref().map(score::measurable_range),
        ..ScoreParams::default()
    };
    let s = score::score(&result, &gt, &params)?;
    if s.nonfinite > 0 {
        eprintln!(
            "warning: {}: {} NaN or infinite values scored as 0 (black)",
            args.result.display(),
            s.nonfinite
        );
    }
    let mut v = serde_json::to_value(&s).map_err(anyhow::Error::from)?;
    if let (Some(p), Some(t)) = (&args.response, &truth) {
        let text = std::fs::read_to_string(p).map_err(|e| sharphdr::Error::io(p, e))?;
        let e = score::curve_error(&text, p, t)?;
        v["curve_rmse_stops"] = serde_json::json!(e);
    }
    if let Some((lo, hi)) = params.lum_range {
        v["lum_range"] = serde_json::json!([lo, if hi.is_finite() { Some(hi) } else { None }]);
    }
    println!("{v}");
    Ok(())
}
