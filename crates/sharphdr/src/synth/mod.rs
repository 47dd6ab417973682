//! The forward model of a hand-held bracket (tests, benches, `simulate`).
//!
//! Frame i of a bracket is rendered from a ground-truth radiance `E` (paper section 4, and
//! `../shared/eval/forward.py`, which this module follows step for step):
//!
//! `Z_i = Q(f((W_i(E) conv K_i) * t_i + n_i))`
//!
//! - `W_i`: rigid camera motion ([`Transform`]): a scene point at pixel p of the reference appears
//!   in frame i at `A (p - c) + c + (dx, dy)`; the frame is resampled from `E` at the inverse map
//!   with Catmull-Rom bicubic interpolation and reflect-101 borders.
//! - `K_i`: a blur kernel, applied as a true convolution (`scipy.signal.fftconvolve` "same"
//!   alignment: element `((h - 1) / 2, (w - 1) / 2)` is the origin) with reflect-101 borders,
//!   through real FFTs; the result is clamped at 0.
//! - `t_i = 2^(-9 + i * stops)` seconds; `E` is first scaled ("metered") so that the reference
//!   (middle) frame maps the log-average luminance to 0.18 of full scale.
//! - `n_i`: Poisson-Gaussian sensor noise in units of full scale: standard deviation
//!   `sqrt(clip(x, 0, 1) / 6000 + (0.4 / 255)^2)` (full well about 6000 e-).
//! - `f`: the camera response ([`Curve`]) on `[0, 1]`; `Q`: `round(255 f(clip(x, 0, 1)))`
//!   (round half to even, like numpy).
//!
//! Everything random comes from ChaCha8 streams of one seed: stream 0 the motion, stream
//! `1 + i` the noise of frame i, stream 1000 the shake kernels of [`shake_kernels`]; frames
//! are rendered in parallel with identical bits for any thread count.

use crate::align::Transform;
use crate::error::{Error, Result};
use crate::image::{Image, Plane};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use realfft::num_complex::Complex;
use realfft::RealFftPlanner;
use std::path::Path;

/// Rec. 709 luminance weights (R, G, B).
pub const LUM: [f64; 3] = [0.2126, 0.7152, 0.0722];

/// Number of samples of the response written to [`Truth::curve_samples`].
pub const CURVE_SAMPLES: usize = 1024;

// ---------------------------------------------------------------------------------------------
// response curves
// ---------------------------------------------------------------------------------------------

/// How a curve maps normalised exposure to normalised brightness.
#[derive(Clone, Debug, PartialEq)]
pub enum CurveKind {
    /// Piecewise linear through `(x[j], y[j])` (numpy `interp`), one table for all channels
    /// (the DoRF curves).
    Table1 { x: Vec<f64>, y: Vec<f64> },
    /// Piecewise linear per channel (R, G, B): `(x[c][j], y[c][j])`.
    Table3 { x: [Vec<f64>; 3], y: [Vec<f64>; 3] },
    /// The sRGB opto-electronic transfer function.
    Srgb,
    /// `v^(1 / gamma)`.
    Gamma(f64),
}

/// A camera response `f: [0, 1] -> [0, 1]` (normalised exposure to normalised brightness,
/// code = 255 f), with the name and description written to `truth.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct Curve {
    /// Short name in `forward.py`'s spelling: `dorf50`, `srgb`, `gamma2.2`, or a file name.
    pub name: String,
    /// Human description (`DoRF curve 50`, `sRGB OETF`, `gamma 2.2`, ...).
    pub desc: String,
    /// The mapping.
    pub kind: CurveKind,
}

/// `numpy.interp(x, xp, fp)` exactly (xp non-decreasing; constant beyond the ends).
pub fn np_interp(x: f64, xp: &[f64], fp: &[f64]) -> f64 {
    let n = xp.len();
    if x.is_nan() {
        return x;
    }
    if x >= xp[n - 1] {
        return fp[n - 1];
    }
    if x < xp[0] {
        return fp[0];
    }
    // last j with xp[j] <= x (numpy's binary_search_with_guess)
    let j = xp.partition_point(|&v| v <= x) - 1;
    if xp[j] == x {
        return fp[j];
    }
    let slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
    let r = slope * (x - xp[j]) + fp[j];
    if r.is_nan() {
        let r2 = slope * (x - xp[j + 1]) + fp[j + 1];
        if r2.is_nan() && fp[j] == fp[j + 1] {
            return fp[j];
        }
        return r2;
    }
    r
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

fn parse_numbers(text: &str, path: &Path) -> Result<Vec<Vec<f64>>> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let mut row = Vec::new();
        for tok in line.split(|c: char| c.is_whitespace() || c == ',') {
            if tok.is_empty() {
                continue;
            }
            let v: f64 = tok.parse().map_err(|_| {
                Error::input(
                    path,
                    format!(
                        "line {}: {tok:?} is not a number; expected a numeric matrix",
                        i + 1
                    ),
                )
            })?;
            if !v.is_finite() {
                return Err(Error::input(
                    path,
                    format!("line {}: {tok:?} is not finite", i + 1),
                ));
            }
            row.push(v);
        }
        rows.push(row);
    }
    Ok(rows)
}

