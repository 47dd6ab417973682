//! [`Method::Default`](super::Method::Default): the blind loop on the crop (kernels and sharp
//! radiance alternated until they stop changing), the early rejection on the crop, then the
//! final full-resolution solve and the response step.

use super::crop::Crop;
use super::grid::{box_blur, erode, gradients, kernel_rel_change, move_together, rel_change_where};
use super::guard::EARLY_REJECT;
use super::observe::{percentile99, weight_tables};
use super::refit::response_step;
use super::solve::solve_full;
use super::{kernel, latent, DeblurInput, DeblurOutput, DeblurParams, IterationRecord, Kernel};
use crate::error::Result;
use crate::progress::{Event, Stage};
use rayon::prelude::*;
use std::time::Instant;

/// First pass: an equation of a longer frame's kernel estimate is used only where at least this
/// fraction of the kernel's footprint is measured by the shorter frames, dimensionless,
/// `[0, 1]`. 0.5: enough equations for the short frames (see `docs/tuning.md` (Deblurring)).
const FIRST_PASS_FOOTPRINT: f32 = 0.5;

/// First pass: the fewest equations (measured pixels the longer frame sees unclipped) per
/// kernel tap that a kernel is estimated from, `>= 1`. 10: with fewer, the size^2 taps fit
/// noise, and the frame keeps the delta.
const FIRST_PASS_MIN_EQUATIONS: usize = 10;

/// First pass: the lowest fraction of [`DeblurParams::reference_precision`] that the shorter
/// frames are held to where the full precision leaves fewer than [`FIRST_PASS_MIN_EQUATIONS`]
/// (halving from 1), `(0, 1]`. 1/4: a short frame 2 or more stops under the longer one is
/// nowhere within 0.4 of its precision, and lower fractions favour smoothing kernels.
const FIRST_PASS_PRECISION_FLOOR: f32 = 0.25;

/// [`Method::Default`](super::Method::Default): returns the output and the response step's
/// offset (see [`super::deblur`]).
pub(super) fn default_method(
    input: &DeblurInput,
    params: &DeblurParams,
    progress: &mut dyn FnMut(Event),
) -> Result<(DeblurOutput, f64)> {
    let gc = if input.initial.n_channels() >= 3 {
        1
    } else {
        0
    };
    let tables = weight_tables(input.curve, &params.noise_model());
    let scales: Vec<f32> = input.initial.channels.iter().map(percentile99).collect();
    let crop = Crop::new(input, params, &tables, gc, scales[gc]);
    let (mut kernels, mut e, records) = blind_loop(input, params, &crop, progress)?;
    to_reference_geometry(&mut kernels, &mut e, input.reference, &crop);
    let crop_low_frequency_change = crop.low_frequency_change(input, &e);
    // well over the limit on the crop, the full-resolution solve would only be thrown away
    let limit = EARLY_REJECT * params.max_low_frequency_change;
    if crop_low_frequency_change.is_nan() || crop_low_frequency_change > limit {
        return Ok((
            merge_output(input, kernels, records, crop_low_frequency_change, true),
            0.0,
        ));
    }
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
    final_solve(
        input,
        params,
        kernels,
        records,
        &tables,
        &scales,
        crop_low_frequency_change,
    )
}

/// The loop on the crop: per outer iteration a kernel step (the first pass against the
/// shorter frames, later ones against the current E), the kernels re-centred together, and a
/// latent step with every frame; stops at [`DeblurParams::max_iterations`] or when kernels and
/// E both change less than [`DeblurParams::tolerance`]. Returns the kernels, E on the crop's
/// grid (in units of the crop's scale) and one record per iteration.
fn blind_loop(
    input: &DeblurInput,
    params: &DeblurParams,
    crop: &Crop,
    progress: &mut dyn FnMut(Event),
) -> Result<(Vec<Kernel>, Vec<f32>, Vec<IterationRecord>)> {
    let n = input.frames.len();
    let steps = CropSteps::new(params, crop, input.light);
    // frames by exposure, short to long
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| input.exposures[a].total_cmp(&input.exposures[b]));
    let mut kernels: Vec<Kernel> = vec![Kernel::delta(params.kernel_size); n];
    let mut e = crop.fill.clone();
    let mut records = Vec::new();
    for it in 0..params.max_iterations {
        if let Some(c) = input.cancel {
            c.check()?;
        }
        let t0 = Instant::now();
        let old_kernels = kernels.clone();
        if it == 0 {
            steps.first_pass(&order, &mut kernels);
        } else {
            steps.later_pass(&order, &e, &mut kernels);
        }
        recentre(&mut kernels, &mut e, crop);
        // latent step on the crop, every frame
        let e_old = e.clone();
        let energy = steps.latent(&order, &kernels, &mut e);
        let kernel_change = kernels
            .iter()
            .zip(&old_kernels)
            .map(|(a, b)| kernel_rel_change(a, b))
            .fold(0.0, f64::max);
        // over the image pixels only: the padding around the crop is unobserved, and there
        // the solution is free to drift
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
    Ok((kernels, e, records))
}

