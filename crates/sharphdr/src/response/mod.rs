//! Camera response recovery (Debevec & Malik 1997): per channel, g over 256 codes.

pub mod debevec1997;
pub mod sampling;
pub mod weights;

use crate::align::{rigid, Transform};
use crate::error::{Error, Result};
use crate::image::{Codes, Image, Plane};

/// The inverse camera response per channel: `g[c][z]` is the natural log of the relative
/// exposure that produces code z in channel c. Monotonic non-decreasing; green (or the only
/// channel) at code 128 is 0; red and blue are balanced against green.
#[derive(Clone, Debug, PartialEq)]
pub struct ResponseCurve {
    /// Per channel (R, G, B or the one grey channel), g at codes 0..=255, natural log.
    pub g: Vec<[f64; 256]>,
}

impl ResponseCurve {
    /// A linear response: exposure proportional to the code (code 0 treated as 0.5).
    pub fn linear(n_channels: usize) -> Self {
        let mut t = [0.0; 256];
        for (z, v) in t.iter_mut().enumerate() {
            *v = ((z as f64).max(0.5) / 128.0).ln();
        }
        ResponseCurve {
            g: vec![t; n_channels],
        }
    }
    /// Number of channels (1 or 3).
    pub fn n_channels(&self) -> usize {
        self.g.len()
    }
    /// Linear relative exposure for a (possibly fractional) code in channel `c`, interpolating
    /// g linearly between codes.
    #[inline]
    pub fn exposure(&self, c: usize, code: f32) -> f32 {
        let z = code.clamp(0.0, 255.0);
        let i = (z as usize).min(254);
        let f = (z - i as f32) as f64;
        let t = &self.g[c];
        (t[i] * (1.0 - f) + t[i + 1] * f).exp() as f32
    }
}

/// How red and blue are balanced against green after the per-channel solves (paper 3.6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ColourBalance {
    /// Every channel keeps its own anchor `g(128) = 0`: a surface that reaches code 128 in
    /// every channel of a frame is neutral.
    Anchor,
    /// Red and blue are shifted by the least-squares offset that brings their curve onto
    /// green's over the mid codes 16..=239, weighted by how well both channels are sampled
    /// at each code (the paper's assumption: the three responses are very similar). More
    /// robust than one code's anchor against noise in either curve.
    LeastSquares,
}

/// Parameters of [`recover`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ResponseParams {
    /// Smoothness weight lambda on g'' (Debevec's lambda), relative to the average data
    /// weight per code (dimensionless). Default 50; range `[0, 1e6]`; larger values give a
    /// smoother curve but bias the strongly curved dark end.
    pub smoothness: f64,
    /// Number of sample pixels per channel. Default 1000; at least 16 (more only cost a
    /// little assembly time: O(samples x frames^2)).
    pub samples: usize,
    /// Seed for the sample choice (ChaCha8). Default 0.
    pub seed: u64,
    /// Colour balance of red and blue against green. Default [`ColourBalance::LeastSquares`].
    pub balance: ColourBalance,
}

impl Default for ResponseParams {
    fn default() -> Self {
        ResponseParams {
            smoothness: 50.0,
            samples: 1000,
            seed: 0,
            balance: ColourBalance::LeastSquares,
        }
    }
}

/// Half-width (codes) of the running mean applied after the monotone fit.
const SMOOTH_RADIUS: usize = 2;

/// A running mean over `2 r + 1` codes (the window shrinks symmetrically at the ends, so codes
/// 0 and 255 keep their values). It removes the flat steps that the monotone fit leaves where
/// the unconstrained solution wiggled (a flat step maps a range of codes to one radiance:
/// banding), and keeps the curve non-decreasing: a mean of a shifted non-decreasing sequence
/// is non-decreasing.
pub(crate) fn smooth_monotone(g: &mut [f64; 256], r: usize) {
    let src = *g;
    for (z, v) in g.iter_mut().enumerate() {
        let k = r.min(z).min(255 - z);
        let s: f64 = src[z - k..=z + k].iter().sum();
        *v = s / (2 * k + 1) as f64;
    }
}

/// Makes `g` non-decreasing by pool-adjacent-violators (the least-squares monotone fit, so a
/// correct curve is untouched and a noisy wiggle is flattened only where it decreases).
pub(crate) fn make_monotone(g: &mut [f64; 256]) {
    // blocks of (sum, count)
    let mut blocks: Vec<(f64, usize)> = Vec::with_capacity(256);
    for &v in g.iter() {
        blocks.push((v, 1));
        while blocks.len() >= 2 {
            let (s1, n1) = blocks[blocks.len() - 1];
            let (s0, n0) = blocks[blocks.len() - 2];
            if s0 / n0 as f64 > s1 / n1 as f64 {
                blocks.pop();
                let last = blocks.len() - 1;
                blocks[last] = (s0 + s1, n0 + n1);
            } else {
                break;
            }
        }
    }
    let mut z = 0;
    for (s, n) in blocks {
        for _ in 0..n {
            g[z] = s / n as f64;
            z += 1;
        }
    }
}

