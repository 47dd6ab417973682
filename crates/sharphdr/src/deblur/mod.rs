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
mod write;

pub use kernel::{kernel_ncc, Kernel};
pub use write::write_kernels;

use crate::error::{Error, Result};
use crate::fft::{next_fast_len, Fft2};
use crate::image::{Image, Plane};
use crate::progress::{Event, Stage};
use crate::response::weights::{noise_weight, taper_high, taper_low, NoiseModel};
use crate::response::ResponseCurve;
use rayon::prelude::*;
use std::time::Instant;

/// Which version of the joint estimation to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Weighted, gradient-domain, crop-based estimation that works on real brackets.
    #[default]
    Default,
    /// The paper as written (Fourier-domain Landweber updates, no weights).
    Paper,
}

/// Preconditioner of the latent step's conjugate gradients.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preconditioner {
    /// Plain conjugate gradients.
    None,
    /// Jacobi: the system's diagonal (handles weights that vary by orders of magnitude
    /// between dark and bright pixels).
    #[default]
    Diagonal,
    /// The Fourier-diagonal solve with every weight replaced by its mean (exact for uniform
    /// weights; poor when they vary a lot).
    Fourier,
}

/// Parameters of [`deblur`]. `Default` gives the tuned values; [`DeblurParams::validate`]
/// checks ranges.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DeblurParams {
    /// Which method. Default [`Method::Default`].
    pub method: Method,
    /// Side of the kernel support in pixels, odd, 3..=101. Default 31 (the paper's 30 px).
    pub kernel_size: usize,
    /// Cap on outer iterations (kernel step + latent step), 1..=100. Default 4 for
    /// [`Method::Default`] (the kernels' change falls to 0.2-0.3 by the third iteration and
    /// then wanders; on the ten blurred dev evaluation brackets 4 iterations score within
    /// 0.06 dB PSNR-mu and 0.001 SSIM of 6, each iteration costs 0.6-0.9 s on a 384-px crop),
    /// the paper uses 10-15 (see [`DeblurParams::paper`]).
    pub max_iterations: usize,
    /// Stop when the relative change of E (L2, on the crop) and the kernels' change (RMS of
    /// taps relative to the RMS of the taps) both fall below this. Dimensionless, > 0.
    /// Default 0.01.
    pub tolerance: f64,
    /// Gradient prior weight on E relative to the local data precision (dimensionless,
    /// positive), used by the final full-resolution solve. Default 5e-2, with the sparse prior
    /// (`prior_exponent` 0.8), which lets it smooth noise harder without blurring edges. With
    /// the quadratic prior, measured on the dev evaluation brackets (memorial and MtTamWest,
    /// levin5 and camera3, where the kernels are good): PSNR-mu rises from 1e-4 to 1e-2 on all
    /// four and SSIM peaks at 1e-2; 3e-2 and 1e-1 lose SSIM. With the sparse prior 3e-2 and
    /// 5e-2 score within 0.2 dB, 1e-1 loses SSIM. (The synthetic bracket of tests/deblur.rs
    /// is flat over 1e-6..3e-3.)
    pub prior_weight: f64,
    /// Gradient prior weight of the latent solves inside the loop (on the crop), same units
    /// as `prior_weight`. Default 1e-5: the kernel step needs a sharp E.
    pub loop_prior_weight: f64,
    /// Conjugate-gradient iterations of each latent solve on the crop, 1..=500. Default 25.
    pub latent_iterations: usize,
    /// Conjugate-gradient iterations of the final full-resolution solve, 1..=500. Default 12:
    /// on the four dev evaluation brackets where deblurring is accepted (memorial and
    /// MtTamWest, levin5 and camera3), 12 steps score within 0.02 dB PSNR-mu and 0.001 SSIM
    /// of 20 (each step costs about 0.15 s on a 2000x1500 frame); earlier, 40 steps scored
    /// within 0.05 dB of 20 and 10 steps lost 0.04-0.06 dB.
    pub final_iterations: usize,
    /// Conjugate-gradient iterations of the final solve of the other channels (red and blue),
    /// 0..=500, started from their merge times the green solution's ratio to the green merge
    /// (channels share the blur, so that start is close). Default 5 (2 until the final
    /// solve had its [`DeblurParams::model_error`], whose lowered weights beside edges the
    /// ratio start does not follow): on the six dev evaluation brackets where deblurring is
    /// accepted, levin5's four gain +0.02 to +0.12 dB PSNR-mu and up to +0.030 SSIM-mu over 2
    /// steps (StillLife-levin5 16.20 / 0.713 -> 16.32 / 0.743, Desk-levin5 25.95 / 0.827 ->
    /// 26.03 / 0.837), camera3's two +0.01 and +0.06 dB; 10 steps score within 0.001 SSIM-mu
    /// of 5 on levin5's mean. Each step costs about 0.2 s per channel on a 2000x1500 frame.
    /// Earlier, with 2 steps the default, 5 steps scored within -0.001 SSIM and +0.00 to
    /// +0.12 dB of 20 steps from the merge, and 0 steps (the ratio alone) lost up to 0.9 dB.
    pub final_colour_iterations: usize,
    /// Exponent `alpha` of the final solve's gradient prior, `(0, 2]`: 2 is the quadratic
    /// (Tikhonov) prior; below 2 the prior is sparse (edge-preserving), by iteratively
    /// reweighted least squares: the green solve runs half its steps quadratic, then each
    /// gradient's weight is multiplied by `(1 + g^2 Omega / s^2)^((alpha - 2) / 2)`, `g` the
    /// gradient of that solution, `Omega` its data precision (so `g sqrt(Omega)` is the
    /// gradient in units of the noise) and `s` = `prior_edge_scale`; the other channels take
    /// the factors of their start. Default 0.8 (with `prior_weight` 5e-2 and
    /// `prior_edge_scale` 2): on the four dev evaluation brackets where deblurring is
    /// accepted (memorial and MtTamWest, levin5 and camera3) PSNR-mu rises by 0.15 to 0.70 dB
    /// and SSIM by 0 to 0.006 over the quadratic prior at its best weight (1e-2); alpha 0.5
    /// scores the same, and 30 final steps instead of 20 change nothing.
    pub prior_exponent: f64,
    /// Edge scale `s` of the sparse prior, `> 0`: in units of the median precision-weighted
    /// gradient of the solution (the data weights are relative, so the median sets the unit).
    /// Default 2 (1.5 and 3 score within 0.2 dB).
    pub prior_edge_scale: f64,
    /// Conjugate-gradient iterations of each kernel solve, 1..=500. Default 100.
    pub kernel_iterations: usize,
    /// Tikhonov weight on kernel taps relative to the data energy per tap (dimensionless,
    /// at least 0). Default 1e-2 (with `kernel_threshold` 0.1; measured on the fifteen dev
    /// brackets: camera3 mean PSNR-mu 25.04 -> 25.38 dB and levin5 25.52 -> 25.51 against
    /// 1e-3 with 0.05; 1e-4 is worse, 3e-3 with 0.1 gives 25.33 / 25.06).
    pub kernel_regularisation: f64,
    /// Kernel taps below this fraction of the largest are dropped, `[0, 1)`. Default 0.1
    /// (0.05 and 0.02 keep more of the noise the least squares fit puts in the tails: the
    /// longest frames' kernels of memorial-camera3 reach NCC 0.82 against the truth at 0.1,
    /// 0.77 at 0.05; 0.15 loses 0.6 dB on levin5).
    pub kernel_threshold: f64,
    /// A kernel estimate replaces the delta only if it leaves less than this fraction of the
    /// delta's data residual (gradient domain, on the crop), `(0, 1]`; 1 disables the test.
    /// Default 0.8.
    pub blur_evidence: f64,
    /// A kernel estimate whose RMS radius (the taps' spread about their centroid, pixels) is
    /// below this is taken as no blur (the delta), `>= 0`; 0 disables the test. Default 1.5:
    /// on the fifteen dev evaluation brackets the spurious kernels found on tripod brackets
    /// measure 0.4-1.2 px and the blurred frames' estimates 1.8-10 px; deconvolving a
    /// spurious near-delta kernel took Grace_Cathedral-static5 from 39.9 to 27-33 dB.
    pub min_kernel_radius: f64,
    /// First pass of [`Method::Default`]: a pixel counts as measured by the shorter frames
    /// (the sharp reference a longer frame's kernel is estimated against) only where their
    /// summed data weight is at least this fraction of the longer frame's own, `>= 0`.
    /// Default 0.4. Where the reference is much noisier than the frame (dark areas seen
    /// only at codes near 0 by the short frames), least squares favours a smoothing kernel
    /// (errors in the regressor); on Grace_Cathedral-static5 the longest frame's estimate
    /// explained 98% of the delta's residual although the bracket is static. Measured on
    /// the dev brackets against 0: memorial-camera3 26.36 -> 26.70 dB, memorial-levin5
    /// 29.67 -> 29.75, MtTamWest-camera3 32.12 -> 32.00, MtTamWest-levin5 34.66 -> 34.55;
    /// 1.0 costs MtTamWest-levin5 1.1 dB.
    pub reference_precision: f64,
    /// Side of the square crop the kernels are estimated on, pixels (>= 4 kernel sizes;
    /// clamped to the image). Default 384.
    pub crop_size: usize,
    /// Preconditioner of the latent conjugate gradients. Default [`Preconditioner::Diagonal`].
    pub precondition: Preconditioner,
    /// [`Method::Default`]'s final solve: the relative model error `epsilon` of a blurred
    /// frame's prediction, `>= 0`. An estimated kernel is never exact, and a kernel error
    /// `dK` mispredicts a frame by `dK * E`, which is large wherever `E` varies within the
    /// kernel's reach: in the dark surroundings of a bright object above all, where the long
    /// frames measure alone and the solve, trusting their precision, rings. Each blurred
    /// frame's data weight becomes `1 / (variance + (epsilon D)^2)`, `D` the range (maximum
    /// minus minimum) of the merge over the kernel's reach around the pixel (the delta's
    /// frames are unchanged; [`model_error_weights`]). Default 0.1: on the ten blurred dev
    /// evaluation brackets (with 2 colour steps, the default then), with the guard off, the
    /// six results that the guard now keeps
    /// gain 0.26-0.75 dB PSNR-mu and 0.003-0.147 SSIM-mu over 0 but for memorial's (-0.4
    /// and -0.6 dB, SSIM-mu +0.011 and 0); StillLife-levin5 15.91 / 0.566 -> 16.20 / 0.713
    /// (PSNR-mu / SSIM-mu; its rings beside the glasses and the bottle gone), Desk-levin5
    /// 25.20 / 0.804 -> 25.95 / 0.827; 0.3 scores higher SSIM-mu there (0.762 and 0.828)
    /// but loses up to 1 dB on the others, 1.0 more. Given kernels ([`deblur_given`]) are treated alike: set
    /// 0 for exact ones.
    pub model_error: f64,
    /// Shot-noise variance per unit of full-scale signal (`1 / full well`) of the data
    /// weights' noise model. Default 1/6000.
    pub noise_shot: f64,
    /// Read-noise variance in full-scale units squared. Default `(0.4 / 255)^2`.
    pub noise_read: f64,
    /// The paper's `lambda_1` (kernel Tikhonov weight, radiance units). Default 5.
    pub paper_lambda1: f64,
    /// The paper's `beta_1` (kernel Landweber step). Default 0.8.
    pub paper_beta1: f64,
    /// The paper's inner kernel steps (3-10). Default 5.
    pub paper_kernel_steps: usize,
    /// The paper's `lambda_2` (latent Tikhonov weight). Default 3.
    pub paper_lambda2: f64,
    /// The paper's `beta_2` (latent Landweber step). Default 0.8.
    pub paper_beta2: f64,
    /// The paper's inner latent steps (6-15). Default 10.
    pub paper_latent_steps: usize,
    /// [`Method::Default`] only: the result is rejected (the merge is kept, and the output
    /// says so) when its low frequencies moved more than this from the merge's, in stops
    /// (see [`low_frequency_change`]); deconvolution preserves local means, so a larger
    /// change means the kernels or the solve went wrong. `> 0`; default 0.19, calibrated on
    /// the fifteen dev evaluation brackets (natural images, 32-pixel blocks). With the
    /// present defaults (the final solve's [`DeblurParams::model_error`] 0.1) the six
    /// results that beat their merges score 0.049-0.149 (Desk-levin5 +0.58 dB PSNR-mu and
    /// StillLife-levin5 +0.76 dB / +0.095 SSIM-mu at 0.149 and 0.147, with 2 colour steps;
    /// the measure is the green channel's, which the colour steps leave), the three that
    /// would lose 0.6-6.6 dB score 0.232-0.48 (StillLife-camera3 0.48, Grace_Cathedral-
    /// camera3 0.40, Desk-camera3 0.232; earlier, a tripod bracket where spurious kernels
    /// were found lost 12.7 dB at 0.38): a margin of about a quarter either way, and a
    /// heuristic (the limit was 0.12 without the model error, whose levin5 results there
    /// scored 0.15-0.20 and lost to the merge on Desk); on the synthetic blocky scene of tests/deblur.rs (edges of
    /// 100:1 contrast) a result that gains 10 dB scores about 0.36.
    pub max_low_frequency_change: f64,
    /// Re-fit the response against the deblurred prediction (the paper's third step,
    /// section 3.5; [`response_step`]): [`Method::Paper`] after every iteration's latent
    /// step, [`Method::Default`] once, after the final full-resolution solve (its loop runs on
    /// a crop of the green channel only). Default true.
    pub refit_response: bool,
    /// After a first run, re-fit each frame's motion against the reference with the kernels
    /// ([`motion::refine_motion`]: both sides blurred by `K_i * K_r`, so that a difference of
    /// blur no longer biases the fit), then warp, merge and deblur again under the new
    /// motions ([`crate::pipeline::reconstruct`]; given motions are refined too; not with
    /// given kernels, nor without alignment). Default false: on the ten blurred dev brackets
    /// the rotations come within 0.05 degree of the truth on 25 of 30 frames instead of 12
    /// (median error 0.072 -> 0.010 degree) and the shifts within 0.5 px of the
    /// centroid-consistent truth on 14 instead of 9, but the results' scores move by noise
    /// (PSNR-mu +0.05 dB on average, SSIM-mu the same), for about twice the deblurring's time.
    pub refine_motion: bool,
    /// Seed of the response step's sample choice.
    pub seed: u64,
}

