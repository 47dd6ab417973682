//! The joint estimation of kernels, sharp radiance and response (paper 3.2-3.6).
//!
//! [`deblur`] takes the aligned bracket of the classic pipeline and alternates a kernel step
//! ([`kernel`]) and a latent step ([`latent`]) until the estimates stop changing.
//!
//! Two methods share the loop ([`Method`]):
//! - [`Method::Paper`]: Lu et al. as written. Kernels start as deltas and E as the merge; each
//!   outer iteration runs Tikhonov-regularised Landweber updates in the Fourier domain for every
//!   `K_i` (green channel only, `lambda_1 = 5`, `beta_1 = 0.8`) and for E per channel
//!   (`lambda_2 = 3`, `beta_2 = 0.8`), with negatives set to zero, kernel sums normalised and E
//!   rescaled to the initial mean per channel (section 3.6). The observations are
//!   `B_i = g(Z_i) / dt_i` on the whole frame, clipped pixels included (the paper has no
//!   weights); the frame is padded to a fast FFT size by repeating its edges. The response g is
//!   kept as recovered by the classic pipeline (the paper's third step, re-fitting g against
//!   `(E * K_i) dt_i`, is not done: see [`DeblurOutput::curve`]).
//! - [`Method::Default`]: the same alternation made to work on real brackets (GUIDE section
//!   3): a weighted data term (noise-aware inverse-variance weights, zero at clipped, invalid
//!   and padded pixels), E by conjugate gradients with FFT convolutions and a gradient prior
//!   whose weight is relative to the local data precision (dimensionless), kernels estimated on
//!   image gradients on a well-exposed, strong-edge crop, against the shortest (least blurred)
//!   frame first and against the current E afterwards, negatives clipped, small taps dropped,
//!   sums normalised and the kernels re-centred together (their mean centroid moved to the
//!   centre, E shifted to match). The loop runs on the crop (green); the full-resolution E of
//!   every channel is solved once at the end with the final kernels.
//!
//! Conventions: kernels act as `B_i(x) = sum_u K_i(u) E(x - u + c)` with `c` the centre tap
//! ([`crate::fft::convolve_same`]); radiance is linear, in the units of the merge.

pub mod kernel;
pub mod latent;
pub mod motion;

mod blind;
mod crop;
pub(crate) mod grid;
mod guard;
mod observe;
mod paper;
mod params;
mod prior;
mod refit;
mod solve;
mod write;

pub use guard::{low_frequency_change, EARLY_REJECT};
pub use kernel::{kernel_ncc, Kernel};
pub use params::{DeblurParams, Method, Preconditioner};
pub use solve::deconvolve;
pub use write::write_kernels;

use crate::error::{Error, Result};
use crate::image::{Image, Plane};
use crate::progress::{Event, Stage};
use crate::response::ResponseCurve;
use guard::curve_change;
use rayon::prelude::*;
use std::time::Instant;

/// What [`deblur`] works on: the classic pipeline's aligned bracket and its results.
#[derive(Clone, Copy, Debug)]
pub struct DeblurInput<'a> {
    /// Aligned frames, code values in `[0, 255]`, short to long exposure, all one size.
    pub frames: &'a [Image],
    /// Per frame, 1 where the aligned pixel comes from inside the original frame.
    pub valid: &'a [Plane<u8>],
    /// Relative exposures (radiance = exposure(code) / exposure), short to long.
    pub exposures: &'a [f64],
    /// Relative light each frame collected: its exposure without the ISO gain (`time *
    /// (f0 / f_number)^2`), what its shot noise scales with; equal to `exposures` where the
    /// frames share one ISO or it is unknown.
    pub light: &'a [f64],
    /// The recovered inverse response.
    pub curve: &'a ResponseCurve,
    /// The merged (blurred) radiance: the initial E.
    pub initial: &'a Image,
    /// Index of the reference frame.
    pub reference: usize,
    /// Checked at each outer iteration and before the final full-size solve: a cancelled
    /// token stops the loop with [`crate::Error::Cancelled`]. `None`: never cancelled.
    pub cancel: Option<&'a crate::progress::Cancel>,
}