/// The response step of the joint estimation (paper section 3.5): per channel, g re-fitted
/// to the exposures a deblurred radiance predicts for the observed codes
/// ([`debevec1997::solve_known`]: hat weights, `smoothness` on g''), then made monotone and
/// smoothed as [`recover`]'s curves are. `observations[c]` holds channel c's codes and the
/// natural log of the exposure predicted for each (`(E * K_i)(p) t_i`). No colour balance:
/// the radiance's own channels fix it. The scale is fixed once: every channel is shifted by
/// the same `offset` (returned) that puts green (or the only channel) at `g(128) = 0`, so
/// the radiance the curve belongs to is the input radiance times `exp(-offset)`.
pub fn refit(
    observations: &[(Vec<u8>, Vec<f64>)],
    smoothness: f64,
) -> Result<(ResponseCurve, f64)> {
    let mut curves = Vec::with_capacity(observations.len());
    for (c, (codes, log_x)) in observations.iter().enumerate() {
        let mut g = debevec1997::solve_known(codes, log_x, smoothness).map_err(|e| match e {
            Error::Numerical(m) => Error::Numerical(format!("{m} (channel {c})")),
            e => e,
        })?;
        make_monotone(&mut g);
        smooth_monotone(&mut g, SMOOTH_RADIUS);
        curves.push(g);
    }
    let gc = if curves.len() == 3 { 1 } else { 0 };
    let offset = curves.get(gc).map(|g| g[128]).unwrap_or(0.0);
    for g in curves.iter_mut() {
        for v in g.iter_mut() {
            *v -= offset;
        }
    }
    Ok((ResponseCurve { g: curves }, offset))
}

/// Recovers g from aligned frames (codes in `[0, 255]`, short to long), their validity masks
/// (1 = the pixel came from inside the frame) and relative exposures; `reference` is the
/// frame whose flat regions give the samples (see [`sampling`]).
///
/// Per channel: Debevec & Malik's least squares ([`debevec1997`]) with hat weights (zero at 0
/// and 255), smoothness `params.smoothness` on g'', fractional (16-bit) codes rounded to the
/// nearest of the 256 bins; then made monotone (pool-adjacent-violators, then a 5-code running mean) and, for RGB, balanced
/// against green ([`ColourBalance`]). Green (or the only channel) has `g(128) = 0`.
///
/// Errors: inconsistent inputs ([`Error::InvalidParameter`], [`Error::Bracket`]), fewer than
/// two frames, or data that cannot determine the curve ([`Error::Numerical`]).
pub fn recover(
    frames: &[Image],
    valid: &[Plane<u8>],
    exposures: &[f64],
    reference: usize,
    params: &ResponseParams,
) -> Result<ResponseCurve> {
    crate::bracket::check_inputs(frames, valid, exposures)?;
    check_params(frames.len(), reference, params)?;
    let guide = frames[reference].guide_channel();
    let grid = sampling::Grid::new(guide.width(), guide.height());
    solve_curves(
        frames.len(),
        frames[0].n_channels(),
        &grid,
        &sampling::grid_flatness_of(&grid, guide),
        &|f, c, idx| frames[f].channels[c].data()[idx],
        &|k| {
            let idx = grid.index(k);
            valid.iter().all(|v| v.data()[idx] != 0)
        },
        exposures,
        reference,
        params,
    )
}