impl Curve {
    /// DoRF curve `k` (0..=200): row k of `brightness` (`dorf_201_brightness.txt`, 201 rows of
    /// 1024 values) over the axis in `axis` (`dorf_201_irradiance_axis.txt`, 1024 values).
    pub fn dorf(k: usize, brightness: &Path, axis: &Path) -> Result<Curve> {
        let x: Vec<f64> = parse_numbers(&read_text(axis)?, axis)?
            .into_iter()
            .flatten()
            .collect();
        if x.len() < 2 || x.windows(2).any(|w| w[1] < w[0]) {
            return Err(Error::input(
                axis,
                format!(
                    "expected a non-decreasing irradiance axis, got {} values",
                    x.len()
                ),
            ));
        }
        let rows = parse_numbers(&read_text(brightness)?, brightness)?;
        if k >= rows.len() {
            return Err(Error::InvalidParameter(format!(
                "DoRF curve {k} does not exist; {} has curves 0..={}",
                brightness.display(),
                rows.len().saturating_sub(1)
            )));
        }
        let y = rows[k].clone();
        if y.len() != x.len() {
            return Err(Error::input(
                brightness,
                format!(
                    "row {k} has {} values; expected {} (the axis)",
                    y.len(),
                    x.len()
                ),
            ));
        }
        Ok(Curve {
            name: format!("dorf{k}"),
            desc: format!("DoRF curve {k}"),
            kind: CurveKind::Table1 { x, y },
        })
    }

    /// The sRGB OETF.
    pub fn srgb() -> Curve {
        Curve {
            name: "srgb".into(),
            desc: "sRGB OETF".into(),
            kind: CurveKind::Srgb,
        }
    }

    /// `v^(1/g)`; `g` in (0, 100].
    pub fn gamma(g: f64) -> Result<Curve> {
        if !(g > 0.0 && g <= 100.0) {
            return Err(Error::InvalidParameter(format!(
                "gamma {g} is out of range; expected 0 < gamma <= 100"
            )));
        }
        Ok(Curve {
            name: format!("gamma{g}"),
            desc: format!("gamma {g}"),
            kind: CurveKind::Gamma(g),
        })
    }

    /// A response in sharphdr's CSV form (header `code,red,green,blue`, 256 rows, each value the
    /// linear relative exposure that produces that code), inverted to `f` per channel: the
    /// exposure axis is normalised by green's exposure at code 255, so that full scale (1)
    /// gives green code 255.
    pub fn from_csv(path: &Path) -> Result<Curve> {
        let text = read_text(path)?;
        let rc = crate::response::ResponseCurve::from_csv(&text, path, 3)?;
        let top = rc.g[1][255].exp();
        let mut xs: [Vec<f64>; 3] = Default::default();
        let mut ys: [Vec<f64>; 3] = Default::default();
        for c in 0..3 {
            let mut x = Vec::with_capacity(257);
            let mut y = Vec::with_capacity(257);
            x.push(0.0);
            y.push(0.0);
            for z in 0..256 {
                let e = rc.g[c][z].exp() / top;
                if !(e.is_finite() && e >= 0.0) {
                    return Err(Error::input(
                        path,
                        format!("code {z}: exposure not positive"),
                    ));
                }
                x.push(e.max(*x.last().unwrap()));
                y.push(z as f64 / 255.0);
            }
            xs[c] = x;
            ys[c] = y;
        }
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "response.csv".into());
        Ok(Curve {
            desc: format!("table {name}"),
            name,
            kind: CurveKind::Table3 { x: xs, y: ys },
        })
    }

    /// `f(v)` for channel `c` (0 R, 1 G, 2 B); `v` is clipped to `[0, 1]` first.
    #[inline]
    pub fn apply(&self, c: usize, v: f64) -> f64 {
        let v = v.clamp(0.0, 1.0);
        match &self.kind {
            CurveKind::Table1 { x, y } => np_interp(v, x, y),
            CurveKind::Table3 { x, y } => np_interp(v, &x[c.min(2)], &y[c.min(2)]),
            CurveKind::Srgb => {
                if v <= 0.0031308 {
                    12.92 * v
                } else {
                    1.055 * v.powf(1.0 / 2.4) - 0.055
                }
            }
            CurveKind::Gamma(g) => v.powf(1.0 / g),
        }
    }

    /// The green channel's curve at `linspace(0, 1, n)`.
    pub fn samples(&self, n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| self.apply(1, i as f64 / (n - 1).max(1) as f64))
            .collect()
    }
}

// ---------------------------------------------------------------------------------------------
// kernels
// ---------------------------------------------------------------------------------------------

/// The 1x1 identity kernel.
pub fn delta_kernel() -> Plane<f64> {
    Plane::filled(1, 1, 1.0)
}