impl Default for DeblurParams {
    fn default() -> Self {
        DeblurParams {
            method: Method::Default,
            kernel_size: 31,
            max_iterations: 4,
            tolerance: 0.01,
            prior_weight: 5e-2,
            loop_prior_weight: 1e-5,
            latent_iterations: 25,
            final_iterations: 12,
            final_colour_iterations: 5,
            prior_exponent: 0.8,
            prior_edge_scale: 2.0,
            kernel_iterations: 100,
            kernel_regularisation: 1e-2,
            kernel_threshold: 0.1,
            blur_evidence: 0.8,
            min_kernel_radius: 1.5,
            reference_precision: 0.4,
            crop_size: 384,
            precondition: Preconditioner::Diagonal,
            model_error: 0.1,
            noise_shot: NoiseModel::default().shot,
            noise_read: NoiseModel::default().read,
            paper_lambda1: 5.0,
            paper_beta1: 0.8,
            paper_kernel_steps: 5,
            paper_lambda2: 3.0,
            paper_beta2: 0.8,
            paper_latent_steps: 10,
            max_low_frequency_change: 0.19,
            refit_response: true,
            refine_motion: false,
            seed: 0,
        }
    }
}

impl DeblurParams {
    /// The data weights' noise model ([`DeblurParams::noise_shot`], [`DeblurParams::noise_read`]).
    pub fn noise_model(&self) -> NoiseModel {
        NoiseModel {
            shot: self.noise_shot,
            read: self.noise_read,
        }
    }

    /// The paper's settings: [`Method::Paper`], 12 outer iterations.
    pub fn paper() -> Self {
        DeblurParams {
            method: Method::Paper,
            max_iterations: 12,
            ..Default::default()
        }
    }

    /// Checks every field's range; the error names the field, the value and the range.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidParameter(m));
        if self.kernel_size.is_multiple_of(2) || !(3..=101).contains(&self.kernel_size) {
            return bad(format!(
                "invalid kernel size {} (expected an odd number 3..=101)",
                self.kernel_size
            ));
        }
        for (name, v) in [
            ("max iterations", self.max_iterations),
            ("latent iterations", self.latent_iterations),
            ("final iterations", self.final_iterations),
            ("kernel iterations", self.kernel_iterations),
        ] {
            if !(1..=500).contains(&v) {
                return bad(format!("invalid {name} {v} (expected 1..=500)"));
            }
        }
        if !(self.prior_exponent > 0.0 && self.prior_exponent <= 2.0) {
            return Err(Error::InvalidParameter(format!(
                "invalid prior exponent {} (expected 0 < alpha <= 2)",
                self.prior_exponent
            )));
        }
        if !(self.prior_edge_scale > 0.0 && self.prior_edge_scale.is_finite()) {
            return Err(Error::InvalidParameter(format!(
                "invalid prior edge scale {} (expected > 0)",
                self.prior_edge_scale
            )));
        }
        if self.final_colour_iterations > 500 {
            return bad(format!(
                "invalid final colour iterations {} (expected 0..=500)",
                self.final_colour_iterations
            ));
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return bad(format!(
                "invalid tolerance {} (expected > 0)",
                self.tolerance
            ));
        }
        for (name, v) in [
            ("prior weight", self.prior_weight),
            ("loop prior weight", self.loop_prior_weight),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("invalid {name} {v} (expected > 0)"));
            }
        }
        if !(self.max_low_frequency_change.is_finite() && self.max_low_frequency_change > 0.0) {
            return bad(format!(
                "invalid max low frequency change {} (expected > 0 stops)",
                self.max_low_frequency_change
            ));
        }
        if !(self.model_error.is_finite() && (0.0..=10.0).contains(&self.model_error)) {
            return bad(format!(
                "invalid model error {} (expected 0..=10)",
                self.model_error
            ));
        }
        if !(self.kernel_regularisation.is_finite() && self.kernel_regularisation >= 0.0) {
            return bad(format!(
                "invalid kernel regularisation {} (expected >= 0)",
                self.kernel_regularisation
            ));
        }
        for (name, v) in [
            ("min kernel radius", self.min_kernel_radius),
            ("reference precision", self.reference_precision),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("invalid {name} {v} (expected a finite value >= 0)"));
            }
        }
        if !(self.blur_evidence > 0.0 && self.blur_evidence <= 1.0) {
            return bad(format!(
                "invalid blur evidence {} (expected 0 < b <= 1)",
                self.blur_evidence
            ));
        }
        if !(0.0..1.0).contains(&self.kernel_threshold) {
            return bad(format!(
                "invalid kernel threshold {} (expected 0 <= t < 1)",
                self.kernel_threshold
            ));
        }
        if self.crop_size < 4 * self.kernel_size {
            return bad(format!(
                "invalid crop size {} (expected >= 4 x kernel size = {})",
                self.crop_size,
                4 * self.kernel_size
            ));
        }
        for (name, v) in [
            ("noise shot", self.noise_shot),
            ("noise read", self.noise_read),
            ("paper lambda1", self.paper_lambda1),
            ("paper lambda2", self.paper_lambda2),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("invalid {name} {v} (expected >= 0)"));
            }
        }
        for (name, v) in [
            ("paper beta1", self.paper_beta1),
            ("paper beta2", self.paper_beta2),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 2.0) {
                return bad(format!("invalid {name} {v} (expected 0 < beta <= 2)"));
            }
        }
        Ok(())
    }
}