/// [`recover`] on compact, unwarped frames and their motions against the reference (the
/// identity for the reference): the same curve, bit for bit, as `recover` on the frames
/// warped by [`rigid::warp_codes`], without warping them: only the pixels the sampler
/// looks at are resampled (the warp's own kernel, `align::rigid::warp_pixel`), and validity is
/// the warp's, computed from the motion.
pub fn recover_warped(
    codes: &[Codes],
    transforms: &[Transform],
    exposures: &[f64],
    reference: usize,
    params: &ResponseParams,
) -> Result<ResponseCurve> {
    crate::bracket::check_compact_inputs(codes, transforms, exposures)?;
    let (w, h, nc) = (codes[0].width(), codes[0].height(), codes[0].n_channels());
    check_params(codes.len(), reference, params)?;
    let mats: Vec<Option<[f64; 6]>> = transforms
        .iter()
        .map(|t| (!rigid::is_identity(t)).then(|| rigid::matrix(t, w, h)))
        .collect();
    let value = |f: usize, c: usize, idx: usize| -> f32 {
        rigid::warped_code(&codes[f], mats[f].as_ref(), w, h, idx, c).unwrap_or(0.0)
    };
    // the reference's flatness at the sampler's candidates: from its codes' rows (the usual
    // case, the reference being the identity) or its warped guide plane
    let grid = sampling::Grid::new(w, h);
    let flat = match &mats[reference] {
        None => {
            let (r, g) = (&codes[reference], codes[reference].guide_index());
            sampling::grid_flatness(&grid, h, &|y, out: &mut [f32]| r.row_into(g, y, out))
        }
        Some(_) => {
            let (img, _) = rigid::warp_codes(&codes[reference], &transforms[reference]);
            sampling::grid_flatness_of(&grid, img.guide_channel())
        }
    };
    // valid in every frame: the warps' masks, computed from the motions; each mask is an
    // interval of every row ([`rigid::inside_span`])
    let spans: Vec<(usize, usize)> = {
        use rayon::prelude::*;
        (0..h)
            .into_par_iter()
            .map(|y| {
                mats.iter()
                    .flatten()
                    .map(|m| rigid::inside_span(w, h, m, y))
                    .fold((0, w), |a, b| (a.0.max(b.0), a.1.min(b.1)))
            })
            .collect()
    };
    let valid = |k: usize| {
        let (x, y) = grid.xy(k);
        (spans[y].0..spans[y].1).contains(&x)
    };
    solve_curves(
        codes.len(),
        nc,
        &grid,
        &flat,
        &value,
        &valid,
        exposures,
        reference,
        params,
    )
}

/// Parameter checks shared by [`recover`] and [`recover_warped`].
fn check_params(n: usize, reference: usize, params: &ResponseParams) -> Result<()> {
    if n < 2 {
        return Err(Error::Bracket(
            "response recovery needs at least two exposures".into(),
        ));
    }
    if reference >= n {
        return Err(Error::InvalidParameter(format!(
            "reference frame {reference} is out of range; there are {n} frames"
        )));
    }
    if !(params.smoothness.is_finite() && (0.0..=1e6).contains(&params.smoothness)) {
        return Err(Error::InvalidParameter(format!(
            "response smoothness {} is out of range; expected 0..=1e6",
            params.smoothness
        )));
    }
    if params.samples < 16 {
        return Err(Error::InvalidParameter(format!(
            "response samples {} is too few; expected at least 16",
            params.samples
        )));
    }
    Ok(())
}

/// The per-channel solves, monotone fits and colour balance of [`recover`] on a bracket of
/// `n` frames of `nc` channels read through `value(frame, channel, pixel index)` (aligned
/// codes) and `valid(k)` (candidate `k` of `grid` is valid in every frame), with the
/// reference's flatness at the candidates.
#[allow(clippy::too_many_arguments)]
fn solve_curves(
    n: usize,
    nc: usize,
    grid: &sampling::Grid,
    flat: &[f32],
    value: &(dyn Fn(usize, usize, usize) -> f32 + Sync),
    valid: &(dyn Fn(usize) -> bool + Sync),
    exposures: &[f64],
    reference: usize,
    params: &ResponseParams,
) -> Result<ResponseCurve> {
    use rayon::prelude::*;
    let log_t: Vec<f64> = exposures.iter().map(|t| t.ln()).collect();
    // validity does not depend on the channel: tested once per candidate
    let ok: Vec<bool> = (0..grid.len()).into_par_iter().map(valid).collect();
    // the channels are independent: solved in parallel, errors reported in channel order
    let per_channel: Vec<Result<([f64; 256], [f64; 256])>> = (0..nc)
        .into_par_iter()
        .map(|c| {
            let idx = sampling::select_with(
                &|idx| value(reference, c, idx),
                &|k| ok[k],
                grid,
                flat,
                c,
                params.samples,
                params.seed,
            );
            let mut codes = Vec::with_capacity(idx.len() * n);
            let mut count = [0.0f64; 256];
            for &p in &idx {
                for f in 0..n {
                    let z = sampling::round_code(value(f, c, p)).clamp(0.0, 255.0) as u8;
                    codes.push(z);
                    count[z as usize] += weights::hat(z as f64);
                }
            }
            let mut g = debevec1997::solve(&debevec1997::System {
                codes: &codes,
                log_t: &log_t,
                lambda: params.smoothness,
            })
            .map_err(|e| match e {
                Error::Numerical(m) => {
                    Error::Numerical(format!("{m} (channel {c} of {nc}, {} samples)", idx.len()))
                }
                e => e,
            })?;
            make_monotone(&mut g);
            smooth_monotone(&mut g, SMOOTH_RADIUS);
            Ok((g, count))
        })
        .collect();
    let mut curves = Vec::with_capacity(nc);
    let mut counts = Vec::with_capacity(nc);
    for r in per_channel {
        let (g, count) = r?;
        curves.push(g);
        counts.push(count);
    }
    if nc == 3 {
        for c in [0, 2] {
            let off = match params.balance {
                ColourBalance::Anchor => -curves[c][128],
                ColourBalance::LeastSquares => {
                    let (mut s, mut m) = (0.0, 0.0);
                    for z in 16..=239 {
                        let wz = counts[c][z].min(counts[1][z]);
                        s += wz * (curves[1][z] - curves[c][z]);
                        m += wz;
                    }
                    if m > 0.0 {
                        s / m
                    } else {
                        -curves[c][128]
                    }
                }
            };
            for v in curves[c].iter_mut() {
                *v += off;
            }
        }
    }
    // green (or grey) at code 128 is exactly 0
    let gc = if nc == 3 { 1 } else { 0 };
    let s = curves[gc][128];
    for t in curves.iter_mut() {
        for v in t.iter_mut() {
            *v -= s;
        }
    }
    Ok(ResponseCurve { g: curves })
}