/// True when `k` has a single non-zero element equal to 1 (convolution is the identity up to
/// a shift, and a centred one is skipped).
fn is_delta(k: &Plane<f64>) -> bool {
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
fn normal(rng: &mut impl Rng) -> f64 {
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

// ---------------------------------------------------------------------------------------------
// image operations (f64 planes as flat vectors)
// ---------------------------------------------------------------------------------------------

/// Reflect-101 index (`abcd|cba`), for any integer.
#[inline]
fn reflect101(i: i64, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let n = n as i64;
    let period = 2 * (n - 1);
    let mut j = i.rem_euclid(period);
    if j >= n {
        j = period - j;
    }
    j as usize
}

/// Catmull-Rom weights for fractional offset t in [0, 1).
#[inline]
fn cubic_weights(t: f64) -> [f64; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    [
        0.5 * (-t3 + 2.0 * t2 - t),
        0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
        0.5 * (-3.0 * t3 + 4.0 * t2 + t),
        0.5 * (t3 - t2),
    ]
}

/// Renders what a frame moved by `tr` sees of `src` (w x h, row-major): output pixel q takes
/// `src` at `A^T (q - c - d) + c` (Catmull-Rom bicubic, reflect-101 borders).
fn warp_plane(src: &[f64], w: usize, h: usize, tr: &Transform) -> Vec<f64> {
    let t = tr.theta_deg.to_radians();
    let (s, co) = t.sin_cos();
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let mut out = vec![0.0; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            let qx = x as f64 - cx - tr.dx;
            let qy = y as f64 - cy - tr.dy;
            // A^T = [[cos, -sin], [sin, cos]]
            let px = co * qx - s * qy + cx;
            let py = s * qx + co * qy + cy;
            let (fx, fy) = (px.floor(), py.floor());
            let wx = cubic_weights(px - fx);
            let wy = cubic_weights(py - fy);
            let (ix, iy) = (fx as i64, fy as i64);
            let mut acc = 0.0;
            for (j, wyj) in wy.iter().enumerate() {
                let yy = reflect101(iy - 1 + j as i64, h);
                let r = &src[yy * w..(yy + 1) * w];
                let mut racc = 0.0;
                for (i, wxi) in wx.iter().enumerate() {
                    racc += wxi * r[reflect101(ix - 1 + i as i64, w)];
                }
                acc += wyj * racc;
            }
            *o = acc;
        }
    });
    out
}

/// The smallest size >= n whose prime factors are 2, 3 and 5.
#[allow(clippy::manual_is_multiple_of)] // is_multiple_of needs Rust 1.87; the MSRV is 1.80
fn smooth_size(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut r = m;
        for p in [2, 3, 5] {
            while r % p == 0 {
                r /= p;
            }
        }
        if r == 1 {
            return m;
        }
        m += 1;
    }
}

/// A complex FFT of length n made of two real FFTs (realfft exposes no complex FFT):
/// `fft(a + i b) = fft(a) + i fft(b)`, each half spectrum extended by Hermitian symmetry;
/// the unnormalised inverse is `conj(fft(conj(.)))`.
struct ColumnFft {
    n: usize,
    r2c: std::sync::Arc<dyn realfft::RealToComplex<f64>>,
}

impl ColumnFft {
    fn new(planner: &mut RealFftPlanner<f64>, n: usize) -> Self {
        ColumnFft {
            n,
            r2c: planner.plan_fft_forward(n),
        }
    }

    fn forward(&self, data: &mut [Complex<f64>]) {
        let n = self.n;
        let mut re: Vec<f64> = data.iter().map(|c| c.re).collect();
        let mut im: Vec<f64> = data.iter().map(|c| c.im).collect();
        let mut a = vec![Complex::new(0.0, 0.0); n / 2 + 1];
        let mut b = a.clone();
        self.r2c.process(&mut re, &mut a).expect("fft sizes");
        self.r2c.process(&mut im, &mut b).expect("fft sizes");
        for (v, d) in data.iter_mut().enumerate() {
            let (av, bv) = if v <= n / 2 {
                (a[v], b[v])
            } else {
                (a[n - v].conj(), b[n - v].conj())
            };
            *d = Complex::new(av.re - bv.im, av.im + bv.re);
        }
    }

    fn inverse(&self, data: &mut [Complex<f64>]) {
        for d in data.iter_mut() {
            *d = d.conj();
        }
        self.forward(data);
        for d in data.iter_mut() {
            *d = d.conj();
        }
    }
}