/// What [`deblur`] works on: the classic pipeline's aligned bracket and its results.
#[derive(Clone, Copy, Debug)]
pub struct DeblurInput<'a> {
    /// Aligned frames, code values in `[0, 255]`, short to long exposure, all one size.
    pub frames: &'a [Image],
    /// Per frame, 1 where the aligned pixel comes from inside the original frame.
    pub valid: &'a [Plane<u8>],
    /// Relative exposures (radiance = exposure(code) / exposure), short to long.
    pub exposures: &'a [f64],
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
    /// `crop_low_frequency_change` exceeds 1.5 times the limit (the full-resolution solve is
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
        Method::Default => default_method(input, params, progress)?,
        Method::Paper => paper_method(input, params, progress)?,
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
    if input.valid.len() != n || input.exposures.len() != n {
        return bad(format!(
            "deblur got {n} frames, {} masks and {} exposures (expected equal counts)",
            input.valid.len(),
            input.exposures.len()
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
    }
    if w < 8 || h < 8 {
        return bad(format!(
            "image {w}x{h} is too small to deblur (expected >= 8x8)"
        ));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// shared helpers

/// How far `b`'s low frequencies moved from `a`'s, in stops: the root mean square of
/// `log2(mean_b / mean_a)` over 32x32 blocks of the guide channel (about a default kernel's size), over the blocks where both
/// means are positive (a non-finite mean counts as a change of 10 stops). Deblurring
/// preserves local means (kernels sum to one), so a good result scores a few hundredths.
pub fn low_frequency_change(a: &Image, b: &Image) -> f64 {
    plane_low_frequency_change(a.guide_channel(), b.guide_channel())
}

/// [`low_frequency_change`] of two planes.
fn plane_low_frequency_change(ga: &Plane<f32>, gb: &Plane<f32>) -> f64 {
    let (w, h) = (ga.width().min(gb.width()), ga.height().min(gb.height()));
    let bs = 32;
    let (mut s, mut n) = (0.0f64, 0usize);
    for by in 0..h.div_ceil(bs) {
        for bx in 0..w.div_ceil(bs) {
            let (mut ma, mut mb) = (0.0f64, 0.0f64);
            for y in by * bs..((by + 1) * bs).min(h) {
                for x in bx * bs..((bx + 1) * bs).min(w) {
                    ma += ga.get(x, y) as f64;
                    mb += gb.get(x, y) as f64;
                }
            }
            if !(ma.is_finite() && mb.is_finite()) {
                s += 100.0;
                n += 1;
            } else if ma > 0.0 && mb > 0.0 {
                s += (mb / ma).log2().powi(2);
                n += 1;
            }
        }
    }
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt()
    }
}

/// RMS difference of two curves over codes 1..=254 and all channels, in stops.
fn curve_change(a: &ResponseCurve, b: &ResponseCurve) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for (ga, gb) in a.g.iter().zip(&b.g) {
        for z in 1..255 {
            s += ((gb[z] - ga[z]) / std::f64::consts::LN_2).powi(2);
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt()
    }
}

/// [`Method::Default`] rejects its result before the full-resolution solve when the loop's
/// crop moved the low frequencies more than this many times
/// [`DeblurParams::max_low_frequency_change`] (see the measurements where it is used; 1.5
/// with the limit 0.12 before the final solve had its model error).
pub const EARLY_REJECT: f64 = 2.5;

/// Samples and smoothness of the response step: those of the classic recovery's defaults.
const REFIT_SAMPLES: usize = 1000;
const REFIT_SMOOTHNESS: f64 = 50.0;

/// The response step (paper section 3.5): g re-fitted, per channel, to the exposures
/// `(E * K_i)(p) t_i` that the radiance `e(c, x, y)` (image coordinates, clamped at the
/// borders by the caller) and the kernels predict for frame i's code at pixel p, on
/// [`REFIT_SAMPLES`] pixels per channel from flat regions of the reference frame, valid in
/// every frame and spread over the codes ([`crate::response::sampling::select`], as the
/// classic recovery samples). Returns the curve anchored at green's `g(128) = 0` and the
/// offset (see [`crate::response::refit`]).
fn response_step(
    input: &DeblurInput,
    kernels: &[Kernel],
    e: &(dyn Fn(usize, usize, usize) -> f32 + Sync),
    seed: u64,
) -> Result<(ResponseCurve, f64)> {
    use crate::response::sampling;
    let (w, h) = (input.initial.width(), input.initial.height());
    let nc = input.initial.n_channels();
    let flat = sampling::flatness(&input.frames[input.reference]);
    // each kernel's non-zero taps as (dx, dy, value): out(p) = sum k(u, v) e(p - (u, v) + r)
    let taps: Vec<Vec<(isize, isize, f32)>> = kernels
        .iter()
        .map(|k| {
            let (size, r) = (k.size(), (k.size() / 2) as isize);
            (0..size * size)
                .filter(|&i| k.data()[i] != 0.0)
                .map(|i| {
                    (
                        (i % size) as isize - r,
                        (i / size) as isize - r,
                        k.data()[i],
                    )
                })
                .collect()
        })
        .collect();
    let obs: Vec<(Vec<u8>, Vec<f64>)> = (0..nc)
        .into_par_iter()
        .map(|c| {
            let idx = sampling::select(
                input.frames,
                input.valid,
                input.reference,
                &flat,
                c,
                REFIT_SAMPLES,
                seed,
            );
            let mut codes = Vec::with_capacity(idx.len() * input.frames.len());
            let mut log_x = Vec::with_capacity(codes.capacity());
            for &p in &idx {
                let (x, y) = ((p % w) as isize, (p / w) as isize);
                for (i, f) in input.frames.iter().enumerate() {
                    let z = sampling::round_code(f.channels[c].data()[p]).clamp(0.0, 255.0);
                    let mut v = 0.0f64;
                    for &(dx, dy, k) in &taps[i] {
                        let sx = (x - dx).clamp(0, w as isize - 1) as usize;
                        let sy = (y - dy).clamp(0, h as isize - 1) as usize;
                        v += k as f64 * e(c, sx, sy) as f64;
                    }
                    let v = v * input.exposures[i];
                    if v > 0.0 && v.is_finite() {
                        codes.push(z as u8);
                        log_x.push(v.ln());
                    }
                }
            }
            (codes, log_x)
        })
        .collect();
    crate::response::refit(&obs, REFIT_SMOOTHNESS)
}

/// A rectangular window of the image embedded with a margin in an FFT grid.
#[derive(Clone, Copy, Debug)]
struct Window {
    /// Top-left of the grid in image coordinates (may be negative).
    x0: isize,
    y0: isize,
    /// Grid size.
    gw: usize,
    gh: usize,
}

impl Window {
    /// The window covering image rect `(x, y, w, h)` plus `margin` on each side, grown to a
    /// fast FFT size.
    fn around(x: usize, y: usize, w: usize, h: usize, margin: usize) -> Window {
        let gw = next_fast_len(w + 2 * margin);
        let gh = next_fast_len(h + 2 * margin);
        Window {
            x0: x as isize - ((gw - w) / 2) as isize,
            y0: y as isize - ((gh - h) / 2) as isize,
            gw,
            gh,
        }
    }
    /// Copies `f(x, y)` for image pixels inside the grid, `outside` elsewhere.
    fn gather(
        &self,
        iw: usize,
        ih: usize,
        outside: f32,
        f: impl Fn(usize, usize) -> f32,
    ) -> Vec<f32> {
        let mut v = vec![outside; self.gw * self.gh];
        self.for_each_inside(iw, ih, |i, x, y| v[i] = f(x, y));
        v
    }
    /// Calls `f(grid index, x, y)` for every grid pixel inside the `iw x ih` image.
    fn for_each_inside(&self, iw: usize, ih: usize, mut f: impl FnMut(usize, usize, usize)) {
        for gy in 0..self.gh {
            let y = self.y0 + gy as isize;
            if y < 0 || y >= ih as isize {
                continue;
            }
            for gx in 0..self.gw {
                let x = self.x0 + gx as isize;
                if x < 0 || x >= iw as isize {
                    continue;
                }
                f(gy * self.gw + gx, x as usize, y as usize);
            }
        }
    }
    /// Like [`Window::gather`] but replicating the nearest image pixel outside.
    fn gather_clamped(&self, iw: usize, ih: usize, f: impl Fn(usize, usize) -> f32) -> Vec<f32> {
        let mut v = vec![0.0; self.gw * self.gh];
        for gy in 0..self.gh {
            let y = (self.y0 + gy as isize).clamp(0, ih as isize - 1) as usize;
            for gx in 0..self.gw {
                let x = (self.x0 + gx as isize).clamp(0, iw as isize - 1) as usize;
                v[gy * self.gw + gx] = f(x, y);
            }
        }
        v
    }
}

/// Per channel, per code: the data weight of a code before the exposure factor.
fn weight_tables(curve: &ResponseCurve, noise: &NoiseModel) -> Vec<[f32; 256]> {
    curve
        .g
        .iter()
        .map(|g| {
            let mut t = [0.0f32; 256];
            let w255 = noise_weight(g, 128, noise);
            for (z, v) in t.iter_mut().enumerate() {
                *v = (taper_low(z as f64) * noise_weight(g, z, noise) / w255) as f32;
            }
            t
        })
        .collect()
}

/// Observations of one channel on a window: `B_i / scale` and normalised weights.
struct Observations {
    b: Vec<Vec<f32>>,
    w: Vec<Vec<f32>>,
}

/// Builds the weighted observations of channel `c` on `win`. Weights: zero outside the image,
/// at invalid pixels and at clipped codes (the high taper uses the largest code over the
/// channels); elsewhere the noise model's inverse variance times `exposure^2`. They are
/// normalised so that the mean over the window's image pixels of `sum_i W_i` is 1 (`wnorm`
/// returns the factor so that other windows can share it when given). Written into
/// `reuse`'s vectors where given (an earlier channel's observations on the same window): the
/// same values, without fresh pages for every channel of the full-resolution solve (a page
/// fault per 4 KiB of ten image-sized grids).
fn observations(
    input: &DeblurInput,
    tables: &[[f32; 256]],
    c: usize,
    scale: f32,
    win: &Window,
    wnorm: Option<f64>,
    reuse: Option<Observations>,
) -> (Observations, f64) {
    let (iw, ih) = (input.initial.width(), input.initial.height());
    let n = input.frames.len();
    let len = win.gw * win.gh;
    let (mut b, mut w) = match reuse {
        Some(o) if o.b.len() == n => (o.b, o.w),
        _ => (vec![Vec::new(); n], vec![Vec::new(); n]),
    };
    // frames in parallel (each gather is independent; the same values for any thread count)
    b.par_iter_mut()
        .zip(w.par_iter_mut())
        .enumerate()
        .for_each(|(i, (bi, wi))| {
            let f = &input.frames[i];
            let e = input.exposures[i];
            let ch = &f.channels[c];
            let e2 = (e * e) as f32;
            let es = e as f32 * scale;
            // both grids in one pass over the window's rows (slices: no per-pixel bounds
            // checks or closure calls); the same values as gathering them one by one
            for v in [&mut *bi, &mut *wi] {
                v.clear();
                v.resize(len, 0.0);
            }
            let x0 = win.x0.max(0) as usize;
            let x1 = ((win.x0 + win.gw as isize).min(iw as isize)).max(0) as usize;
            if x1 <= x0 {
                return;
            }
            let gx0 = (x0 as isize - win.x0) as usize;
            let valid = input.valid[i].data();
            for gy in 0..win.gh {
                let y = win.y0 + gy as isize;
                if y < 0 || y >= ih as isize {
                    continue;
                }
                let y = y as usize;
                let row = gy * win.gw + gx0..gy * win.gw + gx0 + (x1 - x0);
                let src = y * iw + x0..y * iw + x1;
                let codes = &ch.data()[src.clone()];
                for (o, &z) in bi[row.clone()].iter_mut().zip(codes) {
                    *o = input.curve.exposure(c, z) / es;
                }
                let planes: Vec<&[f32]> =
                    f.channels.iter().map(|p| &p.data()[src.clone()]).collect();
                for (k, (o, (&z, &ok))) in wi[row]
                    .iter_mut()
                    .zip(codes.iter().zip(&valid[src.clone()]))
                    .enumerate()
                {
                    if ok == 0 {
                        continue;
                    }
                    let zmax = planes.iter().map(|p| p[k]).fold(0.0f32, f32::max);
                    let zi = z.round().clamp(0.0, 255.0) as usize;
                    *o = tables[c][zi] * taper_high(zmax as f64) as f32 * e2;
                }
            }
        });
    let norm = wnorm.unwrap_or_else(|| {
        let mut s = 0.0f64;
        let mut cnt = 0usize;
        win.for_each_inside(iw, ih, |i, _, _| {
            cnt += 1;
            for wi in &w {
                s += wi[i] as f64;
            }
        });
        if s > 0.0 {
            cnt as f64 / s
        } else {
            1.0
        }
    });
    w.par_iter_mut().for_each(|wi| {
        for v in wi.iter_mut() {
            *v = (*v as f64 * norm) as f32;
        }
    });
    (Observations { b, w }, norm)
}

/// The 99th percentile of the positive finite values (the radiance unit of the solves).
fn percentile99(p: &Plane<f32>) -> f32 {
    let mut v: Vec<f32> = p
        .data()
        .iter()
        .cloned()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    if v.is_empty() {
        return 1.0;
    }
    let k = ((v.len() - 1) as f64 * 0.99) as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    x.max(1e-20)
}

/// Box mean with radius `r` on a `w x h` grid (circular), separable: a running sum along each
/// row, then one down the columns (all columns at once, a row at a time).
fn box_blur(v: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    if r == 0 {
        return v.to_vec();
    }
    let n = (2 * r + 1) as f32;
    // the circular index `k - r` (mod len) of window position k
    let wrap = |k: usize, len: usize| (k + len - r % len) % len;
    let mut tmp = vec![0.0f32; w * h];
    // the columns entering and leaving the window at each x, and the rows at each y
    let (enter_x, leave_x): (Vec<usize>, Vec<usize>) =
        (0..w).map(|x| ((x + r + 1) % w, wrap(x, w))).unzip();
    tmp.par_chunks_mut(w)
        .zip(v.par_chunks(w))
        .for_each(|(out, row)| {
            let mut s: f32 = (0..=2 * r).map(|k| row[wrap(k, w)]).sum();
            for x in 0..w {
                out[x] = s / n;
                s += row[enter_x[x]] - row[leave_x[x]];
            }
        });
    let mut out = vec![0.0f32; w * h];
    // per column, the same running sum in the same order as one column at a time
    let mut s: Vec<f32> = (0..w)
        .map(|x| (0..=2 * r).map(|k| tmp[wrap(k, h) * w + x]).sum())
        .collect();
    for y in 0..h {
        let (enter, leave) = ((y + r + 1) % h, wrap(y, h));
        let o = &mut out[y * w..(y + 1) * w];
        let (te, tl) = (&tmp[enter * w..][..w], &tmp[leave * w..][..w]);
        for x in 0..w {
            o[x] = s[x] / n;
            s[x] += te[x] - tl[x];
        }
    }
    out
}

/// Forward differences (x, y) on a `w x h` grid; a difference is kept (weight 1) only where
/// both pixels have `valid > 0`.
fn gradients(v: &[f32], valid: &[f32], w: usize, h: usize) -> ([Vec<f32>; 2], [Vec<f32>; 2]) {
    let mut gx = vec![0.0f32; w * h];
    let mut gy = vec![0.0f32; w * h];
    let mut mx = vec![0.0f32; w * h];
    let mut my = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x + 1 < w {
                gx[i] = v[i + 1] - v[i];
                mx[i] = (valid[i] > 0.0 && valid[i + 1] > 0.0) as u8 as f32;
            }
            if y + 1 < h {
                gy[i] = v[i + w] - v[i];
                my[i] = (valid[i] > 0.0 && valid[i + w] > 0.0) as u8 as f32;
            }
        }
    }
    ([gx, gy], [mx, my])
}

