//! [`Method::Paper`](super::Method::Paper): Lu et al. as written (Fourier-domain Landweber
//! updates for kernels and radiance, no weights, the response re-fitted each iteration).

use super::grid::{kernel_rel_change, rel_change};
use super::observe::Window;
use super::refit::response_step;
use super::{kernel, latent, DeblurInput, DeblurOutput, DeblurParams, IterationRecord, Kernel};
use crate::error::Result;
use crate::fft::Fft2;
use crate::image::{Image, Plane};
use crate::progress::{Event, Stage};
use crate::response::ResponseCurve;
use std::time::Instant;

pub(super) fn paper_method(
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
