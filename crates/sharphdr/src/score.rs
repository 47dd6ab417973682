//! Fidelity of an HDR result against ground truth (PSNR-mu, SSIM-mu, log2 RMSE).
//!
//! The definitions are those of `../shared/eval/score.py`, reproduced exactly (its numbers
//! are the project's measuring stick):
//!
//! 1. Both images are cropped by a margin `m = max(40, floor(0.05 min(w, h)))`. The result is
//!    searched over integer shifts `|dx|, |dy| <= 4`; for each, on the ground-truth pixels whose
//!    luminance lies in the measurable range `(lo, hi)` and where the result's luminance is
//!    positive (at least 20 % of the crop, else the shift is skipped), `d = log2 L_r - log2 L_gt`;
//!    the scale is `s = median(d)` and the error `sqrt(mean((d - s)^2))` (the log2 RMSE,
//!    stops). The shift with the smallest error wins (first in dy-major order on ties).
//! 2. The result is divided by `2^s`; with `norm = min(hi, max gt)` and
//!    `mu(h) = ln(1 + 5000 clip(h, 0, 1)) / ln(5001)`, PSNR-mu is
//!    `10 log10(1 / mse)` over the in-range pixels of all three channels of `mu(gt / norm)`
//!    against `mu(result / norm)` (mse floored at 1e-12, so identical images give 120 dB).
//! 3. SSIM-mu is scikit-image's default `structural_similarity(a, b, data_range=1)` (7x7
//!    uniform window, K1 = 0.01, K2 = 0.03, sample covariance, mean over the image less 3 px
//!    at each border) of the mu-law luminances `mu(min(L, hi) / norm)`.
//! 4. Detail ratio: `sqrt(mean |grad mu(L_r)|^2 / mean |grad mu(L_gt)|^2)` (forward
//!    differences); highlight holes: the fraction of pixels with `L_gt >= hi` whose scaled
//!    result luminance is below `hi / 2`.
//!
//! Non-finite result pixels: like score.py, negative values, NaN and +Inf are replaced by 0
//! before scoring (so they are excluded from the scale fit and count as black); their number
//! is reported in [`Scores::nonfinite`] so that callers can warn.

use crate::error::{Error, Result};
use crate::image::Image;
use crate::synth::{np_interp, Truth, LUM};
use rayon::prelude::*;
use std::path::Path;

/// mu of the mu-law tone curve.
pub const MU: f64 = 5000.0;

/// Parameters of [`score`].
#[derive(Clone, Debug, PartialEq)]
pub struct ScoreParams {
    /// Crop margin, pixels; `None` (default) for `max(40, floor(0.05 min(w, h)))`.
    pub margin: Option<usize>,
    /// Largest integer shift searched per axis, pixels. Default 4.
    pub search: usize,
    /// The ground-truth luminance range `(lo, hi)` that counts; `None` (default) for
    /// `(1e-4 * 99.9th percentile, inf)`. Use [`measurable_range`] with a `truth.json`.
    pub lum_range: Option<(f64, f64)>,
}

impl Default for ScoreParams {
    fn default() -> Self {
        ScoreParams {
            margin: None,
            search: 4,
            lum_range: None,
        }
    }
}

/// The scores of one result (score.py's keys).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Scores {
    /// PSNR of the mu-law images, dB (120 for identical images).
    pub psnr_mu: f64,
    /// Fraction of the highlights every frame clipped that came out darker than half the
    /// measurable peak, `[0, 1]`.
    pub highlight_holes: f64,
    /// RMS error of log2 luminance after the scale fit, stops.
    pub log2_rmse: f64,
    /// SSIM of the mu-law luminances, `[-1, 1]`.
    pub ssim_mu: f64,
    /// Gradient energy of the result over that of the ground truth (1 = as much detail).
    pub detail_ratio: f64,
    /// The integer shift `[dx, dy]` applied to the result.
    pub shift: [i32; 2],
    /// The fitted scale: result / gt = `2^scale_log2`.
    pub scale_log2: f64,
    /// Fraction of the cropped pixels inside the luminance range.
    pub valid_frac: f64,
    /// Result values (any channel) that were NaN or infinite and were replaced by 0.
    pub nonfinite: usize,
}