/// Convolution of several w x h planes with one kernel (true convolution, origin at element
/// `((kh - 1) / 2, (kw - 1) / 2)`, reflect-101 borders, like scipy's `fftconvolve(..., "same")`
/// on a reflect-padded image), via 2-D real FFTs.
fn convolve_planes(planes: &[Vec<f64>], w: usize, h: usize, k: &Plane<f64>) -> Vec<Vec<f64>> {
    let (kw, kh) = (k.width(), k.height());
    let (ox, oy) = ((kw - 1) / 2, (kh - 1) / 2);
    // margins must cover the kernel's reach on both sides
    let mx = ox.max(kw - 1 - ox);
    let my = oy.max(kh - 1 - oy);
    let pw = smooth_size(w + 2 * mx);
    let ph = smooth_size(h + 2 * my);
    let nc = pw / 2 + 1;
    let mut planner = RealFftPlanner::<f64>::new();
    let r2c = planner.plan_fft_forward(pw);
    let c2r = planner.plan_fft_inverse(pw);
    let col_fft = ColumnFft::new(&mut planner, ph);

    // forward 2-D transform of a padded real field given by `get(x, y)` over pw x ph;
    // result stored column-major: spectrum[u * ph + v]
    let forward = |get: &(dyn Fn(usize, usize) -> f64 + Sync)| -> Vec<Complex<f64>> {
        let mut rows = vec![Complex::new(0.0, 0.0); ph * nc];
        rows.par_chunks_mut(nc).enumerate().for_each(|(y, out)| {
            let mut inp: Vec<f64> = (0..pw).map(|x| get(x, y)).collect();
            r2c.process(&mut inp, out).expect("fft sizes");
        });
        let mut cols = vec![Complex::new(0.0, 0.0); nc * ph];
        cols.par_chunks_mut(ph).enumerate().for_each(|(u, col)| {
            for (v, c) in col.iter_mut().enumerate() {
                *c = rows[v * nc + u];
            }
            col_fft.forward(col);
        });
        cols
    };

    let kspec = forward(&|x: usize, y: usize| {
        // element (i, j) of the kernel sits at offset (i - ox, j - oy), wrapped
        let i = (x + ox) % pw;
        let j = (y + oy) % ph;
        if i < kw && j < kh {
            k.get(i, j)
        } else {
            0.0
        }
    });
    let norm = 1.0 / (pw * ph) as f64;
    planes
        .iter()
        .map(|src| {
            let get = |x: usize, y: usize| {
                let sx = reflect101(x as i64 - mx as i64, w);
                let sy = reflect101(y as i64 - my as i64, h);
                src[sy * w + sx]
            };
            let mut spec = forward(&get);
            spec.par_chunks_mut(ph).enumerate().for_each(|(u, col)| {
                for (v, c) in col.iter_mut().enumerate() {
                    *c *= kspec[u * ph + v];
                }
                col_fft.inverse(col);
            });
            let mut out = vec![0.0; w * h];
            out.par_chunks_mut(w).enumerate().for_each(|(y, orow)| {
                let py = y + my;
                let mut row: Vec<Complex<f64>> = (0..nc).map(|u| spec[u * ph + py]).collect();
                // the inverse real FFT needs exactly real DC (and Nyquist for even sizes)
                row[0].im = 0.0;
                if pw & 1 == 0 {
                    row[nc - 1].im = 0.0;
                }
                let mut res = vec![0.0; pw];
                c2r.process(&mut row, &mut res).expect("fft sizes");
                for (x, o) in orow.iter_mut().enumerate() {
                    *o = res[x + mx] * norm;
                }
            });
            out
        })
        .collect()
}

/// Area-averaging downscale (OpenCV `INTER_AREA` for shrinking): each output pixel is the
/// mean of the input over its footprint, fractional pixels weighted by coverage.
pub fn resize_area(img: &Image, nw: usize, nh: usize) -> Image {
    let (w, h) = (img.width(), img.height());
    let weights = |n_in: usize, n_out: usize| -> Vec<Vec<(usize, f64)>> {
        let s = n_in as f64 / n_out as f64;
        (0..n_out)
            .map(|o| {
                let (a, b) = (o as f64 * s, (o as f64 + 1.0) * s);
                let mut v = Vec::new();
                let mut i = a.floor() as usize;
                while (i as f64) < b && i < n_in {
                    let cov = (b.min(i as f64 + 1.0) - a.max(i as f64)).max(0.0);
                    if cov > 0.0 {
                        v.push((i, cov / s));
                    }
                    i += 1;
                }
                v
            })
            .collect()
    };
    let wx = weights(w, nw);
    let wy = weights(h, nh);
    let channels = img
        .channels
        .iter()
        .map(|p| {
            let mut tmp = vec![0.0f64; nw * h];
            tmp.par_chunks_mut(nw).enumerate().for_each(|(y, row)| {
                let r = p.row(y);
                for (x, o) in row.iter_mut().enumerate() {
                    *o = wx[x].iter().map(|&(i, c)| r[i] as f64 * c).sum();
                }
            });
            let mut out = vec![0.0f32; nw * nh];
            out.par_chunks_mut(nw).enumerate().for_each(|(y, row)| {
                for (x, o) in row.iter_mut().enumerate() {
                    *o = wy[y].iter().map(|&(j, c)| tmp[j * nw + x] * c).sum::<f64>() as f32;
                }
            });
            Plane::from_vec(nw, nh, out)
        })
        .collect();
    Image::from_planes(channels)
}

