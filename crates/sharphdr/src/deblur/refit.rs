//! The response step (paper section 3.5): the camera response re-fitted against the exposures
//! that the deblurred radiance and the kernels predict.

use super::{DeblurInput, Kernel};
use crate::error::Result;
use crate::response::ResponseCurve;
use rayon::prelude::*;

/// Samples and smoothness of the response step: those of the classic recovery's defaults.
pub(super) const REFIT_SAMPLES: usize = 1000;

pub(super) const REFIT_SMOOTHNESS: f64 = 50.0;

/// The response step (paper section 3.5): g re-fitted, per channel, to the exposures
/// `(E * K_i)(p) t_i` that the radiance `e(c, x, y)` (image coordinates, clamped at the
/// borders by the caller) and the kernels predict for frame i's code at pixel p, on
/// [`REFIT_SAMPLES`] pixels per channel from flat regions of the reference frame, valid in
/// every frame and spread over the codes ([`crate::response::sampling::select`], as the
/// classic recovery samples). Returns the curve anchored at green's `g(128) = 0` and the
/// offset (see [`crate::response::refit`]).
pub(super) fn response_step(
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
