//! Weighted, noise-aware merge of aligned frames into radiance, with no holes.
//!
//! Per pixel and channel `E = sum_i w_i X(Z_i) / t_i / sum_i w_i`, `X = exp(g)`, with
//! - `w_i = t_i^2 / var(x_i)` ([`Weighting::Noise`], the default): the inverse variance of frame
//!   i's estimate under a Poisson-Gaussian sensor model plus 8-bit quantisation through the
//!   slope of g ([`weights::noise_weight`]); for shot-limited pixels this grows like `t_i`, so
//!   longer exposures weigh more where they are not clipped;
//! - times the low-end taper of the channel's own code and the high-end taper of the largest
//!   code over the pixel's channels ([`weights::taper_low`], [`weights::taper_high`]): a frame
//!   clipped in any channel drops out of every channel together, so highlights keep their hue,
//!   and the smooth tapers leave no seams where a frame drops out;
//! - zero where the frame's validity mask is 0.
//!
//! No holes: a channel whose weights are all zero takes the shortest valid frame's value when
//! the pixel is clipped high in every valid frame (it is at least that bright), otherwise the
//! longest valid frame's value (black in every frame: at most that bright).
//!
//! Fractional (16-bit) codes interpolate the per-code tables linearly. Rows run in parallel
//! (rayon); every pixel is computed independently, so the output does not depend on the
//! thread count.
use crate::error::{Error, Result};
use crate::image::{Image, Plane};
use crate::response::weights::{self, NoiseModel};
use crate::response::ResponseCurve;
use rayon::prelude::*;

/// The merged radiance and, per pixel, the index of the frame it trusted most.
#[derive(Clone, Debug)]
pub struct MergeOutput {
    /// Linear scene-referred radiance `exp(g(Z)) / exposure`, same channels as the frames.
    pub radiance: Image,
    /// Per pixel, the index of the frame with the largest weight in the guide (green or grey)
    /// channel; where every weight is zero, the frame the value was taken from.
    pub trusted: Plane<u8>,
}

/// The per-frame weight family of [`merge_with`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Weighting {
    /// Debevec & Malik's hat times the exposure time, `hat(z) * t_i` (with the same tapers).
    HatTimesExposure,
    /// Inverse variance under a Poisson-Gaussian model ([`NoiseModel::default`]).
    #[default]
    Noise,
}

/// Merges aligned frames (codes in `[0, 255]`, short to long exposure) with validity masks
/// (1 = inside the frame) and relative exposures into radiance, with the default
/// [`Weighting::Noise`]. See the module doc.
pub fn merge(
    frames: &[Image],
    valid: &[Plane<u8>],
    exposures: &[f64],
    curve: &ResponseCurve,
) -> Result<MergeOutput> {
    merge_with(frames, valid, exposures, curve, Weighting::default())
}

/// Table resolution: entries per code (fractional codes interpolate between entries).
const LUT: usize = 256;

