//! The final full-resolution solve of every channel with given kernels ([`deconvolve`]): the
//! weighted data term with the kernels' model error, the prior, conjugate gradients and the
//! clamp to the merge's local range.

use super::grid::{rel_change, window_extremes};
use super::observe::{observations, percentile99, weight_tables, Observations, Window};
use super::prior::{prior_terms, reweight_prior};
use super::{check_given, latent, DeblurInput, DeblurParams, Kernel};
use crate::error::Result;
use crate::fft::Fft2;
use crate::image::{Image, Plane};
use crate::response::weights::{noise_weight, NoiseModel};
use rayon::prelude::*;

/// Below this fraction of the merge's local minimum, or above this multiple of its local
/// maximum (over the kernel's footprint), a deconvolved value is an artefact and is clamped.
/// A sharp image's local extremes lie outside its blurred version's, but not by this much
/// except for features far smaller than the kernel; the clamp removes the isolated black and
/// coloured specks that the solve leaves in bright regions only the shortest frame measures.
/// Dimensionless: 0.5 below the local minimum, 4 above the local maximum.
pub(super) const CLAMP_LOW: f32 = 0.5;

pub(super) const CLAMP_HIGH: f32 = 4.0;

/// `v` clamped per pixel to `[CLAMP_LOW * min, CLAMP_HIGH * max]` of `merge` over the
/// `(2r+1)^2` window around it.
pub(super) fn clamp_to_merge(v: &Plane<f32>, merge: &Plane<f32>, r: usize) -> Plane<f32> {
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
pub(super) fn solve_full(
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
        // the noise alone would be relatively stronger where the model error lowers the data
        // weights, and smooth there)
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
pub(super) fn variance_unit(g: &[f64; 256], noise: &NoiseModel, scale: f32, norm: f64) -> f32 {
    let var128 = 1.0 / noise_weight(g, 128, noise);
    let g255 = g[255].exp();
    (var128 * g255 * g255 * norm / (scale as f64 * scale as f64)) as f32
}

/// The kernel's reach: the largest distance (Chebyshev, whole pixels, rounded up) of a
/// non-zero tap from its centroid.
pub(super) fn kernel_reach(k: &Kernel) -> usize {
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
pub(super) fn model_error_weights(
    w: &mut [f32],
    merge: &Plane<f32>,
    k: &Kernel,
    eps: f32,
    kappa: f32,
) {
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

#[cfg(test)]
mod tests {
    use super::*;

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