/// One outer iteration's record.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct IterationRecord {
    /// The objective after the iteration: weighted data energy plus prior for
    /// [`Method::Default`] (on the crop, in normalised units), the paper's
    /// `sum_i ||E * K_i - B_i||^2` (green, relative to the first iteration's) for
    /// [`Method::Paper`].
    pub energy: f64,
    /// Largest RMS change of a kernel's taps relative to that kernel's RMS tap.
    pub kernel_change: f64,
    /// `||E_new - E_old|| / ||E_new||` (green).
    pub radiance_change: f64,
    /// Wall time of the iteration, milliseconds.
    pub ms: f64,
}

/// What [`deblur`] produces.
#[derive(Clone, Debug)]
pub struct DeblurOutput {
    /// The sharp radiance, same size, channels and units as the initial merge.
    pub radiance: Image,
    /// One kernel per frame (short to long), shared by all channels.
    pub kernels: Vec<Kernel>,
    /// The response: re-fitted against the deblurred prediction when
    /// [`DeblurParams::refit_response`] is set (and the result is not rejected), otherwise
    /// the input curve. `radiance` is on this curve's scale.
    pub curve: ResponseCurve,
    /// RMS difference between `curve` and the input curve over codes 1..=254 and all
    /// channels, in stops (log2 exposure); 0 when the curve was not re-fitted.
    pub response_change: f64,
    /// One record per outer iteration (the final full-resolution solve adds one more for
    /// [`Method::Default`]).
    pub iterations: Vec<IterationRecord>,
    /// [`low_frequency_change`] of the deblurred result against the merge, stops.
    pub low_frequency_change: f64,
    /// [`Method::Default`]: the same measure on the loop's crop (green), after the loop, of
    /// its radiance against the merge's; 0 for [`Method::Paper`].
    pub crop_low_frequency_change: f64,
    /// True when [`Method::Default`]'s result was rejected by
    /// [`DeblurParams::max_low_frequency_change`]: `radiance` is then the merge itself (the
    /// kernels are still the estimates, for inspection). Rejected early, on the crop, when
    /// `crop_low_frequency_change` exceeds [`EARLY_REJECT`] times the limit (the full-resolution solve is
    /// then skipped and `low_frequency_change` is the crop's).
    pub rejected: bool,
    /// True when the rejection came from the crop, before the full-resolution solve.
    pub rejected_early: bool,
}

/// Estimates kernels and the sharp radiance from an aligned bracket (see the module docs).
/// Emits `Start`/`Advance`/`Finish` events for [`Stage::Deblur`].
pub fn deblur(
    input: &DeblurInput,
    params: &DeblurParams,
    progress: &mut dyn FnMut(Event),
) -> Result<DeblurOutput> {
    params.validate()?;
    check_input(input)?;
    let t0 = Instant::now();
    progress(Event::Start {
        stage: Stage::Deblur,
        total: params.max_iterations,
    });
    let (mut out, offset) = match params.method {
        Method::Default => blind::default_method(input, params, progress)?,
        Method::Paper => paper::paper_method(input, params, progress)?,
    };
    // measured before the response step's global rescaling (a scale is not a change); a
    // result rejected on the crop already carries the crop's measure
    if !out.rejected {
        out.low_frequency_change = low_frequency_change(input.initial, &out.radiance);
    }
    // the paper's method is reported whatever it gives; the default one must not do harm
    // (a NaN change counts as over the limit)
    let within = out.low_frequency_change <= params.max_low_frequency_change;
    // (a result rejected on the crop already holds the merge and the input curve)
    if params.method == Method::Default && !out.rejected && !within {
        out.rejected = true;
        out.radiance = input.initial.clone();
        out.curve = input.curve.clone();
    } else if offset != 0.0 {
        // the re-fitted curve is anchored at green's g(128) = 0: the radiance it belongs to
        // is the solved one times exp(-offset)
        let f = (-offset).exp() as f32;
        for p in out.radiance.channels.iter_mut() {
            p.data_mut().par_iter_mut().for_each(|v| *v *= f);
        }
    }
    out.response_change = curve_change(input.curve, &out.curve);
    progress(Event::Finish {
        stage: Stage::Deblur,
        ms: t0.elapsed().as_secs_f64() * 1e3,
    });
    Ok(out)
}

