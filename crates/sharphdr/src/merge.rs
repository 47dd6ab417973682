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
        rows.into_par_iter().for_each(|(y, mut orow, trow)| {
            let fr: Vec<Vec<&[f32]>> = frames
                .iter()
                .map(|f| f.channels.iter().map(|p| p.row(y)).collect())
                .collect();
            let vr: Vec<&[u8]> = valid.iter().map(|v| v.row(y)).collect();
            let mut num = [0.0f64; 3];
            let mut den = [0.0f64; 3];
            for x in 0..w {
                num[..nc].fill(0.0);
                den[..nc].fill(0.0);
                let mut best = (0.0f32, u8::MAX);
                let (mut first, mut last) = (usize::MAX, 0usize);
                let mut all_high = true;
                for i in 0..n {
                    if vr[i][x] == 0 {
                        continue;
                    }
                    if first == usize::MAX {
                        first = i;
                    }
                    last = i;
                    let zmax = fr[i].iter().fold(0.0f32, |m, p| m.max(p[x]));
                    let s = lookup(&hi, zmax);
                    if s > 0.0 {
                        all_high = false;
                    } else {
                        continue;
                    }
                    for c in 0..nc {
                        let z = fr[i][c][x];
                        let wt = lookup(&wl[i][c], z) * s;
                        if wt > 0.0 {
                            num[c] += (wt * lookup(&xs[c], z) * inv_t[i]) as f64;
                            den[c] += wt as f64;
                        }
                        if c == gc && wt > best.0 {
                            best = (wt, i as u8);
                        }
                    }
                }
                if first == usize::MAX {
                    // valid in no frame: nothing observed; use the middle frame as is
                    first = n / 2;
                    last = n / 2;
                }
                let fallback = if all_high { first } else { last };
                for c in 0..nc {
                    orow[c][x] = if den[c] > 0.0 {
                        (num[c] / den[c]) as f32
                    } else {
                        lookup(&xs[c], fr[fallback][c][x]) * inv_t[fallback]
                    };
                }
                trow[x] = if best.1 == u8::MAX {
                    fallback as u8
                } else {
                    best.1
                };
            }
        });
    }
    let radiance = Image::from_planes(out.into_iter().map(|d| Plane::from_vec(w, h, d)).collect());
    Ok(MergeOutput {
        radiance,
        trusted: Plane::from_vec(w, h, trusted),
    })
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
