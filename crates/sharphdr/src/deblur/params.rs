//! The deblurring's parameters: [`Method`], [`Preconditioner`] and [`DeblurParams`] with its
//! defaults and range checks. Why each default is what it is: `docs/tuning.md` (Deblurring).

use crate::error::{Error, Result};
use crate::response::weights::NoiseModel;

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

/// Parameters of [`deblur`](super::deblur). `Default` gives the tuned values;
/// [`DeblurParams::validate`] checks ranges. The measurements behind each default are in
/// `docs/tuning.md` (Deblurring).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DeblurParams {
    /// Which method. Default [`Method::Default`].
    pub method: Method,
    /// Side of the kernel support, pixels, odd, 3..=101. Default 31 (the paper's 30 px).
    pub kernel_size: usize,
    /// Cap on outer iterations (kernel step + latent step), 1..=500. Default 4 for
    /// [`Method::Default`]: the kernels have settled by then and each further iteration costs
    /// most of a second on the crop; the paper uses 10-15 ([`DeblurParams::paper`]).
    pub max_iterations: usize,
    /// Stop when the relative change of E (L2, on the crop) and the kernels' change (RMS of
    /// taps relative to the RMS of the taps) both fall below this. Dimensionless, > 0.
    /// Default 0.01.
    pub tolerance: f64,
    /// Gradient prior weight on E of the final full-resolution solve, relative to the local
    /// data precision (dimensionless), > 0. Default 5e-2, with the sparse prior
    /// ([`DeblurParams::prior_exponent`]), which smooths noise harder without blurring edges.
    pub prior_weight: f64,
    /// Gradient prior weight of the latent solves inside the loop (on the crop), same units
    /// as `prior_weight`, > 0. Default 1e-5: the kernel step needs a sharp E.
    pub loop_prior_weight: f64,
    /// Conjugate-gradient iterations of each latent solve on the crop, 1..=500. Default 25.
    pub latent_iterations: usize,
    /// Conjugate-gradient iterations of the final full-resolution solve of the guide (green)
    /// channel, 1..=500. Default 12: more steps change the result by noise and cost about
    /// 0.15 s each on a 2000x1500 frame.
    pub final_iterations: usize,
    /// Conjugate-gradient iterations of the final solve of the other channels (red and blue),
    /// 0..=500, started from their merge times the green solution's ratio to the green merge
    /// (channels share the blur, so that start is close). Default 5: enough for the ratio
    /// start to follow the [`DeblurParams::model_error`]'s lowered weights beside edges;
    /// about 0.2 s per step and channel on a 2000x1500 frame.
    pub final_colour_iterations: usize,
    /// Exponent `alpha` of the final solve's gradient prior, `(0, 2]`: 2 is the quadratic
    /// (Tikhonov) prior; below 2 the prior is sparse (edge-preserving), by iteratively
    /// reweighted least squares: the green solve runs half its steps quadratic, then each
    /// gradient's weight is multiplied by `(1 + g^2 Omega / s^2)^((alpha - 2) / 2)`, `g` the
    /// gradient of that solution, `Omega` its data precision (so `g sqrt(Omega)` is the
    /// gradient in units of the noise) and `s` = `prior_edge_scale`; the other channels take
    /// the factors of their start. Default 0.8 (with `prior_weight` 5e-2 and
    /// `prior_edge_scale` 2): sharper edges and less noise than the quadratic prior at its
    /// best weight.
    pub prior_exponent: f64,
    /// Edge scale `s` of the sparse prior, `> 0`: in units of the median precision-weighted
    /// gradient of the solution (the data weights are relative, so the median sets the unit).
    /// Default 2 (the results are flat around it).
    pub prior_edge_scale: f64,
    /// Conjugate-gradient iterations of each kernel solve, 1..=500. Default 100.
    pub kernel_iterations: usize,
    /// Tikhonov weight on kernel taps relative to the data energy per tap (dimensionless,
    /// `>= 0`). Default 1e-2 (with `kernel_threshold` 0.1): weaker lets noise into the taps.
    pub kernel_regularisation: f64,
    /// Kernel taps below this fraction of the largest are dropped, `[0, 1)`. Default 0.1:
    /// lower keeps the noise the least squares fit puts in the tails, higher cuts real blur.
    pub kernel_threshold: f64,
    /// A kernel estimate replaces the delta only if it leaves less than this fraction of the
    /// delta's data residual (gradient domain, on the crop), `(0, 1]`; 1 disables the test.
    /// Default 0.8: fitting noise with size^2 taps lowers the residual only a few percent.
    pub blur_evidence: f64,
    /// A kernel estimate whose RMS radius (the taps' spread about their centroid, pixels) is
    /// below this is taken as no blur (the delta), `>= 0`; 0 disables the test. Default 1.5:
    /// between the spurious kernels found on tripod brackets and real blur.
    pub min_kernel_radius: f64,
    /// First pass of [`Method::Default`]: a pixel counts as measured by the shorter frames
    /// (the sharp reference a longer frame's kernel is estimated against) only where their
    /// summed data weight is at least this fraction of the longer frame's own, `>= 0`.
    /// Default 0.4. Where the reference is much noisier than the frame (dark areas seen only
    /// at codes near 0 by the short frames), least squares favours a smoothing kernel
    /// (errors in the regressor). Lowered, down to a quarter, where it leaves too few
    /// equations (a short frame 2 stops under reaches 0.4 nowhere).
    pub reference_precision: f64,
    /// Side of the square crop the kernels are estimated on, pixels (>= 4 kernel sizes;
    /// clamped to the image). Default 384.
    pub crop_size: usize,
    /// Preconditioner of the latent conjugate gradients. Default [`Preconditioner::Diagonal`].
    pub precondition: Preconditioner,
    /// [`Method::Default`]'s final solve: the relative model error `epsilon` of a blurred
    /// frame's prediction, 0..=10. An estimated kernel is never exact, and a kernel error `dK`
    /// mispredicts a frame by `dK * E`, which is large wherever `E` varies within the
    /// kernel's reach: in the dark surroundings of a bright object above all, where the long
    /// frames measure alone and the solve, trusting their precision, rings. Each blurred
    /// frame's data weight becomes `1 / (variance + (epsilon D)^2)`, `D` the range (maximum
    /// minus minimum) of the merge over the kernel's reach around the pixel (the delta's
    /// frames are unchanged; [`super::solve`]'s `model_error_weights`). Default 0.1: removes
    /// the rings beside bright edges; larger values smooth the rest. Given kernels
    /// ([`deblur_given`](super::deblur_given)) are treated alike: set 0 for exact ones.
    pub model_error: f64,
    /// Shot-noise variance per unit of full-scale signal (`1 / full well`) of the data
    /// weights' noise model, `>= 0`. Default 1/6000.
    pub noise_shot: f64,
    /// Read-noise variance in full-scale units squared, `>= 0`. Default `(0.4 / 255)^2`.
    pub noise_read: f64,
    /// The paper's `lambda_1` (kernel Tikhonov weight, radiance units), `>= 0`. Default 5.
    pub paper_lambda1: f64,
    /// The paper's `beta_1` (kernel Landweber step), `(0, 2]`. Default 0.8.
    pub paper_beta1: f64,
    /// The paper's inner kernel steps (3-10). Default 5.
    pub paper_kernel_steps: usize,
    /// The paper's `lambda_2` (latent Tikhonov weight), `>= 0`. Default 3.
    pub paper_lambda2: f64,
    /// The paper's `beta_2` (latent Landweber step), `(0, 2]`. Default 0.8.
    pub paper_beta2: f64,
    /// The paper's inner latent steps (6-15). Default 10.
    pub paper_latent_steps: usize,
    /// [`Method::Default`] only: the result is rejected (the merge is kept, and the output
    /// says so) when its low frequencies moved more than this from the merge's, in stops
    /// ([`low_frequency_change`](super::low_frequency_change)); deconvolution preserves local
    /// means, so a larger change means the kernels or the solve went wrong. `> 0`; default
    /// 0.19, a heuristic between the results that beat their merges and those that lose to
    /// them on the dev evaluation brackets (natural images, 32-pixel blocks), a margin of
    /// about a quarter either way; on scenes of very high contrast edges good results score
    /// higher.
    pub max_low_frequency_change: f64,
    /// Re-fit the response against the deblurred prediction (the paper's third step, section
    /// 3.5; [`super::refit`]): [`Method::Paper`] after every iteration's latent step,
    /// [`Method::Default`] once, after the final full-resolution solve (its loop runs on a
    /// crop of the green channel only). Default true.
    pub refit_response: bool,
    /// After a first run, re-fit each frame's motion against the reference with the kernels
    /// ([`super::motion::refine_motion`]: both sides blurred by `K_i * K_r`, so that a
    /// difference of blur no longer biases the fit), then warp, merge and deblur again under
    /// the new motions ([`crate::pipeline::reconstruct`]; given motions are refined too; not
    /// with given kernels, nor without alignment). Default false: the motions come closer to
    /// the truth but the results do not improve, for about twice the deblurring's time.
    pub refine_motion: bool,
    /// Seed of the response step's sample choice. Default 0.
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
