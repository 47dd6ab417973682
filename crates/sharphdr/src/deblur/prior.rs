//! The latent system's prior: gradient weights from the data precision, the pull towards the
//! merge where nothing is measured, and the sparse prior's reweighting.

use super::grid::box_blur;
use super::observe::Observations;
use super::DeblurParams;
use rayon::prelude::*;

/// The precision below which (relative to the median of the positive precisions) a pixel
/// counts as unmeasured for the prior's weight and the pull towards the merge, in the loop
/// on the crop (see [`prior_terms`]); dimensionless, 1e-2 (`docs/tuning.md` (Deblurring)).
pub(super) const MEASURED_PRECISION: f32 = 1e-2;

/// The latent system's auxiliary terms on a window: prior weights `Omega` (the data precision
/// `sum_i W_i`; where a pixel is unmeasured, under `measured_precision` times the median
/// precision, the mean of the measured pixels within the kernel radius) and the weak pull
/// towards the merge where nothing is measured.
pub(super) fn prior_terms(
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
    // a pixel counts as measured when its precision is at least `measured_precision` of the
    // median: the hat weights of nearly clipped codes reach 1e-9 of it, and a pixel held by so
    // little data and a prior of the same weight is all but free (the solve runs off there
    // and the kernels get fitted to that). The loop on the crop uses MEASURED_PRECISION; the
    // final solve keeps every positive precision as measured (0), where the result is clamped
    // to the merge's local range anyway (docs/tuning.md)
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

/// The sparse prior's reweighting (see [`DeblurParams::prior_exponent`]): each gradient
/// weight `omega[d]` times `(1 + q / (s^2 m))^((alpha - 2) / 2)` with `q = g^2 omega[d]`,
/// `g` the forward difference of `e` in direction `d` (circular, as the system's) and `m`
/// the median of `q` over the grid (the data weights are relative, not inverse variances:
/// the median precision-weighted gradient, mostly noise and texture, sets the unit).
pub(super) fn reweight_prior(
    omega: &mut [Vec<f32>; 2],
    e: &[f32],
    gw: usize,
    gh: usize,
    p: &DeblurParams,
) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::deblur::DeblurParams;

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
}