/// 1 where every pixel within `r` (square) has `valid > 0`.
fn erode(valid: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let inv: Vec<f32> = valid.iter().map(|&v| (v <= 0.0) as u8 as f32).collect();
    let b = box_blur(&inv, w, h, r);
    b.iter().map(|&v| (v < 1e-4) as u8 as f32).collect()
}

/// The top-left corner of the `cw x ch` window of the image with the most strong, well-exposed
/// edges: per 8x8 block, the sum of `|grad log E0|` (clamped) over pixels measured by every
/// frame.
fn choose_crop(input: &DeblurInput, tables: &[[f32; 256]], cw: usize, ch: usize) -> (usize, usize) {
    let (w, h) = (input.initial.width(), input.initial.height());
    if cw >= w && ch >= h {
        return (0, 0);
    }
    let g = input.initial.guide_channel();
    let gc = if input.initial.n_channels() >= 3 {
        1
    } else {
        0
    };
    let bs = 8;
    let (bw, bh) = (w / bs, h / bs);
    let mut score = vec![0.0f64; bw * bh];
    for by in 0..bh {
        for bx in 0..bw {
            let mut s = 0.0;
            for y in by * bs..(by * bs + bs).min(h - 1) {
                for x in bx * bs..(bx * bs + bs).min(w - 1) {
                    let ok = input.frames.iter().enumerate().all(|(i, f)| {
                        let z = f.channels[gc].get(x, y).round().clamp(0.0, 255.0) as usize;
                        input.valid[i].get(x, y) > 0
                            && tables[gc][z] > 0.0
                            && taper_high(f.channels[gc].get(x, y) as f64) > 0.5
                    });
                    if !ok {
                        continue;
                    }
                    let l = |x: usize, y: usize| g.get(x, y).max(1e-12).ln();
                    let d = (l(x + 1, y) - l(x, y)).abs() + (l(x, y + 1) - l(x, y)).abs();
                    s += d.min(1.0) as f64;
                }
            }
            score[by * bw + bx] = s;
        }
    }
    let (nbx, nby) = ((cw / bs).min(bw).max(1), (ch / bs).min(bh).max(1));
    // integral image over blocks
    let mut ii = vec![0.0f64; (bw + 1) * (bh + 1)];
    for y in 0..bh {
        for x in 0..bw {
            ii[(y + 1) * (bw + 1) + x + 1] =
                score[y * bw + x] + ii[y * (bw + 1) + x + 1] + ii[(y + 1) * (bw + 1) + x]
                    - ii[y * (bw + 1) + x];
        }
    }
    let mut best = (f64::MIN, 0, 0);
    for y in 0..=(bh - nby) {
        for x in 0..=(bw - nbx) {
            let s = ii[(y + nby) * (bw + 1) + x + nbx]
                - ii[y * (bw + 1) + x + nbx]
                - ii[(y + nby) * (bw + 1) + x]
                + ii[y * (bw + 1) + x];
            if s > best.0 {
                best = (s, x, y);
            }
        }
    }
    let x = (best.1 * bs).min(w.saturating_sub(cw));
    let y = (best.2 * bs).min(h.saturating_sub(ch));
    (x, y)
}

/// Below this fraction of the merge's local minimum, or above this multiple of its local
/// maximum (over the kernel's footprint), a deconvolved value is an artefact and is clamped.
/// A sharp image's local extremes lie outside its blurred version's, but not by this much
/// except for features far smaller than the kernel; the clamp removes the isolated black and
/// coloured specks that the solve leaves in bright regions only the shortest frame measures
/// (dev memorial-camera3's windows).
const CLAMP_LOW: f32 = 0.5;
const CLAMP_HIGH: f32 = 4.0;

/// `v` clamped per pixel to `[CLAMP_LOW * min, CLAMP_HIGH * max]` of `merge` over the
/// `(2r+1)^2` window around it.
fn clamp_to_merge(v: &Plane<f32>, merge: &Plane<f32>, r: usize) -> Plane<f32> {
    let (lo, hi) = window_extremes(merge, r);
    let (w, h) = (v.width(), v.height());
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w.max(1))
        .zip(v.data().par_chunks(w.max(1)))
        .zip(lo.par_chunks(w.max(1)).zip(hi.par_chunks(w.max(1))))
        .for_each(|((o, vr), (lr, hr))| {
            for (((o, &x), &l), &u) in o.iter_mut().zip(vr).zip(lr).zip(hr) {
                let (a, b) = (l * CLAMP_LOW, u * CLAMP_HIGH);
                *o = if a.is_finite() && b.is_finite() && a <= b {
                    x.clamp(a, b)
                } else {
                    x
                };
            }
        });
    Plane::from_vec(w, h, out)
}

/// The minimum and the maximum of `p` over the `(2r+1)^2` window around each pixel (clamped
/// at the borders: only pixels inside count), row-major `w * h` each. Separable, each pass
/// the van Herk / Gil-Werman running extreme (three comparisons per pixel whatever `r`), rows
/// in parallel; the column pass runs on the transpose. NaNs are ignored as by `f32::min`.
fn window_extremes(p: &Plane<f32>, r: usize) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (p.width(), p.height());
    let lo = extreme_rows(p.data(), h, w, r, f32::min, f32::INFINITY);
    let hi = extreme_rows(p.data(), h, w, r, f32::max, f32::NEG_INFINITY);
    let (lo_t, hi_t) = (transpose(&lo, w, h), transpose(&hi, w, h));
    let lo = transpose(&extreme_rows(&lo_t, w, h, r, f32::min, f32::INFINITY), h, w);
    let hi = transpose(
        &extreme_rows(&hi_t, w, h, r, f32::max, f32::NEG_INFINITY),
        h,
        w,
    );
    (lo, hi)
}

/// [`running_extreme`] over each of the `n` rows of length `len` of `src`, rows in parallel.
/// Generic in `pick` so that the comparison is inlined (through a function pointer it was
/// not: `f32::min` and `f32::max` took 5 % of a forced 2000x1500 run's samples).
fn extreme_rows<F: Fn(f32, f32) -> f32 + Copy + Sync>(
    src: &[f32],
    n: usize,
    len: usize,
    r: usize,
    pick: F,
    id: f32,
) -> Vec<f32> {
    let mut out = vec![0.0f32; src.len()];
    out.par_chunks_mut(len.max(1))
        .zip(src.par_chunks(len.max(1)))
        .for_each_init(
            || {
                (
                    vec![0.0f32; len + 2 * r],
                    vec![0.0f32; len + 2 * r],
                    vec![0.0f32; len + 2 * r],
                )
            },
            |(pad, g, hs), (o, s)| running_extreme(s, o, r, pick, id, pad, g, hs),
        );
    debug_assert_eq!(out.len(), n * len);
    out
}

/// `out[i] = pick` of `s[i - r ..= i + r]` (clipped to the slice), by van Herk / Gil-Werman:
/// block-wise prefix and suffix extremes of the slice padded with `id` (the identity of
/// `pick`) by `r` on both sides. `pad`, `g`, `hs`: scratch of `s.len() + 2r`.
#[allow(clippy::too_many_arguments)]
fn running_extreme<F: Fn(f32, f32) -> f32>(
    s: &[f32],
    out: &mut [f32],
    r: usize,
    pick: F,
    id: f32,
    pad: &mut [f32],
    g: &mut [f32],
    hs: &mut [f32],
) {
    let n = s.len();
    let m = n + 2 * r;
    let k = 2 * r + 1;
    pad[..r].fill(id);
    pad[r..r + n].copy_from_slice(s);
    pad[r + n..m].fill(id);
    for b in (0..m).step_by(k) {
        let e = (b + k).min(m);
        g[b] = pad[b];
        for i in b + 1..e {
            g[i] = pick(g[i - 1], pad[i]);
        }
        hs[e - 1] = pad[e - 1];
        for i in (b..e - 1).rev() {
            hs[i] = pick(hs[i + 1], pad[i]);
        }
    }
    for (i, o) in out.iter_mut().enumerate() {
        // window pad[i .. i + k]
        *o = pick(hs[i], g[i + k - 1]);
    }
}

/// The transpose of a row-major `w x h` grid (`h x w` out), in 32 x 32 tiles, tile rows in
/// parallel.
fn transpose(v: &[f32], w: usize, h: usize) -> Vec<f32> {
    const T: usize = 32;
    let mut out = vec![0.0f32; w * h];
    // output rows (source columns) in bands of T, one task each
    out.par_chunks_mut((T * h).max(1))
        .enumerate()
        .for_each(|(bx, band)| {
            let x0 = bx * T;
            let x1 = (x0 + T).min(w);
            for y0 in (0..h).step_by(T) {
                let y1 = (y0 + T).min(h);
                for x in x0..x1 {
                    let row = &mut band[(x - x0) * h..(x - x0 + 1) * h];
                    for y in y0..y1 {
                        row[y] = v[y * w + x];
                    }
                }
            }
        });
    out
}

