//! Blur kernels of the simulation: deltas, kernel files (Levin 2009's matrices or images),
//! random camera-shake trajectories, and their normalisation and centring.

use super::curve::{parse_numbers, read_text};
use crate::error::{Error, Result};
use crate::image::Plane;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// The 1x1 identity kernel.
pub fn delta_kernel() -> Plane<f64> {
    Plane::filled(1, 1, 1.0)
}

/// True when `k` has a single non-zero element equal to 1 (convolution is the identity up to
/// a shift, and a centred one is skipped).
pub(crate) fn is_delta(k: &Plane<f64>) -> bool {
    k.width() % 2 == 1
        && k.height() % 2 == 1
        && k.get(k.width() / 2, k.height() / 2) == 1.0
        && k.data().iter().filter(|&&v| v != 0.0).count() == 1
}

/// Divides a kernel by its sum; errors (naming `what`) if it has negative or non-finite values
/// or sums to zero.
pub fn normalise_kernel(k: &mut Plane<f64>, what: &Path) -> Result<()> {
    if k.data().iter().any(|v| !v.is_finite() || *v < 0.0) {
        return Err(Error::input(
            what,
            "kernel has negative or non-finite values",
        ));
    }
    let s: f64 = k.data().iter().sum();
    if s <= 0.0 {
        return Err(Error::input(
            what,
            "kernel sums to zero; expected a non-negative blur kernel",
        ));
    }
    for v in k.data_mut() {
        *v /= s;
    }
    Ok(())
}

/// Loads a blur kernel: a whitespace- or comma-separated numeric matrix (`.txt`, `.csv`; the
/// Levin 2009 kernels) or a one-channel image (`.png` etc.; colour images use their luma),
/// divided by its sum. Used as a true convolution.
pub fn load_kernel(path: &Path) -> Result<Plane<f64>> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    let mut k = if ext == "txt" || ext == "csv" || ext == "dat" {
        let rows = parse_numbers(&read_text(path)?, path)?;
        let w = rows.first().map_or(0, |r| r.len());
        if w == 0 || rows.iter().any(|r| r.len() != w) {
            return Err(Error::input(
                path,
                "expected a rectangular numeric matrix (one kernel row per line)",
            ));
        }
        Plane::from_vec(w, rows.len(), rows.into_iter().flatten().collect())
    } else {
        let img = image::open(path)
            .map_err(|e| Error::input(path, format!("not a readable kernel image: {e}")))?;
        let g = img.to_luma32f();
        let (w, h) = (g.width() as usize, g.height() as usize);
        Plane::from_vec(w, h, g.into_raw().into_iter().map(f64::from).collect())
    };
    normalise_kernel(&mut k, path)?;
    Ok(k)
}

/// Standard normal variate (Box-Muller on two uniforms of `rng`).
pub(super) fn normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.gen::<f64>(); // (0, 1]
    let u2: f64 = rng.gen::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A random camera-shake trajectory of extent `length_px` (forward.py's `shake_kernel`):
/// Brownian velocity with occasional sharp turns, integrated over 1000 steps, scaled to the
/// extent and centred on its bounding box, splatted bilinearly with a slowly varying dwell weight into an odd square of side
/// `(ceil(L) + 3) | 1`, normalised to sum 1. `length_px <= 0.5` gives a 3x3 delta.
pub fn shake_kernel(rng: &mut impl Rng, length_px: f64) -> Plane<f64> {
    const STEPS: usize = 1000;
    if length_px <= 0.5 || !length_px.is_finite() {
        let mut k = Plane::new(3, 3);
        k.set(1, 1, 1.0);
        return k;
    }
    let mut a: Vec<[f64; 2]> = (0..STEPS)
        .map(|_| [normal(rng) * 0.08, normal(rng) * 0.08])
        .collect();
    for ai in a.iter_mut() {
        if rng.gen::<f64>() < 0.004 {
            ai[0] += normal(rng) * 1.5;
            ai[1] += normal(rng) * 1.5;
        }
    }
    let mut v = [normal(rng), normal(rng)];
    let mut p = Vec::with_capacity(STEPS);
    let mut pos = [0.0f64; 2];
    for ai in a.iter() {
        v[0] += ai[0];
        v[1] += ai[1];
        pos[0] += v[0];
        pos[1] += v[1];
        p.push(pos);
    }
    let range = |p: &[[f64; 2]], d: usize| {
        p.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), q| {
                (l.min(q[d]), h.max(q[d]))
            })
    };
    // centred on its bounding box (forward.py centres on the mean, which can push a long
    // path out of the square and cut it); centre_kernel then moves the centroid
    let (rx, ry) = (range(&p, 0), range(&p, 1));
    let mid = [(rx.0 + rx.1) / 2.0, (ry.0 + ry.1) / 2.0];
    for q in p.iter_mut() {
        q[0] -= mid[0];
        q[1] -= mid[1];
    }
    let ptp = |d: usize| {
        let (lo, hi) = range(&p, d);
        hi - lo
    };
    let ext = ptp(0).max(ptp(1)).max(1e-9);
    for q in p.iter_mut() {
        q[0] *= length_px / ext;
        q[1] *= length_px / ext;
    }
    let span = rng.gen_range(2.0..8.0);
    let phase = rng.gen_range(0.0..6.0);
    let n = ((length_px.ceil() as usize) + 3) | 1;
    let c = (n / 2) as f64;
    let mut k = Plane::new(n, n);
    for (i, q) in p.iter().enumerate() {
        let t = span * i as f64 / (STEPS - 1) as f64;
        let wgt = 1.0 + 0.5 * (t + phase).sin();
        let (px, py) = (q[0] + c, q[1] + c);
        let (ix, iy) = (px.floor(), py.floor());
        let (fx, fy) = (px - ix, py - iy);
        for (ddx, ddy, w) in [
            (0, 0, (1.0 - fx) * (1.0 - fy)),
            (1, 0, fx * (1.0 - fy)),
            (0, 1, (1.0 - fx) * fy),
            (1, 1, fx * fy),
        ] {
            let (x, y) = (ix as i64 + ddx, iy as i64 + ddy);
            if x >= 0 && y >= 0 && (x as usize) < n && (y as usize) < n {
                let old = k.get(x as usize, y as usize);
                k.set(x as usize, y as usize, old + w * wgt);
            }
        }
    }
    let s: f64 = k.data().iter().sum();
    for v in k.data_mut() {
        *v /= s;
    }
    k
}

