//! The Debevec-Malik least-squares system.
//!
//! Unknowns: `g(0..=255)` and `ln E_j` for every sample j. Objective
//!
//! ```text
//! sum_ij w(Z_ij) (g(Z_ij) - ln E_j - ln t_i)^2  +  lambda * s * sum_{z=1}^{254} g''(z)^2
//!        + anchor * g(128)^2
//! ```
//!
//! with `w` the [`hat`](super::weights::hat()) weight (zero at 0 and 255), `g''(z) = g(z-1) -
//! 2 g(z) + g(z+1)` and `s = (sum of data weights) / 256` so that `lambda` is dimensionless
//! (relative to the average data weight per code). The smoothness is not weighted, so codes
//! with no data are extrapolated linearly in log exposure (`g'' = 0`).
//!
//! Each `ln E_j` appears only in its own sample's equations, so it is eliminated exactly
//! (Schur complement): the normal equations shrink to a dense 256 x 256 symmetric positive
//! definite system in g, solved by Cholesky in f64. Assembly is O(P N^2) and the solve
//! O(256^3 / 3), a few milliseconds.

use super::weights::hat;
use crate::error::{Error, Result};

/// Observations of one channel: `codes[j * n_frames + i]` is sample j's code (rounded to a
/// bin) in frame i; `log_t[i]` is ln of frame i's relative exposure.
pub struct System<'a> {
    /// Codes, sample-major: `codes[j * n_frames + i]`.
    pub codes: &'a [u8],
    /// ln of each frame's exposure.
    pub log_t: &'a [f64],
    /// Smoothness weight lambda (dimensionless, see the module doc).
    pub lambda: f64,
}

/// Solves the system for g with `g(128) = 0`. Errors when the data cannot determine g (no
/// sample with a non-zero weight in two frames).
pub fn solve(sys: &System) -> Result<[f64; 256]> {
    let n = sys.log_t.len();
    if n == 0 || !sys.codes.len().is_multiple_of(n) {
        return Err(Error::Numerical(
            "response solve: code array does not match the frame count".into(),
        ));
    }
    let mut a = vec![0.0f64; 256 * 256];
    let mut rhs = [0.0f64; 256];
    let mut total_w = 0.0;
    let mut used = 0usize;
    let mut wz = [0.0f64; 256];
    for (z, v) in wz.iter_mut().enumerate() {
        *v = hat(z as f64);
    }
    let mut w = vec![0.0f64; n];
    for sample in sys.codes.chunks_exact(n) {
        let mut d = 0.0;
        let mut wl = 0.0;
        let mut nonzero = 0;
        for i in 0..n {
            w[i] = wz[sample[i] as usize];
            d += w[i];
            wl += w[i] * sys.log_t[i];
            if w[i] > 0.0 {
                nonzero += 1;
            }
        }
        // a sample seen in one frame only says nothing about g (its ln E absorbs it)
        if nonzero < 2 {
            continue;
        }
        used += 1;
        total_w += d;
        for i in 0..n {
            if w[i] == 0.0 {
                continue;
            }
            let zi = sample[i] as usize;
            a[zi * 256 + zi] += w[i];
            rhs[zi] += w[i] * sys.log_t[i] - w[i] * wl / d;
            for k in 0..n {
                if w[k] == 0.0 {
                    continue;
                }
                let zk = sample[k] as usize;
                a[zi * 256 + zk] -= w[i] * w[k] / d;
            }
        }
    }
    if used == 0 {
        return Err(Error::Numerical(
            "response recovery: no sample pixel is well exposed in two or more frames; \
             the bracket may be too far apart or the frames clipped"
                .into(),
        ));
    }
    add_smoothness(&mut a, sys.lambda, total_w);
    // the anchor fixes the scale: g(128) = 0
    a[128 * 256 + 128] += total_w.max(1.0);
    cholesky_solve(&mut a, &mut rhs, 256)?;
    let mut g = rhs;
    let g128 = g[128];
    for v in g.iter_mut() {
        *v -= g128;
    }
    Ok(g)
}