/// Moves every kernel and the grid image `e` (`gw x gh`) together so that the kernel-space
/// point `offset` (pixels from the kernels' centre) comes to the centre, to the nearest whole
/// pixel: each kernel shifted by s = -round(offset) and `e` by -s, so that K' * E' = K * E.
fn move_together(
    kernels: &mut [Kernel],
    e: &mut Vec<f32>,
    gw: usize,
    gh: usize,
    offset: (f64, f64),
) {
    let (sx, sy) = (-offset.0.round() as isize, -offset.1.round() as isize);
    if sx != 0 || sy != 0 {
        for k in kernels.iter_mut() {
            *k = k.shifted(sx, sy);
        }
        *e = roll(e, gw, gh, -sx, -sy);
    }
}

/// Rolls a grid image by an integer shift (circular).
fn roll(v: &[f32], w: usize, h: usize, dx: isize, dy: isize) -> Vec<f32> {
    let mut out = vec![0.0; v.len()];
    for y in 0..h {
        let ty = (y as isize + dy).rem_euclid(h as isize) as usize;
        for x in 0..w {
            let tx = (x as isize + dx).rem_euclid(w as isize) as usize;
            out[ty * w + tx] = v[y * w + x];
        }
    }
    out
}

fn rel_change(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let den: f64 = a.iter().map(|&x| (x as f64).powi(2)).sum();
    (num / den.max(1e-300)).sqrt()
}

/// [`rel_change`] over the pixels where `mask > 0`.
fn rel_change_where(a: &[f32], b: &[f32], mask: &[f32]) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for ((&x, &y), &m) in a.iter().zip(b).zip(mask) {
        if m > 0.0 {
            num += ((x - y) as f64).powi(2);
            den += (x as f64).powi(2);
        }
    }
    (num / den.max(1e-300)).sqrt()
}

fn kernel_rel_change(a: &Kernel, b: &Kernel) -> f64 {
    let rms: f64 =
        (a.data().iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / a.data().len() as f64).sqrt();
    a.rms_difference(b) / rms.max(1e-300)
}

// ---------------------------------------------------------------------------------------
// Method::Default

/// The precision below which (relative to the median of the positive precisions) a pixel
/// counts as unmeasured for the prior's weight and the pull towards the merge, in the loop
/// on the crop (see [`prior_terms`]).
const MEASURED_PRECISION: f32 = 1e-2;

/// The latent system's auxiliary terms on a window: prior weights `Omega` (the data precision
/// `sum_i W_i`; where a pixel is unmeasured, under `measured_precision` times the median
/// precision, the mean of the measured pixels within the kernel radius) and the weak pull
/// towards the merge where nothing is measured.
fn prior_terms(
    obs: &Observations,
    gw: usize,
    gh: usize,
    r: usize,
    measured_precision: f32,
) -> ([Vec<f32>; 2], Vec<f32>) {
    let mut p = vec![0.0f32; gw * gh];
    p.par_chunks_mut(gw).enumerate().for_each(|(y, row)| {
        for wi in &obs.w {
            for (a, &b) in row.iter_mut().zip(&wi[y * gw..(y + 1) * gw]) {
                *a += b;
            }
        }
    });
    // a pixel counts as measured when its precision is at least MEASURED_PRECISION of the
    // median: the hat weights of nearly clipped codes reach 1e-9 of it, and a pixel held by so
    // little data and a prior of the same weight is all but free (on memorial-camera3 a few
    // dozen such crop pixels ran off to 1e4 times the image's range in 25 CG steps, and the
    // kernels were fitted to that). The loop on the crop uses MEASURED_PRECISION; the final
    // solve keeps every positive precision as measured (0), where the result is clamped to
    // the merge's local range anyway. Measured on the dev brackets, mean PSNR-mu: camera3
    // 25.41 -> 25.55 dB (memorial-camera3 28.27 -> 28.97), levin5 25.53 -> 25.53; with the
    // floor in the final solve too, 25.54 / 25.52 and the synthetic bracket of tests/deblur.rs
    // 31.6 -> 28.3 dB (crop only: 31.1); a floor of 1e-3 gave 25.57 / 24.89.
    let floor = if measured_precision <= 0.0 {
        0.0
    } else {
        let mut pos: Vec<f32> = p.iter().copied().filter(|&v| v > 0.0).collect();
        if pos.is_empty() {
            0.0
        } else {
            let mid = pos.len() / 2;
            let (_, m, _) = pos.select_nth_unstable_by(mid, f32::total_cmp);
            *m * measured_precision
        }
    };
    let measured = |v: f32| v > 0.0 && v >= floor;
    // where nothing is measured, the mean precision of the measured pixels nearby (a box
    // blur of the precision itself would spread the huge weights of dark pixels into bright
    // neighbours and over-smooth them)
    let ind: Vec<f32> = p.iter().map(|&v| measured(v) as u8 as f32).collect();
    let (bp, bi) = (
        box_blur(&p, gw, gh, r.max(1)),
        box_blur(&ind, gw, gh, r.max(1)),
    );
    let omega: Vec<f32> = p
        .iter()
        .zip(bp.iter().zip(&bi))
        .map(|(&v, (&s, &c))| {
            if measured(v) {
                v
            } else if c > 1e-3 {
                (s / c).max(0.02)
            } else {
                0.02
            }
        })
        .collect();
    // a gradient's weight is the smaller precision of its two pixels: a dark pixel's huge
    // precision must not pull its bright neighbour across an edge
    let mut ox = vec![0.0f32; gw * gh];
    let mut oy = vec![0.0f32; gw * gh];
    ox.par_chunks_mut(gw)
        .zip(oy.par_chunks_mut(gw))
        .enumerate()
        .for_each(|(y, (rx, ry))| {
            let row = &omega[y * gw..(y + 1) * gw];
            let below = &omega[((y + 1) % gh) * gw..][..gw];
            for x in 0..gw {
                rx[x] = row[x].min(row[(x + 1) % gw]);
                ry[x] = row[x].min(below[x]);
            }
        });
    // pull strength: a tenth of the nearby precision where no frame measures the pixel (all
    // clipped, or the padding), nothing elsewhere
    let mu: Vec<f32> = p
        .iter()
        .map(|&v| if measured(v) { 0.0 } else { 1e-3 })
        .collect();
    ([ox, oy], mu)
}

struct CropState {
    win: Window,
    fft: Fft2,
    obs: Observations,
    /// where the crop's equations are valid for kernel estimation (inside the image)
    inside: Vec<f32>,
}