/// The loop's two steps on the crop: the latent solve and the kernel estimates.
struct CropSteps<'a> {
    params: &'a DeblurParams,
    crop: &'a Crop,
    kparams: kernel::GradientKernelParams,
    /// Grid pixels whose whole kernel-sized neighbourhood lies inside the image.
    inside_ok: Vec<f32>,
    /// The light each frame collected ([`DeblurInput::light`]).
    light: &'a [f64],
}

impl<'a> CropSteps<'a> {
    fn new(params: &'a DeblurParams, crop: &'a Crop, light: &'a [f64]) -> Self {
        let r = params.kernel_size / 2;
        CropSteps {
            params,
            crop,
            kparams: kernel::GradientKernelParams {
                gamma: params.kernel_regularisation,
                iterations: params.kernel_iterations,
                threshold: params.kernel_threshold,
            },
            inside_ok: erode(&crop.inside, crop.win.gw, crop.win.gh, r + 1),
            light,
        }
    }

    /// The latent solve of E on the crop from the frames `active` with their kernels (E
    /// updated in place); returns the data energy per grid pixel.
    fn latent(&self, active: &[usize], kernels: &[Kernel], e: &mut [f32]) -> f64 {
        let (crop, params) = (self.crop, self.params);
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
            omega: [&crop.omega[0], &crop.omega[1]],
            mu: &crop.mu,
            fill: &crop.fill,
        };
        latent::solve_weighted(&sys, e, params.latent_iterations, 1e-4, params.precondition);
        sys.data_energy(e) / (crop.win.gw * crop.win.gh) as f64
    }

    /// Frame `i`'s kernel estimated against the sharp grid image `sharp` on image gradients,
    /// the equations limited to `sharp_ok`, from `init`; the delta when the estimate fails the
    /// no-blur tests ([`DeblurParams::blur_evidence`], [`DeblurParams::min_kernel_radius`]).
    fn estimate(&self, i: usize, sharp: &[f32], sharp_ok: &[f32], init: &Kernel) -> Kernel {
        let (crop, params) = (self.crop, self.params);
        let (gw, gh) = (crop.win.gw, crop.win.gh);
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
            &self.kparams,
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
    }

    /// The first kernel step. The short frames are the least blurred: the shortest frame's
    /// kernel stays the delta, and each longer frame's kernel is estimated against the sharp
    /// estimate made of the frames shorter than it (their kernels already known), on the
    /// pixels where those frames measure at least [`FIRST_PASS_FOOTPRINT`] of the kernel's
    /// footprint (elsewhere the sharp estimate is the merge, made of the long frames
    /// themselves, which would pull their kernels to the delta).
    fn first_pass(&self, order: &[usize], kernels: &mut [Kernel]) {
        for j in 1..order.len() {
            let active = &order[..j];
            let mut sharp = self.crop.fill.clone();
            self.latent(active, kernels, &mut sharp);
            let i = order[j];
            kernels[i] = match self.measured_by(active, i) {
                Some(ok) => self.estimate(i, &sharp, &ok, &kernels[i]),
                None => Kernel::delta(kernels[i].size()),
            };
        }
    }

    /// Where the frames `active` measure frame `i`'s equations well enough for the first
    /// pass: inside the image (with a kernel's margin), and with at least
    /// [`FIRST_PASS_FOOTPRINT`] of the kernel's footprint where their summed weight is at
    /// least [`DeblurParams::reference_precision`] times frame `i`'s own. That precision is
    /// halved, down to [`FIRST_PASS_PRECISION_FLOOR`] of it, while it leaves fewer than
    /// [`FIRST_PASS_MIN_EQUATIONS`] per kernel tap; `None` where even the lowest does. Only
    /// where the shorter frames collected at least that lowest precision times frame `i`'s
    /// light: shot noise makes a frame's precision scale with its light (not with its ISO
    /// gain, which the noise model does not see), so a frame with less reaches it only where
    /// frame `i` nears its clip, and the kernels fitted there are spurious.
    fn measured_by(&self, active: &[usize], i: usize) -> Option<Vec<f32>> {
        let crop = self.crop;
        let (gw, gh) = (crop.win.gw, crop.win.gh);
        let r = self.params.kernel_size / 2;
        let mut sum_w = vec![0.0f32; gw * gh];
        for &a in active {
            for (s, &w) in sum_w.iter_mut().zip(&crop.obs.w[a]) {
                *s += w;
            }
        }
        let want = FIRST_PASS_MIN_EQUATIONS * self.params.kernel_size.pow(2);
        let q0 = self.params.reference_precision as f32;
        let most = active.iter().map(|&a| self.light[a]).fold(0.0, f64::max);
        let lowest = if most / self.light[i] >= (q0 * FIRST_PASS_PRECISION_FLOOR) as f64 {
            q0 * FIRST_PASS_PRECISION_FLOOR
        } else {
            q0
        };
        let mut q = q0;
        loop {
            let measured: Vec<f32> = sum_w
                .iter()
                .zip(crop.inside.iter().zip(&crop.obs.w[i]))
                .map(|(&w, (&ins, &wi))| (ins > 0.0 && w > 0.0 && w >= q * wi) as u8 as f32)
                .collect();
            let frac = box_blur(&measured, gw, gh, r);
            let ok: Vec<f32> = self
                .inside_ok
                .iter()
                .zip(&frac)
                .map(|(&o, &f)| if f >= FIRST_PASS_FOOTPRINT { o } else { 0.0 })
                .collect();
            let equations = ok
                .iter()
                .zip(&crop.obs.w[i])
                .filter(|&(&o, &wi)| o > 0.0 && wi > 0.0)
                .count();
            if equations >= want {
                return Some(ok);
            }
            if q <= lowest {
                return None;
            }
            q *= 0.5;
        }
    }

    /// The later kernel steps: every frame but the shortest against the current E. The
    /// shortest frame's kernel stays the delta: it anchors E's geometry and sharpness
    /// (re-estimating it lets blur leak from the long frames into it). The estimates are
    /// independent: one task each (coarser than the FFTs' own row parallelism on the small
    /// crop grid; the same result for any thread count).
    fn later_pass(&self, order: &[usize], e: &[f32], kernels: &mut [Kernel]) {
        let new: Vec<(usize, Kernel)> = order[1..]
            .par_iter()
            .map(|&i| (i, self.estimate(i, e, &self.inside_ok, &kernels[i])))
            .collect();
        for (i, k) in new {
            kernels[i] = k;
        }
    }
}