// ---------------------------------------------------------------------------------------------
// the simulation
// ---------------------------------------------------------------------------------------------

/// Parameters of [`simulate`].
#[derive(Clone, Debug)]
pub struct SimParams {
    /// Number of frames, 2..=32. Default 5.
    pub frames: usize,
    /// Exposure step between frames in stops, (0, 8]. Default 1. Frame i has
    /// `t_i = 2^(-9 + i * stops)` seconds.
    pub stops: f64,
    /// The camera response. Default sRGB (DoRF curves need their data files).
    pub curve: Curve,
    /// One kernel per frame (short to long exposure), or empty for no blur. Default empty.
    pub kernels: Vec<Plane<f64>>,
    /// Largest random shift per axis, pixels (uniform in `[-m, m]`), >= 0. Default 8.
    pub max_shift_px: f64,
    /// Largest random rotation, degrees (uniform in `[-m, m]`), >= 0. Default 0.5.
    pub max_theta_deg: f64,
    /// Explicit motion per frame, overriding the random one (length `frames`). Default `None`.
    pub motion: Option<Vec<Transform>>,
    /// Poisson-Gaussian sensor noise on. Default true.
    pub noise: bool,
    /// Seed of every random choice. Default 0.
    pub seed: u64,
    /// Downscale (area averaging) so that the longer side is at most this many pixels.
    /// Default `None` (full size).
    pub max_side: Option<usize>,
}

impl Default for SimParams {
    fn default() -> Self {
        SimParams {
            frames: 5,
            stops: 1.0,
            curve: Curve::srgb(),
            kernels: Vec::new(),
            max_shift_px: 8.0,
            max_theta_deg: 0.5,
            motion: None,
            noise: true,
            seed: 0,
            max_side: None,
        }
    }
}

/// The truth about one simulated frame (`truth.json`'s `frames[i]`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameTruth {
    /// File name of the frame (set by the writer; empty from [`simulate`]).
    #[serde(default)]
    pub file: String,
    /// Exposure time, seconds.
    pub time: f64,
    /// Shift x, pixels ([`Transform`] convention).
    pub dx: f64,
    /// Shift y, pixels.
    pub dy: f64,
    /// Rotation, degrees.
    pub theta_deg: f64,
    /// The blur kernel, rows of values (sums to 1).
    #[serde(default)]
    pub kernel: Vec<Vec<f64>>,
}

impl FrameTruth {
    /// The frame's motion.
    pub fn transform(&self) -> Transform {
        Transform {
            dx: self.dx,
            dy: self.dy,
            theta_deg: self.theta_deg,
        }
    }
}

/// Everything known about a simulated bracket; serialises to forward.py's `truth.json` keys.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Truth {
    /// File name of the ground truth radiance (`gt.exr`).
    #[serde(default)]
    pub gt: String,
    /// File name of the source HDR image.
    #[serde(default)]
    pub source: String,
    /// Curve name ([`Curve::name`]).
    #[serde(default)]
    pub curve: String,
    /// Curve description.
    #[serde(default)]
    pub curve_desc: String,
    /// Index of the reference frame.
    pub reference: usize,
    /// Per frame truth, short to long exposure.
    pub frames: Vec<FrameTruth>,
    /// Whether sensor noise was added.
    #[serde(default)]
    pub noise: bool,
    /// The (green) response at `linspace(0, 1, 1024)`.
    pub curve_samples: Vec<f64>,
    /// Seed.
    #[serde(default)]
    pub seed: u64,
    /// `[width, height]` of the frames.
    #[serde(default)]
    pub size: [usize; 2],
}

impl Truth {
    /// Parses a `truth.json` (ours or forward.py's); `path` names the file in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Truth> {
        let t: Truth = serde_json::from_str(text)
            .map_err(|e| Error::input(path, format!("not a truth.json: {e}")))?;
        if t.frames.is_empty() || t.curve_samples.len() < 2 {
            return Err(Error::input(
                path,
                "truth.json needs frames and curve_samples (at least 2)",
            ));
        }
        if t.frames
            .iter()
            .any(|f| !f.time.is_finite() || f.time <= 0.0)
        {
            return Err(Error::input(path, "every frame's time must be positive"));
        }
        Ok(t)
    }

    /// Reads and parses a `truth.json`.
    pub fn read(path: &Path) -> Result<Truth> {
        Truth::from_json(&read_text(path)?, path)
    }
}

/// One rendered frame.
#[derive(Clone, Debug)]
pub struct SimFrame {
    /// 8-bit codes, interleaved RGB, `width * height * 3` bytes.
    pub rgb: Vec<u8>,
    /// Exposure time, seconds.
    pub time: f64,
}