fn default_method(
    input: &DeblurInput,
    params: &DeblurParams,
    progress: &mut dyn FnMut(Event),
) -> Result<(DeblurOutput, f64)> {
    let (w, h) = (input.initial.width(), input.initial.height());
    let n = input.frames.len();
    let nc = input.initial.n_channels();
    let gc = if nc >= 3 { 1 } else { 0 };
    let ks = params.kernel_size;
    let r = ks / 2;
    let noise = params.noise_model();
    let tables = weight_tables(input.curve, &noise);
    let scales: Vec<f32> = input.initial.channels.iter().map(percentile99).collect();
    let shortest = (0..n)
        .min_by(|&a, &b| input.exposures[a].total_cmp(&input.exposures[b]))
        .unwrap_or(0);

    // ---- the crop the loop runs on ----
    let cw = params.crop_size.min(w);
    let ch = params.crop_size.min(h);
    let (cx, cy) = choose_crop(input, &tables, cw, ch);
    let win = Window::around(cx, cy, cw, ch, 2 * r + 2);
    let (obs, _) = observations(input, &tables, gc, scales[gc], &win, None, None);
    let inside = win.gather(w, h, 0.0, |_, _| 1.0);
    let crop = CropState {
        fft: Fft2::new(win.gw, win.gh),
        win,
        obs,
        inside,
    };
    let (gw, gh) = (crop.win.gw, crop.win.gh);
    let (omega, mu) = prior_terms(&crop.obs, gw, gh, r, MEASURED_PRECISION);
    let fill = crop.win.gather_clamped(w, h, |x, y| {
        input.initial.channels[gc].get(x, y) / scales[gc]
    });
    let mut e = fill.clone();

    let mut kernels: Vec<Kernel> = vec![Kernel::delta(ks); n];
    let mut records = Vec::new();
    let kparams = kernel::GradientKernelParams {
        gamma: params.kernel_regularisation,
        iterations: params.kernel_iterations,
        threshold: params.kernel_threshold,
    };
    // frames by exposure, short to long
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| input.exposures[a].total_cmp(&input.exposures[b]));
    let _ = shortest;
    let latent_crop = |active: &[usize], kernels: &[Kernel], e: &mut Vec<f32>| -> f64 {
        let kspec: Vec<Vec<_>> = active
            .iter()
            .map(|&i| {
                crop.fft
                    .kernel_spectrum(kernels[i].data(), kernels[i].size())
            })
            .collect();
        let sys = latent::WeightedSystem {
            fft: &crop.fft,
            b: active.iter().map(|&i| crop.obs.b[i].as_slice()).collect(),
            w: active.iter().map(|&i| crop.obs.w[i].as_slice()).collect(),
            k: kspec.iter().map(|v| v.as_slice()).collect(),
            shift: active.iter().map(|&i| kernels[i].single_tap()).collect(),
            lambda: params.loop_prior_weight as f32,
            omega: [&omega[0], &omega[1]],
            mu: &mu,
            fill: &fill,
        };
        latent::solve_weighted(&sys, e, params.latent_iterations, 1e-4, params.precondition);
        sys.data_energy(e) / (gw * gh) as f64
    };
    let estimate = |i: usize, sharp: &[f32], sharp_ok: &[f32], init: &Kernel| -> Kernel {
        let valid: Vec<f32> = crop.obs.w[i]
            .iter()
            .zip(&crop.inside)
            .map(|(&v, &ins)| ((v > 0.0) && ins > 0.0) as u8 as f32)
            .collect();
        let (sg, _) = gradients(sharp, &crop.inside, gw, gh);
        let (bg, bm) = gradients(&crop.obs.b[i], &valid, gw, gh);
        let mask: [Vec<f32>; 2] =
            [0, 1].map(|d| bm[d].iter().zip(sharp_ok).map(|(a, b)| a * b).collect());
        let est = kernel::estimate_gradients(
            &crop.fft,
            [&sg[0], &sg[1]],
            [&bg[0], &bg[1]],
            [&mask[0], &mask[1]],
            init,
            &kparams,
        );
        // no-blur test: a frame whose estimate explains little more than the delta does is
        // taken as sharp (fitting noise with size^2 taps lowers the residual a few percent)
        if est.residual > params.blur_evidence * est.delta_residual
            || est.kernel.rms_radius() < params.min_kernel_radius
        {
            Kernel::delta(init.size())
        } else {
            est.kernel
        }
    };
    let inside_ok = erode(&crop.inside, gw, gh, r + 1);
    // Required fraction of a kernel footprint measured by the shorter frames for an equation
    // of the first pass. Measured on the synthetic bracket: 0.9 leaves too few equations for
    // the short frames, and 0 and 0.5 score the same, so 0.5.
    let footprint: f32 = 0.5;
    for it in 0..params.max_iterations {
        if let Some(c) = input.cancel {
            c.check()?;
        }
        let t0 = Instant::now();
        let old_kernels = kernels.clone();
        if it == 0 {
            // the short frames are the least blurred: the shortest frame's kernel stays the
            // delta, and each longer frame's kernel is estimated against the sharp estimate
            // made of the frames shorter than it (their kernels already known), on the pixels
            // where those frames measure 90% of the kernel's footprint (elsewhere the sharp
            // estimate is the merge, made of the long frames themselves, which would pull their
            // kernels to the delta)
            for j in 1..n {
                let active = &order[..j];
                let mut sharp = fill.clone();
                latent_crop(active, &kernels, &mut sharp);
                let mut sum_w = vec![0.0f32; gw * gh];
                for &i in active {
                    for (a, &w) in sum_w.iter_mut().zip(&crop.obs.w[i]) {
                        *a += w;
                    }
                }
                let i = order[j];
                let q = params.reference_precision as f32;
                let measured: Vec<f32> = sum_w
                    .iter()
                    .zip(crop.inside.iter().zip(&crop.obs.w[i]))
                    .map(|(&w, (&ins, &wi))| (ins > 0.0 && w > 0.0 && w >= q * wi) as u8 as f32)
                    .collect();
                let frac = box_blur(&measured, gw, gh, r);
                let ok: Vec<f32> = inside_ok
                    .iter()
                    .zip(&frac)
                    .map(|(&o, &f)| if f >= footprint { o } else { 0.0 })
                    .collect();
                kernels[i] = estimate(i, &sharp, &ok, &kernels[i]);
            }
        } else {
            // the shortest frame's kernel stays the delta: it anchors E's geometry and
            // sharpness (re-estimating it lets blur leak from the long frames into it)
            // the frames' estimates are independent: one task each (coarser than the FFTs'
            // own row parallelism on the small crop grid; same result for any thread count)
            let new: Vec<(usize, Kernel)> = order[1..]
                .par_iter()
                .map(|&i| (i, estimate(i, &e, &inside_ok, &kernels[i])))
                .collect();
            for (i, k) in new {
                kernels[i] = k;
            }
        }
        // re-centre together: the mean centroid to the centre, E shifted to match
        let (mut mx, mut my) = (0.0, 0.0);
        for k in &kernels {
            let (x, y) = k.centroid();
            mx += x - r as f64;
            my += y - r as f64;
        }
        move_together(&mut kernels, &mut e, gw, gh, (mx / n as f64, my / n as f64));
        // latent step on the crop, every frame
        let e_old = e.clone();
        let energy = latent_crop(&order, &kernels, &mut e);
        let kernel_change = kernels
            .iter()
            .zip(&old_kernels)
            .map(|(a, b)| kernel_rel_change(a, b))
            .fold(0.0, f64::max);
        // over the image pixels only: the padding around the crop is unobserved, and there
        // the solution is free to drift (it made this measure 0.9-590 on converged dev runs)
        let radiance_change = rel_change_where(&e, &e_old, &crop.inside);
        records.push(IterationRecord {
            energy,
            kernel_change,
            radiance_change,
            ms: t0.elapsed().as_secs_f64() * 1e3,
        });
        progress(Event::Advance {
            stage: Stage::Deblur,
            done: it + 1,
        });
        // the first pass, which estimates each frame against the shorter ones alone, is the
        // one most able to see blur: where it finds none in any frame, a second pass against
        // the radiance made of all of them (the long frames included, pulling their kernels
        // to the delta) would not either; a tripod bracket stops there
        if (it > 0 || kernels.iter().all(Kernel::is_delta))
            && kernel_change < params.tolerance
            && radiance_change < params.tolerance
        {
            break;
        }
    }

    // the result in the reference photo's geometry: E and every kernel moved together by one
    // whole-pixel shift (their products unchanged) so that the reference frame's kernel has
    // its centroid at the centre. The loop's re-centring puts the kernels' mean centroid
    // there instead, which leaves E wherever the frames' alignment to the blurred reference
    // anchored it (on dev memorial-levin5, 5 px from the truth's geometry); the merge, which
    // the guard compares E with and the final solve starts from, is in the reference's
    // geometry (every frame aligned to it). On the dev brackets: memorial-levin5 +0.86 dB
    // PSNR-mu, memorial-camera3 +0.20, MtTamWest-levin5 -0.10, the rest unchanged. (Reading
    // the loop-geometry solve out shifted instead, started from the merge 1-2 px off it,
    // lost up to 1.4 dB there.)
    let (rx, ry) = kernels[input.reference].centroid();
    move_together(&mut kernels, &mut e, gw, gh, (rx - r as f64, ry - r as f64));
    // the loop's radiance against the merge on the crop's image pixels
    let crop_low_frequency_change = {
        let (x0, y0) = (cx as isize - crop.win.x0, cy as isize - crop.win.y0);
        let m = &input.initial.channels[gc];
        let a = Plane::from_fn(cw, ch, |x, y| m.get(cx + x, cy + y));
        let b = Plane::from_fn(cw, ch, |x, y| {
            e[(y0 as usize + y) * gw + x0 as usize + x] * scales[gc]
        });
        plane_low_frequency_change(&a, &b)
    };
    // the crop predicts the guard, loosely: on the dev evaluation brackets the loop's crop
    // measure is 0.051-0.106 stops on the four results that were always accepted, 0.283
    // and 0.357 on the two that the model error turned good (Desk- and StillLife-levin5;
    // 0.149 and 0.147 at full resolution), 0.367 on Desk-camera3 (rejected at full
    // resolution, 0.232) and 0.648-1.685 on the two others the guard rejects; well over
    // the limit there (the 2000x1500 speed case: 0.727), the full-resolution solve would
    // only be thrown away
    let limit = EARLY_REJECT * params.max_low_frequency_change;
    if crop_low_frequency_change.is_nan() || crop_low_frequency_change > limit {
        return Ok((
            merge_output(input, kernels, records, crop_low_frequency_change, true),
            0.0,
        ));
    }
    // ---- final full-resolution solve, every channel ----
    if let Some(c) = input.cancel {
        c.check()?;
    }
    // no frame shows blur: there is nothing to deconvolve, and the solve's prior would only
    // smooth the merge (a tripod bracket must come out as the classic merge)
    if kernels.iter().all(Kernel::is_delta) {
        return Ok((
            merge_output(input, kernels, records, crop_low_frequency_change, false),
            0.0,
        ));
    }
    let t0 = Instant::now();
    let (radiance, final_energy, final_change) =
        solve_full(input, &kernels, params, &tables, &scales);
    // the response step, once, against the full-resolution prediction of every channel (a
    // curve the data cannot determine leaves the input curve)
    let (curve, offset) = if params.refit_response {
        response_step(
            input,
            &kernels,
            &|c, x, y| radiance.channels[c].get(x, y),
            params.seed,
        )
        .unwrap_or_else(|_| (input.curve.clone(), 0.0))
    } else {
        (input.curve.clone(), 0.0)
    };
    records.push(IterationRecord {
        energy: final_energy,
        kernel_change: 0.0,
        radiance_change: final_change,
        ms: t0.elapsed().as_secs_f64() * 1e3,
    });
    Ok((
        DeblurOutput {
            radiance,
            kernels,
            curve,
            response_change: 0.0,
            iterations: records,
            low_frequency_change: 0.0,
            crop_low_frequency_change,
            rejected: false,
            rejected_early: false,
        },
        offset,
    ))
}

/// [`Method::Default`]'s output when it hands back the merge and the input curve after its
/// loop: rejected early on the crop (`low_frequency_change` is then the crop's), or every
/// kernel the delta (nothing to deconvolve).
fn merge_output(
    input: &DeblurInput,
    kernels: Vec<Kernel>,
    iterations: Vec<IterationRecord>,
    crop_low_frequency_change: f64,
    rejected_early: bool,
) -> DeblurOutput {
    DeblurOutput {
        radiance: input.initial.clone(),
        kernels,
        curve: input.curve.clone(),
        response_change: 0.0,
        iterations,
        low_frequency_change: if rejected_early {
            crop_low_frequency_change
        } else {
            0.0
        },
        crop_low_frequency_change,
        rejected: rejected_early,
        rejected_early,
    }
}

/// The latent step alone at full resolution (non-blind deconvolution): the sharp radiance of
/// every channel given one kernel per frame, with [`Method::Default`]'s weighted data term,
/// prior and conjugate gradients (`params.final_iterations` steps from the initial merge).
pub fn deconvolve(input: &DeblurInput, kernels: &[Kernel], params: &DeblurParams) -> Result<Image> {
    check_given(input, kernels, params)?;
    let noise = params.noise_model();
    let tables = weight_tables(input.curve, &noise);
    let scales: Vec<f32> = input.initial.channels.iter().map(percentile99).collect();
    Ok(solve_full(input, kernels, params, &tables, &scales).0)
}