/// [`merge`] with a chosen [`Weighting`].
pub fn merge_with(
    frames: &[Image],
    valid: &[Plane<u8>],
    exposures: &[f64],
    curve: &ResponseCurve,
    weighting: Weighting,
) -> Result<MergeOutput> {
    crate::response::check_inputs(frames, valid, exposures)?;
    let n = frames.len();
    let nc = frames[0].n_channels();
    if curve.n_channels() != nc {
        return Err(Error::InvalidParameter(format!(
            "the response has {} channel(s), the frames have {nc}",
            curve.n_channels()
        )));
    }
    if n > 255 {
        return Err(Error::Bracket(format!(
            "{n} frames; at most 255 are supported"
        )));
    }
    let (w, h) = (frames[0].width(), frames[0].height());
    let gc = if nc == 3 { 1 } else { 0 };
    // per channel: X(z) = exp(g(z)); per frame and channel: weight(z) without the high taper,
    // already including t^2 (or t) and normalised so the largest is 1 (f32 range safety)
    let model = NoiseModel::default();
    let xs: Vec<[f32; LUT]> = curve
        .g
        .iter()
        .map(|g| {
            let mut t = [0.0f32; LUT];
            for (z, v) in t.iter_mut().enumerate() {
                *v = g[z].exp() as f32;
            }
            t
        })
        .collect();
    let tmax = exposures.iter().cloned().fold(0.0, f64::max);
    let mut wl: Vec<Vec<[f32; LUT]>> = Vec::with_capacity(n);
    for &t in exposures {
        let tr = t / tmax;
        let per_c = curve
            .g
            .iter()
            .map(|g| {
                let base: Vec<f64> = (0..256)
                    .map(|z| match weighting {
                        Weighting::Noise => weights::noise_weight(g, z, &model),
                        Weighting::HatTimesExposure => weights::hat(z as f64),
                    })
                    .collect();
                let bmax = base.iter().cloned().fold(0.0, f64::max).max(1e-300);
                let tf = match weighting {
                    Weighting::Noise => tr * tr,
                    Weighting::HatTimesExposure => tr,
                };
                let mut out = [0.0f32; LUT];
                for (z, v) in out.iter_mut().enumerate() {
                    *v = (base[z] / bmax * tf * weights::taper_low(z as f64)) as f32;
                }
                out
            })
            .collect();
        wl.push(per_c);
    }
    let mut hi = [0.0f32; LUT];
    for (z, v) in hi.iter_mut().enumerate() {
        *v = weights::taper_high(z as f64) as f32;
    }
    let inv_t: Vec<f32> = exposures.iter().map(|t| (1.0 / t) as f32).collect();
    // weight x exposure / t per frame and channel: one lookup per sample for the numerator
    let wxl: Vec<Vec<[f32; LUT]>> = (0..n)
        .map(|i| {
            (0..nc)
                .map(|c| {
                    let mut t = [0.0f32; LUT];
                    for (z, v) in t.iter_mut().enumerate() {
                        *v = ((wl[i][c][z] as f64) * (xs[c][z] as f64) / exposures[i]) as f32;
                    }
                    t
                })
                .collect()
        })
        .collect();

    let mut out: Vec<Vec<f32>> = (0..nc).map(|_| vec![0.0f32; w * h]).collect();
    let mut trusted = vec![0u8; w * h];
    {
        // rows of every output channel, zipped
        type RowOut<'a> = (usize, Vec<&'a mut [f32]>, &'a mut [u8]);
        let mut rows: Vec<RowOut> = Vec::with_capacity(h);
        let mut chans: Vec<std::slice::ChunksMut<f32>> =
            out.iter_mut().map(|c| c.chunks_mut(w)).collect();
        for (y, tr) in trusted.chunks_mut(w).enumerate() {
            let r: Vec<&mut [f32]> = chans.iter_mut().map(|it| it.next().unwrap()).collect();
            rows.push((y, r, tr));
        }
        rows.into_par_iter().for_each_init(
            || RowScratch::new(n, w),
            |sc, (y, mut orow, trow)| {
                // per frame: the common high-end taper (0 where invalid)
                sc.first.fill(u8::MAX);
                sc.last.fill(0);
                sc.any_unclipped.fill(false);
                for i in 0..n {
                    let vr = valid[i].row(y);
                    let srow = &mut sc.s[i * w..(i + 1) * w];
                    let rows: Vec<&[f32]> = frames[i].channels.iter().map(|p| p.row(y)).collect();
                    for x in 0..w {
                        if vr[x] == 0 {
                            srow[x] = 0.0;
                            continue;
                        }
                        if sc.first[x] == u8::MAX {
                            sc.first[x] = i as u8;
                        }
                        sc.last[x] = i as u8;
                        let zmax = rows.iter().fold(0.0f32, |m, r| m.max(r[x]));
                        let v = lookup(&hi, zmax);
                        srow[x] = v;
                        if v > 0.0 {
                            sc.any_unclipped[x] = true;
                        }
                    }
                }
                sc.best_w.fill(0.0);
                sc.best_i.fill(u8::MAX);
                for c in 0..nc {
                    sc.num.fill(0.0);
                    sc.den.fill(0.0);
                    for i in 0..n {
                        let zr = frames[i].channels[c].row(y);
                        let srow = &sc.s[i * w..(i + 1) * w];
                        let (wt_t, wx_t) = (&wl[i][c], &wxl[i][c]);
                        for x in 0..w {
                            let s = srow[x];
                            if s == 0.0 {
                                continue;
                            }
                            let z = zr[x];
                            let wt = lookup(wt_t, z) * s;
                            sc.num[x] += lookup(wx_t, z) * s;
                            sc.den[x] += wt;
                            if c == gc && wt > sc.best_w[x] {
                                sc.best_w[x] = wt;
                                sc.best_i[x] = i as u8;
                            }
                        }
                    }
                    let o = &mut orow[c];
                    for x in 0..w {
                        o[x] = if sc.den[x] > 0.0 {
                            sc.num[x] / sc.den[x]
                        } else {
                            let k = fallback(sc.first[x], sc.last[x], sc.any_unclipped[x], n);
                            lookup(&xs[c], frames[k].channels[c].row(y)[x]) * inv_t[k]
                        };
                    }
                }
                for (x, t) in trow.iter_mut().enumerate() {
                    *t = if sc.best_i[x] == u8::MAX {
                        fallback(sc.first[x], sc.last[x], sc.any_unclipped[x], n) as u8
                    } else {
                        sc.best_i[x]
                    };
                }
            },
        );
    }
    let radiance = Image::from_planes(out.into_iter().map(|d| Plane::from_vec(w, h, d)).collect());
    Ok(MergeOutput {
        radiance,
        trusted: Plane::from_vec(w, h, trusted),
    })
}

/// Per-thread row buffers of the merge.
struct RowScratch {
    /// Per frame and pixel, the common high-end taper (0 where invalid).
    s: Vec<f32>,
    first: Vec<u8>,
    last: Vec<u8>,
    any_unclipped: Vec<bool>,
    num: Vec<f32>,
    den: Vec<f32>,
    best_w: Vec<f32>,
    best_i: Vec<u8>,
}

impl RowScratch {
    fn new(n: usize, w: usize) -> Self {
        RowScratch {
            s: vec![0.0; n * w],
            first: vec![0; w],
            last: vec![0; w],
            any_unclipped: vec![false; w],
            num: vec![0.0; w],
            den: vec![0.0; w],
            best_w: vec![0.0; w],
            best_i: vec![0; w],
        }
    }
}

/// The frame a channel with no weight takes its value from: the shortest valid frame when
/// every valid frame is clipped high at the pixel, else the longest valid frame; the middle
/// frame when no frame is valid.
#[inline]
fn fallback(first: u8, last: u8, any_unclipped: bool, n: usize) -> usize {
    if first == u8::MAX {
        n / 2
    } else if any_unclipped {
        last as usize
    } else {
        first as usize
    }
}

/// Linear interpolation of a per-code table at a (possibly fractional) code, clamped to
/// `[0, 255]`; integer codes read the entry exactly.
#[inline]
fn lookup(t: &[f32; LUT], z: f32) -> f32 {
    let z = z.clamp(0.0, 255.0);
    let i = z as usize;
    if i >= LUT - 1 {
        return t[LUT - 1];
    }
    let f = z - i as f32;
    if f == 0.0 {
        t[i]
    } else {
        t[i] + (t[i + 1] - t[i]) * f
    }
}