impl SimFrame {
    /// The codes as a planar [`Image`] of three channels with values in `[0, 255]` (the form
    /// of [`crate::bracket::Frame::codes`]).
    pub fn to_image(&self, width: usize, height: usize) -> Image {
        let planes = (0..3)
            .map(|c| {
                Plane::from_vec(
                    width,
                    height,
                    self.rgb
                        .iter()
                        .skip(c)
                        .step_by(3)
                        .map(|&v| v as f32)
                        .collect(),
                )
            })
            .collect();
        Image::from_planes(planes)
    }
}

/// A simulated bracket.
#[derive(Clone, Debug)]
pub struct Simulation {
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Frames, short to long exposure.
    pub frames: Vec<SimFrame>,
    /// Exposure times, seconds, one per frame.
    pub times: Vec<f64>,
    /// Ground-truth radiance in the reference frame's geometry, scaled as the frames saw it
    /// (frame i's sensor saw `gt * t_i` before blur, noise and the response).
    pub gt: Image,
    /// The truth (motion, kernels, curve samples, reference, seed, size).
    pub truth: Truth,
}

/// Replaces NaN, infinities and negative values by 0 (forward.py's `load_gt`).
pub fn sanitise_radiance(img: &mut Image) {
    for p in img.channels.iter_mut() {
        for v in p.data_mut() {
            if !v.is_finite() || *v < 0.0 {
                *v = 0.0;
            }
        }
    }
}

/// Renders a hand-held bracket from ground-truth radiance `gt` (RGB or grey; grey is
/// replicated to RGB). See the module documentation for the model.
pub fn simulate(gt: &Image, params: &SimParams) -> Result<Simulation> {
    let n = params.frames;
    if !(2..=32).contains(&n) {
        return Err(Error::InvalidParameter(format!(
            "frames = {n}; expected 2..=32"
        )));
    }
    if !(params.stops > 0.0 && params.stops <= 8.0) {
        return Err(Error::InvalidParameter(format!(
            "stops = {}; expected 0 < stops <= 8",
            params.stops
        )));
    }
    if !(0.0..=1e4).contains(&params.max_shift_px) || !(0.0..=180.0).contains(&params.max_theta_deg)
    {
        return Err(Error::InvalidParameter(format!(
            "motion = {},{}; expected 0 <= shift <= 10000 px and 0 <= theta <= 180 degrees",
            params.max_shift_px, params.max_theta_deg
        )));
    }
    if !params.kernels.is_empty() && params.kernels.len() != n {
        return Err(Error::InvalidParameter(format!(
            "{} kernels for {n} frames; expected one per frame",
            params.kernels.len()
        )));
    }
    if let Some(m) = &params.motion {
        if m.len() != n {
            return Err(Error::InvalidParameter(format!(
                "{} motions for {n} frames; expected one per frame",
                m.len()
            )));
        }
    }
    if gt.width() < 2 || gt.height() < 2 {
        return Err(Error::InvalidParameter(format!(
            "ground truth is {}x{}; expected at least 2x2",
            gt.width(),
            gt.height()
        )));
    }
    let mut e = if gt.n_channels() >= 3 {
        Image::from_planes(gt.channels[..3].to_vec())
    } else {
        Image::from_planes(vec![gt.channels[0].clone(); 3])
    };
    sanitise_radiance(&mut e);
    if let Some(ms) = params.max_side {
        let (w, h) = (e.width(), e.height());
        if ms < 2 {
            return Err(Error::InvalidParameter(format!(
                "max side {ms}; expected at least 2 px"
            )));
        }
        if w.max(h) > ms {
            let s = ms as f64 / w.max(h) as f64;
            let nw = ((w as f64 * s) as usize).max(1);
            let nh = ((h as f64 * s) as usize).max(1);
            e = resize_area(&e, nw, nh);
        }
    }
    let (w, h) = (e.width(), e.height());
    let reference = n / 2;
    let times: Vec<f64> = (0..n)
        .map(|i| 2f64.powf(-9.0 + i as f64 * params.stops))
        .collect();

    // metering: the reference frame maps the log-average luminance to 0.18 of full scale
    let lum: Vec<f64> = (0..w * h)
        .map(|i| {
            (0..3)
                .map(|c| LUM[c] * e.channels[c].data()[i] as f64)
                .sum()
        })
        .collect();
    let lmax = lum.iter().cloned().fold(0.0f64, f64::max);
    if lmax <= 0.0 {
        return Err(Error::Numerical(
            "ground truth is black everywhere; nothing to meter".into(),
        ));
    }
    let floor = 1e-6 * lmax;
    let logavg = (lum.iter().map(|&l| l.max(floor).ln()).sum::<f64>() / lum.len() as f64).exp();
    let scale = 0.18 / (logavg * times[reference]);
    let scaled: Vec<Vec<f64>> = e
        .channels
        .iter()
        .map(|p| p.data().iter().map(|&v| v as f64 * scale).collect())
        .collect();

    // motion
    let motion: Vec<Transform> = match &params.motion {
        Some(m) => m.clone(),
        None => {
            let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
            rng.set_stream(0);
            let uni = |rng: &mut ChaCha8Rng, m: f64| {
                if m > 0.0 {
                    rng.gen_range(-m..m)
                } else {
                    0.0
                }
            };
            (0..n)
                .map(|i| {
                    if i == reference {
                        Transform::default()
                    } else {
                        let dx = uni(&mut rng, params.max_shift_px);
                        let dy = uni(&mut rng, params.max_shift_px);
                        let th = uni(&mut rng, params.max_theta_deg);
                        Transform {
                            dx,
                            dy,
                            theta_deg: th,
                        }
                    }
                })
                .collect()
        }
    };
    let kernels: Vec<Plane<f64>> = if params.kernels.is_empty() {
        vec![delta_kernel(); n]
    } else {
        params.kernels.clone()
    };

    let curve = &params.curve;
    let frames: Vec<SimFrame> = (0..n)
        .into_par_iter()
        .map(|i| {
            let tr = motion[i];
            let warped: Vec<Vec<f64>> = if tr.dx == 0.0 && tr.dy == 0.0 && tr.theta_deg == 0.0 {
                scaled.clone()
            } else {
                scaled.iter().map(|p| warp_plane(p, w, h, &tr)).collect()
            };
            let blurred = if is_delta(&kernels[i]) {
                warped
            } else {
                let mut b = convolve_planes(&warped, w, h, &kernels[i]);
                for p in b.iter_mut() {
                    for v in p.iter_mut() {
                        *v = v.max(0.0);
                    }
                }
                b
            };
            let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
            rng.set_stream(1 + i as u64);
            let t = times[i];
            let mut rgb = vec![0u8; w * h * 3];
            for (px, out) in rgb.chunks_mut(3).enumerate() {
                for c in 0..3 {
                    let mut x = blurred[c][px] * t;
                    if params.noise {
                        let sd = (x.clamp(0.0, 1.0) / 6000.0 + (0.4f64 / 255.0).powi(2)).sqrt();
                        x += normal(&mut rng) * sd;
                    }
                    let z = (255.0 * curve.apply(c, x.clamp(0.0, 1.0))).round_ties_even();
                    out[c] = z.clamp(0.0, 255.0) as u8;
                }
            }
            SimFrame { rgb, time: t }
        })
        .collect();

    let gt_scaled = Image::from_planes(
        scaled
            .iter()
            .map(|p| Plane::from_vec(w, h, p.iter().map(|&v| v as f32).collect()))
            .collect(),
    );
    let truth = Truth {
        gt: String::new(),
        source: String::new(),
        curve: curve.name.clone(),
        curve_desc: curve.desc.clone(),
        reference,
        frames: (0..n)
            .map(|i| FrameTruth {
                file: String::new(),
                time: times[i],
                dx: motion[i].dx,
                dy: motion[i].dy,
                theta_deg: motion[i].theta_deg,
                kernel: (0..kernels[i].height())
                    .map(|y| kernels[i].row(y).to_vec())
                    .collect(),
            })
            .collect(),
        noise: params.noise,
        curve_samples: curve.samples(CURVE_SAMPLES),
        seed: params.seed,
        size: [w, h],
    };
    Ok(Simulation {
        width: w,
        height: h,
        frames,
        times,
        gt: gt_scaled,
        truth,
    })
}