impl ResponseCurve {
    /// The CSV form: header `code,red,green,blue`, 256 rows, each value the linear relative
    /// exposure that produces that code (green at code 128 = 1). Grey curves repeat the one
    /// channel three times.
    pub fn to_csv(&self) -> String {
        let mut s = String::from("code,red,green,blue\n");
        for z in 0..256 {
            let v: Vec<f64> = (0..3)
                .map(|c| self.g[c.min(self.g.len() - 1)][z].exp())
                .collect();
            s.push_str(&format!("{z},{:.9e},{:.9e},{:.9e}\n", v[0], v[1], v[2]));
        }
        s
    }

    /// Parses the CSV form written by [`ResponseCurve::to_csv`] (header `code,red,green,blue`,
    /// 256 rows, positive non-decreasing values). `n_channels` 1 takes the green column.
    /// `path` names the file in errors.
    pub fn from_csv(text: &str, path: &std::path::Path, n_channels: usize) -> Result<Self> {
        use crate::error::Error;
        let bad = |msg: String| Error::input(path, msg);
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let header = lines.next().ok_or_else(|| {
            bad("empty file; expected a CSV with header code,red,green,blue".into())
        })?;
        let cols: Vec<String> = header.split(',').map(|c| c.trim().to_lowercase()).collect();
        if cols != ["code", "red", "green", "blue"] {
            return Err(bad(format!(
                "header is {header:?}; expected code,red,green,blue"
            )));
        }
        let mut g = vec![[f64::NAN; 256]; 3];
        let mut seen = [false; 256];
        for (k, line) in lines.enumerate() {
            let row = k + 2;
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            if f.len() != 4 {
                return Err(bad(format!(
                    "line {row}: expected 4 fields, got {}",
                    f.len()
                )));
            }
            let z: usize = f[0]
                .parse()
                .ok()
                .filter(|&z: &usize| z < 256)
                .ok_or_else(|| {
                    bad(format!(
                        "line {row}: code {:?} is not an integer 0..255",
                        f[0]
                    ))
                })?;
            if seen[z] {
                return Err(bad(format!("line {row}: code {z} appears twice")));
            }
            seen[z] = true;
            for c in 0..3 {
                let v: f64 = f[c + 1].parse().map_err(|_| {
                    bad(format!("line {row}: value {:?} is not a number", f[c + 1]))
                })?;
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(format!(
                        "line {row}: value {v} must be a positive finite exposure"
                    )));
                }
                g[c][z] = v.ln();
            }
        }
        if let Some(z) = seen.iter().position(|s| !s) {
            return Err(bad(format!(
                "code {z} is missing; expected 256 rows, codes 0..255"
            )));
        }
        for (c, t) in g.iter().enumerate() {
            if let Some(z) = (1..256).find(|&z| t[z] < t[z - 1] - 1e-12) {
                return Err(bad(format!(
                    "column {} decreases at code {z}; a response must be non-decreasing",
                    ["red", "green", "blue"][c]
                )));
            }
        }
        // fix the scale: green at code 128 = 1
        let s = g[1][128];
        for t in g.iter_mut() {
            for v in t.iter_mut() {
                *v -= s;
            }
        }
        let g = if n_channels == 1 { vec![g[1]] } else { g };
        Ok(ResponseCurve { g })
    }
}
