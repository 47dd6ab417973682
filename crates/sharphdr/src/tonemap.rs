//! Display previews of radiance: global Reinhard (2002) tone mapping on luminance with a white
//! point, colour ratios kept, sRGB encoding.
use crate::image::Image;
use rayon::prelude::*;

/// Parameters of [`reinhard`].
#[derive(Clone, Debug, PartialEq)]
pub struct ReinhardParams {
    /// Key: the display value of the log-average luminance. Default 0.18, range (0, 1].
    pub key: f64,
    /// White point as a percentile of scaled luminance that maps to 1. Default 99.5, range
    /// (0, 100].
    pub white_percentile: f64,
    /// Exposure compensation in stops applied before the curve. Default 0.
    pub exposure_stops: f64,
}

impl Default for ReinhardParams {
    fn default() -> Self {
        ReinhardParams {
            key: 0.18,
            white_percentile: 99.5,
            exposure_stops: 0.0,
        }
    }
}

fn srgb_encode(v: f32) -> u8 {
    let v = v.clamp(0.0, 1.0);
    let e = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (e * 255.0 + 0.5) as u8
}

/// Reinhard's global operator `L_d = L (1 + L / L_w^2) / (1 + L)` on luminance scaled so that
/// its log-average maps to `key`; colours keep their ratios to luminance. Returns interleaved
/// 8-bit sRGB. Non-finite or negative radiance is shown as black.
pub fn reinhard(radiance: &Image, p: &ReinhardParams) -> Vec<u8> {
    let lum = radiance.luminance();
    let finite: Vec<f32> = lum
        .data()
        .iter()
        .copied()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    let (w, h) = (radiance.width(), radiance.height());
    if finite.is_empty() {
        return vec![0; w * h * 3];
    }
    // fixed-order f64 sum: deterministic
    let log_avg = (finite
        .iter()
        .map(|&v| (v as f64).max(1e-12).ln())
        .sum::<f64>()
        / finite.len() as f64)
        .exp();
    let scale = (p.key / log_avg * 2f64.powf(p.exposure_stops)) as f32;
    let mut scaled: Vec<f32> = finite.iter().map(|v| v * scale).collect();
    let k =
        (((p.white_percentile / 100.0) * (scaled.len() - 1) as f64) as usize).min(scaled.len() - 1);
    let (_, wp, _) = scaled.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    let white = wp.max(1e-6);
    let w2 = white * white;
    let nc = radiance.n_channels();
    let mut out = vec![0u8; w * h * 3];
    out.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let i = y * w + x;
            let l = lum.data()[i];
            if !(l.is_finite() && l > 0.0) {
                continue;
            }
            let ls = l * scale;
            let ld = ls * (1.0 + ls / w2) / (1.0 + ls);
            let ratio = ld / l;
            for c in 0..3 {
                let v = radiance.channels[c.min(nc - 1)].data()[i];
                let v = if v.is_finite() { v.max(0.0) } else { 0.0 };
                row[x * 3 + c] = srgb_encode(v * ratio);
            }
        }
    });
    out
}

/// The default preview: [`reinhard`] with default parameters.
pub fn preview(radiance: &Image) -> Vec<u8> {
    reinhard(radiance, &ReinhardParams::default())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Plane;

    #[test]
    fn monotonic_and_in_range() {
        let w = 64;
        let p = Plane::from_fn(w, 1, |x, _| 2f32.powf(x as f32 / 4.0 - 8.0));
        let img = Image::from_planes(vec![p.clone(), p.clone(), p]);
        let out = reinhard(&img, &ReinhardParams::default());
        for x in 1..w {
            assert!(out[x * 3] >= out[(x - 1) * 3]);
        }
        assert!(out[0] < 20 && out[(w - 1) * 3] > 240);
    }

    #[test]
    fn non_finite_is_black() {
        let p = Plane::from_vec(2, 1, vec![f32::NAN, 1.0]);
        let img = Image::from_planes(vec![p.clone(), p.clone(), p]);
        let out = reinhard(&img, &ReinhardParams::default());
        assert_eq!(&out[0..3], &[0, 0, 0]);
        assert!(out[3] > 0);
    }
}
