//! The acceptance test of [`Method::Default`](super::Method::Default)'s result: how far the
//! deblurred radiance's low frequencies moved from the merge's ([`low_frequency_change`]), the
//! early rejection on the loop's crop ([`EARLY_REJECT`]), and the response's change in stops.

use crate::image::{Image, Plane};
use crate::response::ResponseCurve;

/// How far `b`'s low frequencies moved from `a`'s, in stops: the root mean square of
/// `log2(mean_b / mean_a)` over 32x32 blocks of the guide channel (about a default kernel's size), over the blocks where both
/// means are positive (a non-finite mean counts as a change of 10 stops). Deblurring
/// preserves local means (kernels sum to one), so a good result scores a few hundredths.
pub fn low_frequency_change(a: &Image, b: &Image) -> f64 {
    plane_low_frequency_change(a.guide_channel(), b.guide_channel())
}

/// [`low_frequency_change`] of two planes.
pub(super) fn plane_low_frequency_change(ga: &Plane<f32>, gb: &Plane<f32>) -> f64 {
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
pub(super) fn curve_change(a: &ResponseCurve, b: &ResponseCurve) -> f64 {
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
/// [`DeblurParams::max_low_frequency_change`](super::DeblurParams::max_low_frequency_change),
/// `> 1`. 2.5: the crop's measure predicts the full-resolution one only loosely, so only results
/// well over the limit are cut short (their full-resolution solve would be thrown away).
pub const EARLY_REJECT: f64 = 2.5;