// ---------------------------------------------------------------------------------------------
// writing frames
// ---------------------------------------------------------------------------------------------

/// A minimal EXIF APP1 segment (little-endian TIFF): ExposureTime `t` seconds, FNumber 8,
/// ISO 100, so that readers find the exposure without `--times`.
fn exif_app1(t: f64) -> Vec<u8> {
    let (num, den): (u32, u32) = if t < 1.0 && ((1.0 / t) - (1.0 / t).round()).abs() < 1e-9 / t {
        (1, (1.0 / t).round() as u32)
    } else {
        (
            (t * 1e6).round().clamp(1.0, u32::MAX as f64) as u32,
            1_000_000,
        )
    };
    let mut tiff: Vec<u8> = Vec::with_capacity(84);
    let u16le = |v: &mut Vec<u8>, x: u16| v.extend_from_slice(&x.to_le_bytes());
    let u32le = |v: &mut Vec<u8>, x: u32| v.extend_from_slice(&x.to_le_bytes());
    tiff.extend_from_slice(b"II*\0");
    u32le(&mut tiff, 8);
    // IFD0 at 8: one entry, the Exif IFD pointer
    u16le(&mut tiff, 1);
    u16le(&mut tiff, 0x8769);
    u16le(&mut tiff, 4); // LONG
    u32le(&mut tiff, 1);
    u32le(&mut tiff, 26);
    u32le(&mut tiff, 0);
    // Exif IFD at 26: three entries, then the two rationals at 68 and 76
    u16le(&mut tiff, 3);
    for (tag, typ, val) in [(0x829A, 5u16, 68u32), (0x829D, 5, 76), (0x8827, 3, 100)] {
        u16le(&mut tiff, tag);
        u16le(&mut tiff, typ);
        u32le(&mut tiff, 1);
        u32le(&mut tiff, val);
    }
    u32le(&mut tiff, 0);
    u32le(&mut tiff, num);
    u32le(&mut tiff, den);
    u32le(&mut tiff, 8);
    u32le(&mut tiff, 1);
    let mut seg = vec![0xFF, 0xE1];
    seg.extend_from_slice(&((2 + 6 + tiff.len()) as u16).to_be_bytes());
    seg.extend_from_slice(b"Exif\0\0");
    seg.extend_from_slice(&tiff);
    seg
}