/// Re-centres the kernels together: their mean centroid to the centre, E shifted to match.
fn recentre(kernels: &mut [Kernel], e: &mut Vec<f32>, crop: &Crop) {
    let r = kernels[0].size() / 2;
    let (mut mx, mut my) = (0.0, 0.0);
    for k in kernels.iter() {
        let (x, y) = k.centroid();
        mx += x - r as f64;
        my += y - r as f64;
    }
    let n = kernels.len() as f64;
    move_together(kernels, e, crop.win.gw, crop.win.gh, (mx / n, my / n));
}

/// Puts the loop's result in the reference photo's geometry: E and every kernel moved
/// together by one whole-pixel shift (their products unchanged) so that the reference frame's
/// kernel has its centroid at the centre. The loop's re-centring puts the kernels' mean
/// centroid there instead, which leaves E wherever the frames' alignment to the blurred
/// reference anchored it; the merge, which the guard compares E with and the final solve
/// starts from, is in the reference's geometry (every frame aligned to it).
fn to_reference_geometry(kernels: &mut [Kernel], e: &mut Vec<f32>, reference: usize, crop: &Crop) {
    let r = kernels[reference].size() / 2;
    let (rx, ry) = kernels[reference].centroid();
    move_together(
        kernels,
        e,
        crop.win.gw,
        crop.win.gh,
        (rx - r as f64, ry - r as f64),
    );
}

/// The final full-resolution solve of every channel with the loop's kernels, then the response
/// step, once, against the full-resolution prediction of every channel (a curve the data
/// cannot determine leaves the input curve). Adds the solve's record to `records`.
fn final_solve(
    input: &DeblurInput,
    params: &DeblurParams,
    kernels: Vec<Kernel>,
    mut records: Vec<IterationRecord>,
    tables: &[[f32; 256]],
    scales: &[f32],
    crop_low_frequency_change: f64,
) -> Result<(DeblurOutput, f64)> {
    let t0 = Instant::now();
    let (radiance, final_energy, final_change) =
        solve_full(input, &kernels, params, tables, scales);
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