/// Full-resolution weighted solve of every channel; returns the radiance, the green data
/// energy and the relative change from the initial merge.
fn solve_full(
    input: &DeblurInput,
    kernels: &[Kernel],
    params: &DeblurParams,
    tables: &[[f32; 256]],
    scales: &[f32],
) -> (Image, f64, f64) {
    let (w, h) = (input.initial.width(), input.initial.height());
    let nc = input.initial.n_channels();
    let gc = if nc >= 3 { 1 } else { 0 };
    let ks = kernels.iter().map(|k| k.size()).max().unwrap_or(1);
    let r = ks / 2;
    let fwin = Window::around(0, 0, w, h, r + 2);
    let ffft = Fft2::new(fwin.gw, fwin.gh);
    let kspec: Vec<Vec<_>> = kernels
        .iter()
        .map(|k| ffft.kernel_spectrum(k.data(), k.size()))
        .collect();
    let noise = params.noise_model();
    let mut channels: Vec<Option<Plane<f32>>> = vec![None; nc];
    let mut final_energy = 0.0;
    let mut final_change = 0.0;
    // green first: its solution's ratio to its merge starts the other channels
    let order: Vec<usize> = std::iter::once(gc)
        .chain((0..nc).filter(|&c| c != gc))
        .collect();
    let sparse = params.prior_exponent < 2.0;
    // the previous channel's observation grids, written over by the next channel's
    let mut spare: Option<Observations> = None;
    for c in order {
        let scale = scales[c];
        let (mut obs, norm) = observations(input, tables, c, scale, &fwin, None, spare.take());
        let fill =
            fwin.gather_clamped(w, h, |x, y| input.initial.channels[c].get(x, y) / scales[c]);
        if params.model_error > 0.0 {
            let kappa = variance_unit(&input.curve.g[c], &noise, scale, norm);
            let merge = Plane::from_vec(fwin.gw, fwin.gh, fill.clone());
            for (wi, k) in obs.w.iter_mut().zip(kernels) {
                model_error_weights(wi, &merge, k, params.model_error as f32, kappa);
            }
        }
        // the prior's precision weights from the weights with the model error (a prior from
        // the noise alone, relatively stronger where the model error lowers the data weights,
        // smoothed StillLife-levin5 and memorial to 0.03-0.10 SSIM-mu below it)
        let (mut omega, mu) = prior_terms(&obs, fwin.gw, fwin.gh, r, 0.0);
        let mut e = fill.clone();
        let mut iterations = params.final_iterations;
        // the green solve's right-hand side and diagonal, kept across its reweighting
        let mut prepared = None;
        if let Some(g) = &channels[gc].as_ref().filter(|_| c != gc) {
            // start from the merge times the green solution's ratio to the green merge
            let mg = &input.initial.channels[gc];
            fwin.for_each_inside(w, h, |i, x, y| {
                let f = mg.get(x, y);
                if f > 1e-6 * scales[gc] {
                    e[i] *= (g.get(x, y) / f).clamp(0.25, 4.0);
                }
            });
            iterations = params.final_colour_iterations;
            if sparse {
                reweight_prior(&mut omega, &e, fwin.gw, fwin.gh, params);
            }
        } else if sparse {
            // green: half the steps with the quadratic prior, then reweighted on that solution
            let first = iterations / 2;
            let sys = latent::WeightedSystem {
                fft: &ffft,
                b: obs.b.iter().map(|v| v.as_slice()).collect(),
                w: obs.w.iter().map(|v| v.as_slice()).collect(),
                k: kspec.iter().map(|v| v.as_slice()).collect(),
                shift: kernels.iter().map(Kernel::single_tap).collect(),
                lambda: params.prior_weight as f32,
                omega: [&omega[0], &omega[1]],
                mu: &mu,
                fill: &fill,
            };
            let p = sys.prepare(params.precondition);
            latent::solve_weighted_with(&sys, &mut e, first, 1e-4, params.precondition, Some(&p));
            drop(sys);
            reweight_prior(&mut omega, &e, fwin.gw, fwin.gh, params);
            iterations -= first;
            prepared = Some(p);
        }
        let sys = latent::WeightedSystem {
            fft: &ffft,
            b: obs.b.iter().map(|v| v.as_slice()).collect(),
            w: obs.w.iter().map(|v| v.as_slice()).collect(),
            k: kspec.iter().map(|v| v.as_slice()).collect(),
            shift: kernels.iter().map(Kernel::single_tap).collect(),
            lambda: params.prior_weight as f32,
            omega: [&omega[0], &omega[1]],
            mu: &mu,
            fill: &fill,
        };
        latent::solve_weighted_with(
            &sys,
            &mut e,
            iterations,
            1e-4,
            params.precondition,
            prepared.as_ref(),
        );
        drop(prepared);
        if c == gc {
            final_energy = sys.data_energy(&e) / (fwin.gw * fwin.gh) as f64;
            final_change = rel_change(&e, &fill);
        }
        let s = scales[c];
        let mut data = vec![0.0f32; w * h];
        data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let gy = (y as isize - fwin.y0) as usize;
            for (x, o) in row.iter_mut().enumerate() {
                let gx = (x as isize - fwin.x0) as usize;
                *o = (e[gy * fwin.gw + gx] * s).max(0.0);
            }
        });
        let plane = Plane::from_vec(w, h, data);
        // the solve's grids are no longer needed (lower peak memory for the clamp); the
        // observations' are kept for the next channel (the clamp needs less than the solve)
        drop(sys);
        drop((omega, mu, fill, e));
        spare = Some(obs);
        channels[c] = Some(clamp_to_merge(&plane, &input.initial.channels[c], r));
    }
    drop(spare);
    (
        Image::from_planes(channels.into_iter().flatten().collect()),
        final_energy,
        final_change,
    )
}

/// The variance of an observation of weight 1 in [`observations`]' units, `kappa`: an
/// observation `b = exp(g(z)) / (exposure scale)` of weight `w` has the noise variance
/// `kappa / w`. The weight tables are the noise model's inverse variance of the full-scale
/// exposure `x = exp(g(z) - g(255))` relative to code 128's, times `exposure^2`, and
/// normalised by `norm`; so `kappa = var_x(128) exp(2 g(255)) norm / scale^2`.
fn variance_unit(g: &[f64; 256], noise: &NoiseModel, scale: f32, norm: f64) -> f32 {
    let var128 = 1.0 / noise_weight(g, 128, noise);
    let g255 = g[255].exp();
    (var128 * g255 * g255 * norm / (scale as f64 * scale as f64)) as f32
}

/// The kernel's reach: the largest distance (Chebyshev, whole pixels, rounded up) of a
/// non-zero tap from its centroid.
fn kernel_reach(k: &Kernel) -> usize {
    let (cx, cy) = k.centroid();
    let mut reach = 0usize;
    for y in 0..k.size() {
        for x in 0..k.size() {
            if k.get(x, y) > 0.0 {
                let d = (x as f64 - cx).abs().max((y as f64 - cy).abs()).ceil();
                reach = reach.max(d as usize);
            }
        }
    }
    reach
}

/// A blurred frame's data weights `w` (on a grid, in [`observations`]' units, `kappa` from
/// [`variance_unit`]) with the model error of its kernel `k` added to their variance:
/// `w / (1 + w (eps D)^2 / kappa)`, `D` the range (maximum minus minimum) of `merge` (on the
/// same grid and scale) over the kernel's reach around each pixel. A kernel
/// error `dK` sums to zero, so it mispredicts by `dK * E`, nothing on flat ground and up to
/// about `|dK|_1 D / 2` beside an edge of height `D`. The delta's weights are unchanged.
fn model_error_weights(w: &mut [f32], merge: &Plane<f32>, k: &Kernel, eps: f32, kappa: f32) {
    if k.is_delta() || !(eps > 0.0 && kappa > 0.0) {
        return;
    }
    let (lo, hi) = window_extremes(merge, kernel_reach(k).max(1));
    w.par_iter_mut()
        .zip(lo.par_iter().zip(hi.par_iter()))
        .for_each(|(v, (&l, &u))| {
            let d = (u - l) * eps;
            *v /= 1.0 + *v * d * d / kappa;
        });
}

/// The sparse prior's reweighting (see [`DeblurParams::prior_exponent`]): each gradient
/// weight `omega[d]` times `(1 + q / (s^2 m))^((alpha - 2) / 2)` with `q = g^2 omega[d]`,
/// `g` the forward difference of `e` in direction `d` (circular, as the system's) and `m`
/// the median of `q` over the grid (the data weights are relative, not inverse variances:
/// the median precision-weighted gradient, mostly noise and texture, sets the unit).
fn reweight_prior(omega: &mut [Vec<f32>; 2], e: &[f32], gw: usize, gh: usize, p: &DeblurParams) {
    let ex = ((p.prior_exponent - 2.0) / 2.0) as f32;
    let q = |o: &[f32], i: usize, j: usize| {
        let g = e[j] - e[i];
        g * g * o[i]
    };
    // the median of q over a fixed subsample (every 7th pixel, both directions)
    let mut sample: Vec<f32> = Vec::with_capacity(2 * gw * gh / 7 + 2);
    for i in (0..gw * gh).step_by(7) {
        let (x, y) = (i % gw, i / gw);
        sample.push(q(&omega[0], i, y * gw + (x + 1) % gw));
        sample.push(q(&omega[1], i, ((y + 1) % gh) * gw + x));
    }
    let mid = sample.len() / 2;
    let m = if sample.is_empty() {
        0.0
    } else {
        *sample.select_nth_unstable_by(mid, f32::total_cmp).1
    };
    if !(m > 0.0 && m.is_finite()) {
        return;
    }
    let inv = (1.0 / (p.prior_edge_scale * p.prior_edge_scale * m as f64)) as f32;
    let [ox, oy] = omega;
    ox.par_chunks_mut(gw)
        .zip(oy.par_chunks_mut(gw))
        .enumerate()
        .for_each(|(y, (rx, ry))| {
            let yn = (y + 1) % gh;
            for x in 0..gw {
                let v = e[y * gw + x];
                let gx = e[y * gw + (x + 1) % gw] - v;
                let gy = e[yn * gw + x] - v;
                rx[x] *= (1.0 + gx * gx * rx[x] * inv).powf(ex);
                ry[x] *= (1.0 + gy * gy * ry[x] * inv).powf(ex);
            }
        });
}

// ---------------------------------------------------------------------------------------
// Method::Paper