/// Writes a simulated frame (interleaved 8-bit RGB) atomically: `.png` (best compression) or
/// `.jpg`/`.jpeg` (quality 95, with an EXIF block holding the exposure time `time` seconds,
/// FNumber 8 and ISO 100).
pub fn write_frame(path: &Path, width: usize, height: usize, rgb: &[u8], time: f64) -> Result<()> {
    use image::ImageEncoder;
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    if rgb.len() != width * height * 3 {
        return Err(Error::InvalidParameter(format!(
            "{}: {} bytes do not make a {width}x{height} RGB image",
            path.display(),
            rgb.len()
        )));
    }
    let mut buf: Vec<u8> = Vec::new();
    let res = match ext.as_str() {
        "png" => image::codecs::png::PngEncoder::new_with_quality(
            &mut buf,
            image::codecs::png::CompressionType::Best,
            image::codecs::png::FilterType::Adaptive,
        )
        .write_image(
            rgb,
            width as u32,
            height as u32,
            image::ExtendedColorType::Rgb8,
        ),
        "jpg" | "jpeg" => image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 95)
            .write_image(
                rgb,
                width as u32,
                height as u32,
                image::ExtendedColorType::Rgb8,
            ),
        _ => {
            return Err(Error::InvalidParameter(format!(
                "{}: unknown frame format; expected .png or .jpg",
                path.display()
            )))
        }
    };
    res.map_err(|e| Error::io(path, std::io::Error::other(e.to_string())))?;
    if ext != "png" && buf.len() > 2 {
        let app1 = exif_app1(time);
        buf.splice(2..2, app1);
    }
    crate::io::atomic_write(path, |tmp| {
        std::fs::write(tmp, &buf).map_err(|e| Error::io(tmp, e))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn np_interp_matches_numpy_semantics() {
        let xp = [0.0, 1.0, 1.0, 2.0];
        let fp = [0.0, 1.0, 3.0, 4.0];
        // exact hit on a duplicate takes the last of the run, like numpy
        assert_eq!(np_interp(1.0, &xp, &fp), 3.0);
        assert_eq!(np_interp(0.5, &xp, &fp), 0.5);
        assert_eq!(np_interp(1.5, &xp, &fp), 3.5);
        assert_eq!(np_interp(-1.0, &xp, &fp), 0.0);
        assert_eq!(np_interp(9.0, &xp, &fp), 4.0);
    }

    #[test]
    fn reflect101_indices() {
        let v: Vec<usize> = (-3..8).map(|i| reflect101(i, 4)).collect();
        assert_eq!(v, vec![3, 2, 1, 0, 1, 2, 3, 2, 1, 0, 1]);
    }

    #[test]
    fn fft_convolution_matches_direct() {
        let (w, h) = (23, 17);
        let src: Vec<f64> = (0..w * h).map(|i| ((i * 37) % 11) as f64).collect();
        let k = Plane::from_fn(4, 5, |x, y| (1 + x + 2 * y) as f64);
        let got = &convolve_planes(std::slice::from_ref(&src), w, h, &k)[0];
        let (ox, oy) = (1i64, 2i64);
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for j in 0..5 {
                    for i in 0..4 {
                        let sx = reflect101(x as i64 + ox - i as i64, w);
                        let sy = reflect101(y as i64 + oy - j as i64, h);
                        acc += k.get(i, j) * src[sy * w + sx];
                    }
                }
                // FFT round-off on values of order 1e3: 1e-9 is generous
                assert!((got[y * w + x] - acc).abs() < 1e-9, "{x},{y}");
            }
        }
    }

    #[test]
    fn resize_area_keeps_the_mean() {
        let p = Plane::from_fn(10, 6, |x, y| (x * 3 + y) as f32);
        let img = Image::from_planes(vec![p.clone(), p.clone(), p]);
        let r = resize_area(&img, 5, 3);
        // 2x2 blocks average exactly
        assert!((r.channels[0].get(0, 0) - (0.0 + 3.0 + 1.0 + 4.0) / 4.0).abs() < 1e-6);
        let m0: f64 = img.channels[0]
            .data()
            .iter()
            .map(|&v| v as f64)
            .sum::<f64>()
            / 60.0;
        let m1: f64 = r.channels[0].data().iter().map(|&v| v as f64).sum::<f64>() / 15.0;
        assert!((m0 - m1).abs() < 1e-5);
    }
}
