//! Weighting functions of codes.
//!
//! Two families:
//! - [`hat`]: Debevec & Malik's triangle, zero at 0 and 255, used by the response solve
//!   (paper eq. 10, normalised to a peak of 1).
//! - the merge weights: smooth tapers that fall to zero at the clipping ends ([`taper_low`],
//!   [`taper_high`]) times a noise-aware factor ([`noise_weight`]).

/// Lowest and highest code values (8-bit bins).
pub const Z_MAX: f64 = 255.0;

/// Debevec & Malik's hat weight `min(z, 255 - z) / 127.5`: 0 at codes 0 and 255 (bounds, not
/// measurements), 1 at the middle. `z` in `[0, 255]`; values outside give 0.
#[inline]
pub fn hat(z: f64) -> f64 {
    (z.min(Z_MAX - z) / (Z_MAX / 2.0)).max(0.0)
}

/// Smoothstep from 0 at `a` to 1 at `b` (`a < b`), C1-continuous.
#[inline]
fn smoothstep(a: f64, b: f64, z: f64) -> f64 {
    let t = ((z - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Codes at or below this are treated as black-clipped by the merge (weight 0).
pub const MERGE_LOW_ZERO: f64 = 2.0;
/// Codes at or above this get the full low-end weight.
pub const MERGE_LOW_FULL: f64 = 12.0;
/// Codes at or below this get the full high-end weight.
pub const MERGE_HIGH_FULL: f64 = 232.0;
/// Codes at or above this are treated as white-clipped by the merge (weight 0).
pub const MERGE_HIGH_ZERO: f64 = 252.0;

/// Low-end taper of the merge: 0 at codes <= 2 (black clip and the noise floor's truncation
/// bias), rising smoothly to 1 at code 12.
#[inline]
pub fn taper_low(z: f64) -> f64 {
    smoothstep(MERGE_LOW_ZERO, MERGE_LOW_FULL, z)
}

/// High-end taper of the merge: 1 up to code 232, falling smoothly to 0 at code 252 (a white
/// clip is a bound; noise truncated at 255 biases the codes just below it). The merge applies
/// it to the largest code over the channels of a pixel, so that a frame clipped in one channel
/// drops out of all channels together (no magenta or cyan highlights).
#[inline]
pub fn taper_high(z: f64) -> f64 {
    1.0 - smoothstep(MERGE_HIGH_FULL, MERGE_HIGH_ZERO, z)
}

/// Poisson-Gaussian sensor noise model used by [`noise_weight`], in units of full scale
/// (linear exposure 1 = the exposure that reaches code 255).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseModel {
    /// Photon (shot) noise: variance per unit of full-scale signal, `1 / full_well`. Default
    /// `1/6000` (a full well of ~6000 electrons, a small-pixel camera).
    pub shot: f64,
    /// Read noise variance, full-scale units squared. Default `(0.4/255)^2`.
    pub read: f64,
}

impl Default for NoiseModel {
    fn default() -> Self {
        NoiseModel {
            shot: 1.0 / 6000.0,
            read: (0.4f64 / 255.0).powi(2),
        }
    }
}

/// The inverse-variance weight (up to a constant) of the linear exposure estimate of code `z`
/// for one channel whose inverse response is `g` (natural log), before multiplying by the
/// exposure time squared: `1 / (shot x + read + (x g'(z))^2 / 12)` with
/// `x = exp(g(z) - g(255))` the exposure relative to full scale and the last term the 8-bit
/// quantisation variance carried through the slope of the curve.
pub fn noise_weight(g: &[f64; 256], z: usize, model: &NoiseModel) -> f64 {
    let z = z.min(255);
    let x = (g[z] - g[255]).exp();
    let slope = match z {
        0 => g[1] - g[0],
        255 => g[255] - g[254],
        _ => 0.5 * (g[z + 1] - g[z - 1]),
    }
    .max(0.0);
    let dx = x * slope;
    1.0 / (model.shot * x + model.read + dx * dx / 12.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hat_is_zero_at_the_ends_and_one_in_the_middle() {
        assert_eq!(hat(0.0), 0.0);
        assert_eq!(hat(255.0), 0.0);
        assert_eq!(hat(127.5), 1.0);
        assert!(hat(1.0) > 0.0 && hat(254.0) > 0.0);
    }

    #[test]
    fn tapers_vanish_at_clipping_and_are_monotone() {
        assert_eq!(taper_low(0.0), 0.0);
        assert_eq!(taper_low(2.0), 0.0);
        assert_eq!(taper_low(12.0), 1.0);
        assert_eq!(taper_high(255.0), 0.0);
        assert_eq!(taper_high(252.0), 0.0);
        assert_eq!(taper_high(200.0), 1.0);
        for z in 0..255 {
            let (a, b) = (z as f64, z as f64 + 1.0);
            assert!(taper_low(b) >= taper_low(a));
            assert!(taper_high(b) <= taper_high(a));
        }
    }

    #[test]
    fn noise_weight_falls_with_signal_for_a_linear_curve() {
        let mut g = [0.0; 256];
        for (z, v) in g.iter_mut().enumerate() {
            *v = ((z as f64).max(0.5) / 128.0).ln();
        }
        let m = NoiseModel::default();
        // shot noise grows with the signal: brighter codes have larger variance
        assert!(noise_weight(&g, 50, &m) > noise_weight(&g, 200, &m));
    }
}