/// numpy's `percentile(v, q)` (linear interpolation); `v` is reordered.
fn percentile(v: &mut [f64], q: f64) -> f64 {
    let n = v.len();
    let pos = q / 100.0 * (n - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    let (_, &mut a, right) = v.select_nth_unstable_by(lo, |a, b| a.total_cmp(b));
    let b = if hi == lo {
        a
    } else {
        right.iter().cloned().fold(f64::INFINITY, f64::min)
    };
    let f = pos - lo as f64;
    // numpy's _lerp: a + (b - a) * f, or b - (b - a) * (1 - f) for f >= 0.5
    let d = b - a;
    if f >= 0.5 {
        b - d * (1.0 - f)
    } else {
        a + d * f
    }
}

/// numpy's `median` (mean of the two middle values for even counts); `v` is reordered.
fn median(v: &mut [f64]) -> f64 {
    let n = v.len();
    let k = n / 2;
    let (left, &mut m, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    if n % 2 == 1 {
        m
    } else {
        let l = left.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        (l + m) / 2.0
    }
}

/// The mu-law tone curve `ln(1 + mu clip(h, 0, 1)) / ln(1 + mu)`.
#[inline]
pub fn mu_law(h: f64) -> f64 {
    (MU * h.clamp(0.0, 1.0)).ln_1p() / MU.ln_1p()
}

/// The luminance range a bracket can measure (score.py's `measurable_range`): from code 3 in
/// the longest exposure to code 252 in the shortest, through the true curve.
pub fn measurable_range(truth: &Truth) -> (f64, f64) {
    let f = running_max(&truth.curve_samples);
    let x = linspace(f.len());
    let tmax = truth.frames.iter().map(|f| f.time).fold(0.0, f64::max);
    let tmin = truth
        .frames
        .iter()
        .map(|f| f.time)
        .fold(f64::INFINITY, f64::min);
    let lo = np_interp(3.0 / 255.0, &f, &x) / tmax;
    let hi = np_interp(252.0 / 255.0, &f, &x) / tmin;
    (lo, hi)
}

fn running_max(v: &[f64]) -> Vec<f64> {
    let mut m = f64::NEG_INFINITY;
    v.iter()
        .map(|&x| {
            m = m.max(x);
            m
        })
        .collect()
}

fn linspace(n: usize) -> Vec<f64> {
    // numpy: start + i * step, with the last element exactly 1
    let step = 1.0 / (n - 1) as f64;
    (0..n)
        .map(|i| if i == n - 1 { 1.0 } else { i as f64 * step })
        .collect()
}

/// RMSE in stops between a recovered inverse response (sharphdr's CSV: `code,red,green,blue`,
/// linear exposure per code; green column) and the true one over codes 8..=247, after removing
/// the unknown scale (score.py's `curve_error`). `path` names the CSV in errors.
pub fn curve_error(response_csv: &str, path: &Path, truth: &Truth) -> Result<f64> {
    let f = running_max(&truth.curve_samples);
    let x = linspace(f.len());
    // the CSV: code column and green column (header names as score.py picks them)
    let mut lines = response_csv.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .ok_or_else(|| Error::input(path, "empty response CSV"))?
        .split(',')
        .map(|s| s.trim().to_lowercase())
        .collect();
    let gcols: Vec<usize> = (1..header.len())
        .filter(|&i| header[i].starts_with('g'))
        .collect();
    let gcol = match gcols.len() {
        0 => {
            return Err(Error::input(
                path,
                "no green column; expected header code,red,green,blue",
            ))
        }
        n if n >= 3 => gcols[1],
        _ => gcols[0],
    };
    let (mut zz, mut gv) = (Vec::new(), Vec::new());
    for (k, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let parse = |i: usize| -> Result<f64> {
            fields
                .get(i)
                .and_then(|s| s.parse::<f64>().ok())
                .ok_or_else(|| Error::input(path, format!("line {}: bad number", k + 2)))
        };
        zz.push(parse(0)?);
        gv.push(parse(gcol)?);
    }
    if zz.len() < 2 {
        return Err(Error::input(path, "fewer than 2 rows"));
    }
    let est: Vec<f64> = (8..248).map(|z| np_interp(z as f64, &zz, &gv)).collect();
    let linear =
        est.iter().all(|&e| e > 0.0) && est.iter().cloned().fold(f64::NEG_INFINITY, f64::max) < 1e6;
    let mut d: Vec<f64> = (8..248)
        .zip(&est)
        .map(|(z, &e)| {
            let est = if linear {
                e.log2()
            } else {
                e / std::f64::consts::LN_2
            };
            let true_g = np_interp(z as f64 / 255.0, &f, &x).max(1e-9).log2();
            est - true_g
        })
        .collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    for v in d.iter_mut() {
        *v -= mean;
    }
    Ok((d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt())
}

/// Mean of `S` over the interior of a 7x7-box SSIM map (skimage defaults, data range 1).
pub fn ssim(a: &[f64], b: &[f64], w: usize, h: usize) -> f64 {
    const R: usize = 3;
    const WIN: usize = 2 * R + 1;
    if w < WIN || h < WIN {
        return f64::NAN;
    }
    let np = (WIN * WIN) as f64;
    let cov_norm = np / (np - 1.0);
    let (c1, c2) = ((0.01f64).powi(2), (0.03f64).powi(2));
    // box sums: horizontal 7-sums per row, then vertical
    let rows: Vec<[f64; 5]> = (0..h * (w - 2 * R))
        .into_par_iter()
        .map(|i| {
            let (y, x) = (i / (w - 2 * R), i % (w - 2 * R) + R);
            let mut s = [0.0; 5];
            for k in x - R..=x + R {
                let (p, q) = (a[y * w + k], b[y * w + k]);
                s[0] += p;
                s[1] += q;
                s[2] += p * p;
                s[3] += q * q;
                s[4] += p * q;
            }
            s
        })
        .collect();
    let iw = w - 2 * R;
    let ih = h - 2 * R;
    // fixed chunking: one partial sum per output row, added in order
    let row_sums: Vec<f64> = (0..ih)
        .into_par_iter()
        .map(|yo| {
            let y = yo + R;
            let mut acc = 0.0;
            for xo in 0..iw {
                let mut s = [0.0; 5];
                for k in y - R..=y + R {
                    let r = &rows[k * iw + xo];
                    for j in 0..5 {
                        s[j] += r[j];
                    }
                }
                let ux = s[0] / np;
                let uy = s[1] / np;
                let uxx = s[2] / np;
                let uyy = s[3] / np;
                let uxy = s[4] / np;
                let vx = cov_norm * (uxx - ux * ux);
                let vy = cov_norm * (uyy - uy * uy);
                let vxy = cov_norm * (uxy - ux * uy);
                let a1 = 2.0 * ux * uy + c1;
                let a2 = 2.0 * vxy + c2;
                let b1 = ux * ux + uy * uy + c1;
                let b2 = vx + vy + c2;
                acc += (a1 * a2) / (b1 * b2);
            }
            acc
        })
        .collect();
    row_sums.iter().sum::<f64>() / (iw * ih) as f64
}

/// Scores `result` against `gt` (both RGB radiance of the same size; grey is replicated).
/// Errors when the sizes differ or no shift leaves enough usable pixels.
pub fn score(result: &Image, gt: &Image, params: &ScoreParams) -> Result<Scores> {
    let (w, h) = (gt.width(), gt.height());
    if result.width() != w || result.height() != h {
        return Err(Error::InvalidParameter(format!(
            "result is {}x{} but the ground truth is {w}x{h}; expected the same size",
            result.width(),
            result.height()
        )));
    }
    let ch = |img: &Image, c: usize| -> Vec<f64> {
        img.channels[c.min(img.n_channels() - 1)]
            .data()
            .iter()
            .map(|&v| v as f64)
            .collect()
    };
    let mut nonfinite = 0usize;
    let res: Vec<Vec<f64>> = (0..3)
        .map(|c| {
            let mut v = ch(result, c);
            for x in v.iter_mut() {
                if !x.is_finite() {
                    nonfinite += usize::from(c < result.n_channels());
                    *x = 0.0;
                } else if *x < 0.0 {
                    *x = 0.0;
                }
            }
            v
        })
        .collect();
    let g: Vec<Vec<f64>> = (0..3).map(|c| ch(gt, c)).collect();
    let lum = |p: &[Vec<f64>], i: usize| p[0][i] * LUM[0] + p[1][i] * LUM[1] + p[2][i] * LUM[2];
    let gl: Vec<f64> = (0..w * h).map(|i| lum(&g, i)).collect();
    let rl: Vec<f64> = (0..w * h).map(|i| lum(&res, i)).collect();
    let m = params
        .margin
        .unwrap_or_else(|| 40usize.max((0.05 * w.min(h) as f64) as usize));
    let s = params.search;
    if w <= 2 * (m + s) || h <= 2 * (m + s) {
        return Err(Error::InvalidParameter(format!(
            "image {w}x{h} is too small for a margin of {m} px and a shift search of {s} px"
        )));
    }
    let (lo, hi) = match params.lum_range {
        Some(r) => r,
        None => {
            let mut v = gl.clone();
            (1e-4 * percentile(&mut v, 99.9), f64::INFINITY)
        }
    };
    let (cw, chh) = (w - 2 * m, h - 2 * m);
    let idx = |x: usize, y: usize| (y + m) * w + x + m;
    let inrange: Vec<bool> = (0..cw * chh)
        .map(|i| {
            let l = gl[idx(i % cw, i / cw)];
            l > lo && l < hi
        })
        .collect();
    let log_gl: Vec<f64> = gl.iter().map(|v| v.log2()).collect();
    let log_rl: Vec<f64> = rl.iter().map(|v| v.log2()).collect();
    let si = s as i64;
    let shifts: Vec<(i64, i64)> = (-si..=si)
        .flat_map(|dy| (-si..=si).map(move |dx| (dx, dy)))
        .collect();
    let fits: Vec<Option<(f64, f64)>> = shifts
        .par_iter()
        .map(|&(dx, dy)| {
            let mut d = Vec::with_capacity(cw * chh);
            for y in 0..chh {
                for x in 0..cw {
                    if !inrange[y * cw + x] {
                        continue;
                    }
                    let j = ((y + m) as i64 + dy) as usize * w + ((x + m) as i64 + dx) as usize;
                    if rl[j] > 0.0 {
                        d.push(log_rl[j] - log_gl[idx(x, y)]);
                    }
                }
            }
            if (d.len() as f64) / ((cw * chh) as f64) < 0.2 {
                return None;
            }
            let mut tmp = d.clone();
            let sc = median(&mut tmp);
            let err = (d.iter().map(|v| (v - sc) * (v - sc)).sum::<f64>() / d.len() as f64).sqrt();
            Some((err, sc))
        })
        .collect();
    let mut best: Option<(f64, i64, i64, f64)> = None;
    for (&(dx, dy), fit) in shifts.iter().zip(&fits) {
        if let Some((err, sc)) = *fit {
            if best.is_none() || best.is_some_and(|b| err < b.0) {
                best = Some((err, dx, dy, sc));
            }
        }
    }
    let (err, dx, dy, sc) = best.ok_or_else(|| {
        Error::Numerical(
            "result has no usable pixels (fewer than 20% positive where the truth is measurable)"
                .into(),
        )
    })?;
    let div = 2f64.powf(sc);
    let rj =
        |x: usize, y: usize| ((y + m) as i64 + dy) as usize * w + ((x + m) as i64 + dx) as usize;
    let gmax = (0..cw * chh)
        .flat_map(|i| {
            let k = idx(i % cw, i / cw);
            [g[0][k], g[1][k], g[2][k]]
        })
        .fold(f64::NEG_INFINITY, f64::max);
    let norm = hi.min(gmax);
    // PSNR over in-range pixels, all channels; per-row partial sums in order
    let row_se: Vec<(f64, usize)> = (0..chh)
        .into_par_iter()
        .map(|y| {
            let (mut se, mut n) = (0.0, 0usize);
            for x in 0..cw {
                if !inrange[y * cw + x] {
                    continue;
                }
                let (k, j) = (idx(x, y), rj(x, y));
                for c in 0..3 {
                    let t = mu_law(g[c][k] / norm) - mu_law(res[c][j] / div / norm);
                    se += t * t;
                    n += 1;
                }
            }
            (se, n)
        })
        .collect();
    let (se, nsel) = row_se
        .iter()
        .fold((0.0, 0usize), |(a, b), &(s, n)| (a + s, b + n));
    let mse = if nsel > 0 { se / nsel as f64 } else { f64::NAN };
    let psnr_mu = 10.0 * (1.0 / mse.max(1e-12)).log10();
    // luminances of the scaled, shifted result crop
    let rls: Vec<f64> = (0..cw * chh)
        .map(|i| {
            let j = rj(i % cw, i / cw);
            (res[0][j] / div) * LUM[0] + (res[1][j] / div) * LUM[1] + (res[2][j] / div) * LUM[2]
        })
        .collect();
    let lg: Vec<f64> = (0..cw * chh)
        .map(|i| mu_law(gl[idx(i % cw, i / cw)].min(hi) / norm))
        .collect();
    let lr: Vec<f64> = rls.iter().map(|&v| mu_law(v.min(hi) / norm)).collect();
    let grad_energy = |a: &[f64]| -> f64 {
        let rows: Vec<f64> = (0..chh - 1)
            .into_par_iter()
            .map(|y| {
                (0..cw - 1)
                    .map(|x| {
                        let p = a[y * cw + x];
                        let gx = a[y * cw + x + 1] - p;
                        let gy = a[(y + 1) * cw + x] - p;
                        gx * gx + gy * gy
                    })
                    .sum::<f64>()
            })
            .collect();
        rows.iter().sum::<f64>() / ((cw - 1) * (chh - 1)) as f64
    };
    let detail = (grad_energy(&lr) / grad_energy(&lg).max(1e-12)).sqrt();
    let (mut n_over, mut n_hole) = (0usize, 0usize);
    for i in 0..cw * chh {
        if gl[idx(i % cw, i / cw)] >= hi {
            n_over += 1;
            if rls[i] < 0.5 * hi {
                n_hole += 1;
            }
        }
    }
    let holes = if n_over > 0 {
        n_hole as f64 / n_over as f64
    } else {
        0.0
    };
    let valid = inrange.iter().filter(|&&b| b).count() as f64 / inrange.len() as f64;
    Ok(Scores {
        psnr_mu,
        highlight_holes: holes,
        log2_rmse: err,
        ssim_mu: ssim(&lg, &lr, cw, chh),
        detail_ratio: detail,
        shift: [dx as i32, dy as i32],
        scale_log2: sc,
        valid_frac: valid,
        nonfinite,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_percentile_match_numpy() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0, 10.0]), 2.5);
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        // numpy.percentile(range(11), 99.9) = 9.99
        let mut v: Vec<f64> = (0..11).map(f64::from).collect();
        assert!((percentile(&mut v, 99.9) - 9.99).abs() < 1e-12);
    }

    #[test]
    fn ssim_of_identical_is_one() {
        let a: Vec<f64> = (0..400).map(|i| ((i * 7) % 13) as f64 / 13.0).collect();
        assert!((ssim(&a, &a, 20, 20) - 1.0).abs() < 1e-12);
        let b: Vec<f64> = a.iter().map(|v| 1.0 - v).collect();
        assert!(ssim(&a, &b, 20, 20) < 0.0);
    }
}