fn paper_method(
    input: &DeblurInput,
    params: &DeblurParams,
    progress: &mut dyn FnMut(Event),
) -> Result<(DeblurOutput, f64)> {
    let (w, h) = (input.initial.width(), input.initial.height());
    let n = input.frames.len();
    let nc = input.initial.n_channels();
    let gc = if nc >= 3 { 1 } else { 0 };
    let ks = params.kernel_size;
    let r = ks / 2;
    let win = Window::around(0, 0, w, h, r + 1);
    let fft = Fft2::new(win.gw, win.gh);
    // observations B_i = g(Z_i)/dt_i, edges repeated into the padding, no weights
    let observe = |curve: &ResponseCurve| -> Vec<Vec<Vec<_>>> {
        (0..nc)
            .map(|c| {
                (0..n)
                    .map(|i| {
                        let p = &input.frames[i].channels[c];
                        let e = input.exposures[i] as f32;
                        let v = win.gather_clamped(w, h, |x, y| curve.exposure(c, p.get(x, y)) / e);
                        let mut s = fft.new_spectrum();
                        fft.forward(&v, &mut s);
                        s
                    })
                    .collect()
            })
            .collect()
    };
    // g starts as the recovered curve, not the paper's linear one: a linear start on a
    // gamma-encoded bracket makes the first kernels and E fit the wrong exposures
    let mut curve = input.curve.clone();
    let mut b_spec = observe(&curve);
    let mut es: Vec<Vec<f32>> = (0..nc)
        .map(|c| win.gather_clamped(w, h, |x, y| input.initial.channels[c].get(x, y)))
        .collect();
    let init_mean: Vec<f64> = es
        .iter()
        .map(|e| e.iter().map(|&v| v as f64).sum::<f64>() / e.len() as f64)
        .collect();
    let mut kernels = vec![Kernel::delta(ks); n];
    let mut records = Vec::new();
    let mut first_energy = None;
    for it in 0..params.max_iterations {
        if let Some(c) = input.cancel {
            c.check()?;
        }
        let t0 = Instant::now();
        let old_k = kernels.clone();
        let e_old = es[gc].clone();
        // kernels from green
        let mut eg = fft.new_spectrum();
        fft.forward(&es[gc], &mut eg);
        for i in 0..n {
            kernels[i] = kernel::landweber_fourier(
                &fft,
                &eg,
                &b_spec[gc][i],
                &kernels[i],
                params.paper_lambda1,
                params.paper_beta1,
                params.paper_kernel_steps,
            );
        }
        let kspec: Vec<Vec<_>> = kernels
            .iter()
            .map(|k| fft.kernel_spectrum(k.data(), ks))
            .collect();
        for c in 0..nc {
            latent::landweber_fourier(
                &fft,
                &mut es[c],
                &b_spec[c],
                &kspec,
                params.paper_lambda2,
                params.paper_beta2,
                params.paper_latent_steps,
            );
            // irradiance scaling (section 3.6)
            let m = es[c].iter().map(|&v| v as f64).sum::<f64>() / es[c].len() as f64;
            if m > 0.0 {
                let s = (init_mean[c] / m) as f32;
                es[c].iter_mut().for_each(|v| *v *= s);
            }
        }
        // g against (E * K_i) dt_i (section 3.5), then B_i from the new g. Inside the loop g
        // keeps the scale of the fit (E's, which the irradiance scaling holds at the initial
        // mean); the scale is fixed once, at the end (green's g(128) = 0, E rescaled to match)
        if params.refit_response {
            let grid = |c: usize, x: usize, y: usize| {
                let gx = (x as isize - win.x0) as usize;
                let gy = (y as isize - win.y0) as usize;
                es[c][gy * win.gw + gx].max(0.0)
            };
            if let Ok((mut g, offset)) = response_step(input, &kernels, &grid, params.seed) {
                for t in g.g.iter_mut() {
                    t.iter_mut().for_each(|v| *v += offset);
                }
                curve = g;
                b_spec = observe(&curve);
            }
        }
        // the paper's objective on green: sum_i ||E * K_i - B_i||^2 (Parseval)
        let mut eg = fft.new_spectrum();
        fft.forward(&es[gc], &mut eg);
        let mut energy = 0.0f64;
        for i in 0..n {
            for ((e, k), b) in eg.iter().zip(&kspec[i]).zip(&b_spec[gc][i]) {
                energy += (e * k - b).norm_sqr() as f64;
            }
        }
        let e0 = *first_energy.get_or_insert(energy.max(1e-300));
        records.push(IterationRecord {
            energy: energy / e0,
            kernel_change: kernels
                .iter()
                .zip(&old_k)
                .map(|(a, b)| kernel_rel_change(a, b))
                .fold(0.0, f64::max),
            radiance_change: rel_change(&es[gc], &e_old),
            ms: t0.elapsed().as_secs_f64() * 1e3,
        });
        progress(Event::Advance {
            stage: Stage::Deblur,
            done: it + 1,
        });
    }
    let channels = es
        .iter()
        .map(|e| {
            Plane::from_fn(w, h, |x, y| {
                let gx = (x as isize - win.x0) as usize;
                let gy = (y as isize - win.y0) as usize;
                e[gy * win.gw + gx].max(0.0)
            })
        })
        .collect();
    // the scale fixed once: green (or the only channel) at g(128) = 0; deblur() rescales
    // the radiance by exp(-offset) to match
    let offset = if curve == *input.curve {
        0.0
    } else {
        curve.g[gc][128]
    };
    for t in curve.g.iter_mut() {
        t.iter_mut().for_each(|v| *v -= offset);
    }
    Ok((
        DeblurOutput {
            radiance: Image::from_planes(channels),
            kernels,
            curve,
            response_change: 0.0,
            iterations: records,
            low_frequency_change: 0.0,
            crop_low_frequency_change: 0.0,
            rejected: false,
            rejected_early: false,
        },
        offset,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The box mean one column at a time (the earlier implementation): the row-at-a-time
    /// column pass must give the same bits, and both the circular mean of the definition.
    fn box_blur_by_columns(v: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
        let n = (2 * r + 1) as f32;
        let mut tmp = vec![0.0f32; w * h];
        for y in 0..h {
            let row = &v[y * w..(y + 1) * w];
            let mut s: f32 = (0..=2 * r).map(|k| row[(k + w - r % w) % w]).sum();
            for x in 0..w {
                tmp[y * w + x] = s / n;
                s += row[(x + r + 1) % w] - row[(x + w - r % w) % w];
            }
        }
        let mut out = vec![0.0f32; w * h];
        for x in 0..w {
            let mut s: f32 = (0..=2 * r)
                .map(|k| tmp[((k + h - r % h) % h) * w + x])
                .sum();
            for y in 0..h {
                out[y * w + x] = s / n;
                s += tmp[((y + r + 1) % h) * w + x] - tmp[((y + h - r % h) % h) * w + x];
            }
        }
        out
    }

    #[test]
    fn box_blur_matches_the_column_pass_and_the_definition() {
        let mut state = 3u64;
        for (w, h) in [(37usize, 23usize), (5, 9), (64, 1), (1, 17)] {
            let v: Vec<f32> = (0..w * h)
                .map(|_| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    ((state >> 40) as f32 / (1u64 << 24) as f32) - 0.3
                })
                .collect();
            for r in [1usize, 2, 4, 11, 30] {
                let got = box_blur(&v, w, h, r);
                let old = box_blur_by_columns(&v, w, h, r);
                assert!(
                    got.iter()
                        .zip(&old)
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{w}x{h} r {r}: not the same bits"
                );
                let n = (2 * r + 1) as f64;
                for y in 0..h {
                    for x in 0..w {
                        let mut m = 0.0f64;
                        for dy in -(r as isize)..=r as isize {
                            for dx in -(r as isize)..=r as isize {
                                let xx = (x as isize + dx).rem_euclid(w as isize) as usize;
                                let yy = (y as isize + dy).rem_euclid(h as isize) as usize;
                                m += v[yy * w + xx] as f64;
                            }
                        }
                        let m = m / (n * n);
                        // f32 running sums over up to 61 x 61 values of magnitude < 1
                        assert!((got[y * w + x] as f64 - m).abs() < 1e-4, "{w}x{h} r {r}");
                    }
                }
            }
        }
    }

    #[test]
    fn window_extremes_match_the_naive_windows() {
        let (w, h) = (37usize, 23usize);
        let mut state = 7u64;
        let p = Plane::from_fn(w, h, |_, _| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32
        });
        for r in [0usize, 1, 3, 15, 40] {
            let (lo, hi) = window_extremes(&p, r);
            for y in 0..h {
                for x in 0..w {
                    let (mut a, mut b) = (f32::INFINITY, f32::NEG_INFINITY);
                    for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                        for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                            a = a.min(p.get(xx, yy));
                            b = b.max(p.get(xx, yy));
                        }
                    }
                    assert_eq!(
                        (lo[y * w + x], hi[y * w + x]),
                        (a, b),
                        "r {r} at ({x}, {y})"
                    );
                }
            }
        }
    }

    /// A pixel measured with a precision far below the median (a nearly clipped code) is
    /// treated as unmeasured: its prior weight comes from its measured neighbours and it is
    /// pulled towards the merge, so the latent solve cannot run off there.
    #[test]
    fn barely_measured_pixels_get_the_prior_and_the_pull() {
        let (gw, gh) = (16, 16);
        let mut w = vec![1.0f32; gw * gh];
        let (tiny, zero, normal) = (5 * gw + 5, 9 * gw + 9, 12 * gw + 3);
        w[tiny] = 1e-9;
        w[zero] = 0.0;
        let obs = Observations {
            b: vec![vec![0.5; gw * gh]],
            w: vec![w],
        };
        let ([ox, oy], mu) = prior_terms(&obs, gw, gh, 2, MEASURED_PRECISION);
        for i in [tiny, zero] {
            assert!(mu[i] > 0.0, "pixel {i}: no pull");
            assert!(
                ox[i] > 0.5 && oy[i] > 0.5,
                "pixel {i}: prior {} {}",
                ox[i],
                oy[i]
            );
        }
        assert_eq!(mu[normal], 0.0);
        assert_eq!((ox[normal], oy[normal]), (1.0, 1.0));
    }

    /// The sparse prior's reweighting keeps flat noise under the quadratic prior (factor
    /// near 1) and releases a step edge (factor far below 1); the quadratic exponent changes
    /// nothing.
    #[test]
    fn reweighting_releases_edges_and_keeps_flat_noise() {
        let (gw, gh) = (64usize, 32usize);
        // a step of 1 at x = 32 under small deterministic noise
        let mut state = 12345u64;
        let e: Vec<f32> = (0..gw * gh)
            .map(|i| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                let n = ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.02;
                n + if (8..32).contains(&(i % gw)) {
                    0.0
                } else {
                    1.0
                }
            })
            .collect();
        let base = [vec![1.0f32; gw * gh], vec![1.0f32; gw * gh]];
        let mut p = DeblurParams::default();
        let mut om = base.clone();
        reweight_prior(&mut om, &e, gw, gh, &p);
        let mut flat = Vec::new();
        for y in 0..gh {
            // across the step (x = 31 -> 32): released
            assert!(om[0][y * gw + 31] < 0.05, "{}", om[0][y * gw + 31]);
            for x in 10..30 {
                flat.push(om[0][y * gw + x]);
                flat.push(om[1][y * gw + x]);
            }
        }
        // flat: the noise's gradients are spread about their median (the unit), so single
        // factors reach about 0.5 at the tail; on average the prior stays near quadratic
        let mean = flat.iter().sum::<f32>() / flat.len() as f32;
        let min = flat.iter().cloned().fold(f32::MAX, f32::min);
        assert!(mean > 0.7 && min > 0.3, "mean {mean} min {min}");
        assert!(flat.iter().all(|&v| v <= 1.0));
        p.prior_exponent = 2.0;
        let mut q = base.clone();
        reweight_prior(&mut q, &e, gw, gh, &p);
        assert_eq!(q, base);
    }

    /// The model error lowers a blurred frame's weights only within its kernel's reach of an
    /// edge, by the variance `(eps D)^2` it adds, and leaves flat ground and the delta's
    /// frame alone.
    #[test]
    fn model_error_weights_fall_beside_edges_only() {
        let (gw, gh) = (40usize, 8usize);
        // a step from 0.01 to 1 at x = 20
        let fill: Vec<f32> = (0..gw * gh)
            .map(|i| if i % gw < 20 { 0.01 } else { 1.0 })
            .collect();
        // a horizontal 7-tap line: reach 3
        let mut taps = vec![0.0f32; 49];
        for x in 0..7 {
            taps[3 * 7 + x] = 1.0;
        }
        let k = Kernel::from_taps(7, taps);
        assert_eq!(kernel_reach(&k), 3);
        let (eps, kappa) = (0.1f32, 1e-3f32);
        let merge = Plane::from_vec(gw, gh, fill);
        let mut w = vec![1.0f32; gw * gh];
        model_error_weights(&mut w, &merge, &k, eps, kappa);
        let at = |x: usize| w[4 * gw + x];
        // flat on both sides, farther than the reach: unchanged
        assert_eq!(at(10), 1.0);
        assert_eq!(at(30), 1.0);
        // within the reach: 1 / (1 + (eps D)^2 / kappa), D = 0.99
        let expect = 1.0 / (1.0 + (eps * 0.99f32).powi(2) / kappa);
        for x in 17..23 {
            assert!(
                (at(x) - expect).abs() < 1e-5,
                "x {x}: {} vs {expect}",
                at(x)
            );
        }
        assert_eq!(at(16), 1.0);
        assert_eq!(at(23), 1.0);
        let mut d = vec![1.0f32; gw * gh];
        model_error_weights(&mut d, &merge, &Kernel::delta(7), eps, kappa);
        assert!(d.iter().all(|&v| v == 1.0));
    }
}