/// Shifts a kernel (integer shift) so that its centroid sits at the centre pixel, crops it to
/// the smallest odd square around the centre holding all its mass (side at least 3), and
/// normalises it to sum 1 (forward.py's `centre_kernel`).
pub fn centre_kernel(k: &Plane<f64>) -> Plane<f64> {
    let (kw, kh) = (k.width(), k.height());
    let n = kw.max(kh) | 1;
    let m = n + 8;
    let mut pad = Plane::<f64>::new(m, m);
    for y in 0..kh {
        for x in 0..kw {
            pad.set(x + 4, y + 4, k.get(x, y));
        }
    }
    let (mut cx, mut cy) = (0.0, 0.0);
    for y in 0..m {
        for x in 0..m {
            cx += pad.get(x, y) * x as f64;
            cy += pad.get(x, y) * y as f64;
        }
    }
    let s0: f64 = pad.data().iter().sum();
    if s0 > 0.0 {
        cx /= s0;
        cy /= s0;
    }
    let sy = ((m / 2) as f64 - cy).round_ties_even() as i64;
    let sx = ((m / 2) as f64 - cx).round_ties_even() as i64;
    let mi = m as i64;
    let rolled = Plane::from_fn(m, m, |x, y| {
        let xs = (x as i64 - sx).rem_euclid(mi) as usize;
        let ys = (y as i64 - sy).rem_euclid(mi) as usize;
        pad.get(xs, ys)
    });
    let c = m / 2;
    let mut r = 1usize;
    for y in 0..m {
        for x in 0..m {
            if rolled.get(x, y) > 0.0 {
                r = r.max(x.abs_diff(c)).max(y.abs_diff(c));
            }
        }
    }
    let side = 2 * r + 1;
    let mut out = Plane::from_fn(side, side, |x, y| rolled.get(c - r + x, c - r + y));
    let s: f64 = out.data().iter().sum();
    if s > 0.0 {
        for v in out.data_mut() {
            *v /= s;
        }
    }
    out
}

/// Centred shake kernels of the given extents (pixels), one per frame, from ChaCha8 stream
/// 1000 of `seed`.
pub fn shake_kernels(lengths: &[f64], seed: u64) -> Vec<Plane<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(1000);
    lengths
        .iter()
        .map(|&l| centre_kernel(&shake_kernel(&mut rng, l)))
        .collect()
}

/// The centroid (x, y) of a kernel, in pixels from its top-left element.
pub fn kernel_centroid(k: &Plane<f64>) -> (f64, f64) {
    let (mut sx, mut sy, mut s) = (0.0, 0.0, 0.0);
    for y in 0..k.height() {
        for x in 0..k.width() {
            let v = k.get(x, y);
            sx += v * x as f64;
            sy += v * y as f64;
            s += v;
        }
    }
    (sx / s, sy / s)
}