/// Non-blind [`deblur`]: the sharp radiance given one kernel per frame (short to long), by
/// [`deconvolve`] (the default method's final solve); the kernels are returned as given, the
/// curve unchanged, no iterations. The low-frequency change from the merge is measured and
/// reported but nothing is rejected: the kernels are the caller's. Emits the same events as
/// [`deblur`] (one step).
pub fn deblur_given(
    input: &DeblurInput,
    kernels: &[Kernel],
    params: &DeblurParams,
    progress: &mut dyn FnMut(Event),
) -> Result<DeblurOutput> {
    let t0 = Instant::now();
    progress(Event::Start {
        stage: Stage::Deblur,
        total: 1,
    });
    check_given(input, kernels, params)?;
    // every kernel the delta: nothing to deconvolve, the merge as it is (as the default
    // method does; the solve's prior would only smooth it)
    let radiance = if kernels.iter().all(Kernel::is_delta) {
        input.initial.clone()
    } else {
        deconvolve(input, kernels, params)?
    };
    let low_frequency_change = low_frequency_change(input.initial, &radiance);
    progress(Event::Advance {
        stage: Stage::Deblur,
        done: 1,
    });
    progress(Event::Finish {
        stage: Stage::Deblur,
        ms: t0.elapsed().as_secs_f64() * 1e3,
    });
    Ok(DeblurOutput {
        radiance,
        kernels: kernels.to_vec(),
        curve: input.curve.clone(),
        response_change: 0.0,
        iterations: Vec::new(),
        low_frequency_change,
        crop_low_frequency_change: f64::NAN,
        rejected: false,
        rejected_early: false,
    })
}

/// The checks of a solve with given kernels: the parameters, the input, one kernel per frame.
fn check_given(input: &DeblurInput, kernels: &[Kernel], params: &DeblurParams) -> Result<()> {
    params.validate()?;
    check_input(input)?;
    if kernels.len() != input.frames.len() {
        return Err(Error::InvalidParameter(format!(
            "{} kernels for {} frames (expected one per frame)",
            kernels.len(),
            input.frames.len()
        )));
    }
    Ok(())
}

fn check_input(input: &DeblurInput) -> Result<()> {
    let n = input.frames.len();
    let bad = |m: String| Err(Error::InvalidParameter(m));
    if n < 1 {
        return bad("deblur needs at least one frame".into());
    }
    if input.valid.len() != n || input.exposures.len() != n || input.light.len() != n {
        return bad(format!(
            "deblur got {n} frames, {} masks, {} exposures and {} light values (expected equal \
             counts)",
            input.valid.len(),
            input.exposures.len(),
            input.light.len()
        ));
    }
    if input.reference >= n {
        return bad(format!(
            "reference {} is out of range (expected 0..{})",
            input.reference,
            n - 1
        ));
    }
    let (w, h, c) = (
        input.initial.width(),
        input.initial.height(),
        input.initial.n_channels(),
    );
    if input.curve.n_channels() != c {
        return bad(format!(
            "the response has {} channel(s), the radiance {c}",
            input.curve.n_channels()
        ));
    }
    for (i, f) in input.frames.iter().enumerate() {
        if f.width() != w || f.height() != h || f.n_channels() != c {
            return bad(format!(
                "frame {i} is {}x{}x{}, expected {w}x{h}x{c} like the initial radiance",
                f.width(),
                f.height(),
                f.n_channels()
            ));
        }
        if input.valid[i].width() != w || input.valid[i].height() != h {
            return bad(format!("mask {i} is not {w}x{h}"));
        }
        if !(input.exposures[i].is_finite() && input.exposures[i] > 0.0) {
            return bad(format!(
                "exposure {i} is {} (expected a positive number)",
                input.exposures[i]
            ));
        }
        if !(input.light[i].is_finite() && input.light[i] > 0.0) {
            return bad(format!(
                "light {i} is {} (expected a positive number)",
                input.light[i]
            ));
        }
    }
    if w < 8 || h < 8 {
        return bad(format!(
            "image {w}x{h} is too small to deblur (expected >= 8x8)"
        ));
    }
    Ok(())
}