/// The response step of the joint estimation (paper section 3.5, equation 9, in the log
/// domain): g given the exposure each observation should have recorded. `codes[k]` is an
/// observed code and `log_x[k]` the natural log of the exposure predicted for it (`(E * K_i)
/// dt_i` at that pixel); minimises
///
/// ```text
/// sum_k w(Z_k) (g(Z_k) - log_x_k)^2  +  lambda * s * sum_{z=1}^{254} g''(z)^2
/// ```
///
/// with the [`hat`] weight and `s` as in [`solve`]. No anchor: the exposures fix the scale.
/// Errors when fewer than two distinct codes carry weight (the smoothness alone leaves a line
/// undetermined).
pub fn solve_known(codes: &[u8], log_x: &[f64], lambda: f64) -> Result<[f64; 256]> {
    if codes.len() != log_x.len() {
        return Err(Error::Numerical(
            "response refit: codes and exposures differ in count".into(),
        ));
    }
    let mut a = vec![0.0f64; 256 * 256];
    let mut rhs = [0.0f64; 256];
    let mut total_w = 0.0;
    for (&z, &lx) in codes.iter().zip(log_x) {
        let w = hat(z as f64);
        if w <= 0.0 || !lx.is_finite() {
            continue;
        }
        let z = z as usize;
        a[z * 256 + z] += w;
        rhs[z] += w * lx;
        total_w += w;
    }
    let distinct = (0..256).filter(|&z| a[z * 256 + z] > 0.0).count();
    if distinct < 2 {
        return Err(Error::Numerical(format!(
            "response refit: {distinct} code(s) with data (expected at least 2)"
        )));
    }
    add_smoothness(&mut a, lambda, total_w);
    cholesky_solve(&mut a, &mut rhs, 256)?;
    Ok(rhs)
}

/// Adds the smoothness term `lambda * s * sum_{z=1}^{254} (g[z-1] - 2 g[z] + g[z+1])^2`
/// (`s = total_w / 256`, the mean data weight per code) to the 256 x 256 normal matrix `a`,
/// and a tiny ridge that keeps codes far from any data determined even when lambda is 0.
fn add_smoothness(a: &mut [f64], lambda: f64, total_w: f64) {
    let ls = lambda.max(0.0) * total_w / 256.0;
    for z in 1..255 {
        let idx = [z - 1, z, z + 1];
        let c = [1.0, -2.0, 1.0];
        for p in 0..3 {
            for q in 0..3 {
                a[idx[p] * 256 + idx[q]] += ls * c[p] * c[q];
            }
        }
    }
    let ridge = 1e-9 * (total_w / 256.0).max(1e-12);
    for z in 0..256 {
        a[z * 256 + z] += ridge;
    }
}

/// In-place Cholesky (lower) of the n x n SPD matrix `a` (row-major) and solve of `a x = b`;
/// `b` receives x.
fn cholesky_solve(a: &mut [f64], b: &mut [f64], n: usize) -> Result<()> {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return Err(Error::Numerical(format!(
                "response solve: the normal matrix is not positive definite at code {j}"
            )));
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let (ri, rj) = (i * n, j * n);
            let mut s = a[ri + j];
            for k in 0..j {
                s -= a[ri + k] * a[rj + k];
            }
            a[ri + j] = s / d;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i * n + k] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= a[k * n + i] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_a_small_spd_system() {
        let mut a = vec![4.0, 2.0, 2.0, 3.0];
        let mut b = vec![2.0, 1.0];
        cholesky_solve(&mut a, &mut b, 2).unwrap();
        assert!((b[0] - 0.5).abs() < 1e-12 && b[1].abs() < 1e-12);
    }

    #[test]
    fn known_exposures_give_back_the_curve() {
        // codes from a log-gamma curve g(z) = 2.2 ln(z / 128), observed at every code from 10
        // to 245 with the exact log exposure: without smoothness the solve returns g exactly;
        // with lambda = 1 the g'' penalty bends it where g curves most and the hat weight is
        // low (the dark codes: g'' = -2.2 / z^2), so exactness is asked of the mid codes only
        let truth = |z: f64| 2.2 * (z / 128.0).ln();
        let mut codes = vec![];
        let mut lx = vec![];
        for z in 10u8..=245 {
            for _ in 0..3 {
                codes.push(z);
                lx.push(truth(z as f64));
            }
        }
        let g = solve_known(&codes, &lx, 0.0).unwrap();
        for (z, &v) in g.iter().enumerate().take(246).skip(10) {
            let t = truth(z as f64);
            assert!((v - t).abs() < 1e-6, "code {z}: {v} vs {t}");
        }
        let g = solve_known(&codes, &lx, 1.0).unwrap();
        for (z, &v) in g.iter().enumerate().take(224).skip(48) {
            let t = truth(z as f64);
            assert!((v - t).abs() < 2e-3, "code {z}: {v} vs {t}");
        }
        assert!(solve_known(&[0, 255, 7], &[0.0, 1.0, 2.0], 1.0).is_err());
    }

    #[test]
    fn no_usable_sample_is_an_error() {
        let codes = [0u8, 255, 255, 255];
        let e = solve(&System {
            codes: &codes,
            log_t: &[0.0, 1.0],
            lambda: 1.0,
        });
        assert!(e.is_err());
    }
}
