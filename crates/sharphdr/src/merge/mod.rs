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
use crate::align::{rigid, Transform};
use crate::error::{Error, Result};
use crate::image::{CodeData, Codes, Image, Plane};
use crate::response::weights::{self, NoiseModel};
use crate::response::ResponseCurve;
use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
mod avx2;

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
    let tables = Tables::new(curve, exposures, weighting, nc)?;
    let (w, h) = (frames[0].width(), frames[0].height());
    run_rows(
        n,
        nc,
        w,
        h,
        || (),
        |_, y, merge_row| {
            let zrows: Vec<&[f32]> = frames
                .iter()
                .flat_map(|f| f.channels.iter().map(move |p| p.row(y)))
                .collect();
            let vrows: Vec<&[u8]> = valid.iter().map(|v| v.row(y)).collect();
            merge_row(&zrows, &vrows);
        },
        &tables,
    )
}

/// Warps and merges in one pass, strip by strip (one output row per task): the frames stay
/// compact ([`Codes`], unwarped) and each output row reads the warped samples it needs
/// through [`crate::align::rigid`]'s bilinear kernel, so no warped frame and no validity mask
/// is ever held in full. `transforms[i]` is frame i's motion against the reference (the
/// identity for the reference). The result is bit for bit that of
/// `merge(&warped, &masks, ...)` on the frames warped by [`crate::align::rigid::warp_codes`].
/// Memory: the output ([`MergeOutput`]) plus, per worker thread, one row of every frame.
pub fn merge_warped(
    codes: &[Codes],
    transforms: &[Transform],
    exposures: &[f64],
    curve: &ResponseCurve,
) -> Result<MergeOutput> {
    merge_warped_with(codes, transforms, exposures, curve, Weighting::default())
}

/// [`merge_warped`] with a chosen [`Weighting`].
pub fn merge_warped_with(
    codes: &[Codes],
    transforms: &[Transform],
    exposures: &[f64],
    curve: &ResponseCurve,
    weighting: Weighting,
) -> Result<MergeOutput> {
    check_compact_inputs(codes, transforms, exposures)?;
    let n = codes.len();
    let (w, h, nc) = (codes[0].width(), codes[0].height(), codes[0].n_channels());
    let tables = Tables::new(curve, exposures, weighting, nc)?;
    let mats: Vec<Option<[f64; 6]>> = transforms
        .iter()
        .map(|t| (!rigid::is_identity(t)).then(|| rigid::matrix(t, w, h)))
        .collect();
    let u8s: Vec<&[u8]> = codes
        .iter()
        .filter_map(|c| match c.data() {
            CodeData::U8(v) => Some(&v[..]),
            CodeData::U16(_) => None,
        })
        .collect();
    if nc == 3 && u8s.len() == n && n <= FUSED_MAX_FRAMES && w >= 2 && h >= 2 {
        return Ok(merge_fused_rgb8(w, h, &u8s, &mats, &tables));
    }
    run_rows(
        n,
        nc,
        w,
        h,
        // per thread: the warped rows (frame-major, then channel) and masks of one output row
        || (vec![0.0f32; n * nc * w], vec![0u8; n * w]),
        |(zbuf, vbuf), y, merge_row| {
            for (i, f) in codes.iter().enumerate() {
                let zs = &mut zbuf[i * nc * w..(i + 1) * nc * w];
                let vs = &mut vbuf[i * w..(i + 1) * w];
                match &mats[i] {
                    None => {
                        for (c, z) in zs.chunks_mut(w).enumerate() {
                            f.row_into(c, y, z);
                        }
                        vs.fill(1);
                    }
                    Some(m) => {
                        let mut outs: Vec<&mut [f32]> = zs.chunks_mut(w).collect();
                        match f.data() {
                            CodeData::U8(v) if nc == 3 => {
                                let mut it = outs.into_iter();
                                let o = std::array::from_fn(|_| it.next().expect("3 rows"));
                                rigid::warp_row_u8::<3>(w, h, m, y, v, o, vs)
                            }
                            CodeData::U8(v) if nc == 1 => {
                                let mut it = outs.into_iter();
                                let o = std::array::from_fn(|_| it.next().expect("1 row"));
                                rigid::warp_row_u8::<1>(w, h, m, y, v, o, vs)
                            }
                            CodeData::U8(v) => rigid::warp_row(
                                w,
                                h,
                                m,
                                y,
                                1,
                                &|c, k| v[k * nc + c] as f32,
                                &mut outs,
                                vs,
                            ),
                            CodeData::U16(v) => rigid::warp_row(
                                w,
                                h,
                                m,
                                y,
                                1,
                                &|c, k| v[k * nc + c] as f32 / 257.0,
                                &mut outs,
                                vs,
                            ),
                        }
                    }
                }
            }
            let zrows: Vec<&[f32]> = zbuf.chunks(w).collect();
            let vrows: Vec<&[u8]> = vbuf.chunks(w).collect();
            merge_row(&zrows, &vrows);
        },
        &tables,
    )
}

/// The most frames [`merge_fused_rgb8`] takes (its per-pixel state lives in fixed arrays).
const FUSED_MAX_FRAMES: usize = 16;

/// One frame of [`merge_fused_rgb8`] at one output row: its interleaved 8-bit RGB codes and,
/// unless it is the identity, the row's warp ([`rigid::RowWarp`]); the output pixels
/// `lo..hi` are the ones inside the frame (every pixel for the identity).
struct FusedFrame<'a> {
    v: &'a [u8],
    warp: Option<rigid::RowWarp>,
    lo: usize,
    hi: usize,
}

/// [`merge_warped`] of 8-bit RGB frames (2 x 2 or larger, at most [`FUSED_MAX_FRAMES`]):
/// each output pixel samples every frame itself ([`rigid::RowWarp::sample_rgb8`], the
/// kernel of [`rigid::warp_row_u8`]) and merges the samples at once, in registers, with no
/// row buffer in between. The validity of a frame along a row is the span
/// [`rigid::inside_span`] finds (the same set as the per-pixel test). The same values, sums
/// and order as [`merge_row_rgb`] on the warped rows, so the same bits.
fn merge_fused_rgb8(
    w: usize,
    h: usize,
    codes: &[&[u8]],
    mats: &[Option<[f64; 6]>],
    t: &Tables,
) -> MergeOutput {
    let n = codes.len();
    let tabs = &t.packed[..n * 3];
    par_rows(3, w, h, |y, orow, trow| {
        let frames: Vec<FusedFrame> = codes
            .iter()
            .zip(mats)
            .map(|(v, m)| match m {
                None => FusedFrame {
                    v: &v[y * w * 3..(y + 1) * w * 3],
                    warp: None,
                    lo: 0,
                    hi: w,
                },
                Some(m) => {
                    let (lo, hi) = rigid::inside_span(w, h, m, y);
                    FusedFrame {
                        v,
                        warp: Some(rigid::RowWarp::new(w, h, m, y)),
                        lo,
                        hi,
                    }
                }
            })
            .collect();
        fused_row_rgb8(w, &frames, tabs, t, orow, trow);
    })
}

/// One output row of [`merge_fused_rgb8`]: the AVX2 kernel where the processor has it
/// ([`avx2::row`], the same bits), else [`fused_pixel`] per pixel.
#[inline(never)]
fn fused_row_rgb8(
    w: usize,
    frames: &[FusedFrame],
    tabs: &[[[f32; 4]; LUT]],
    t: &Tables,
    orow: &mut [&mut [f32]],
    trow: &mut [u8],
) {
    let [o0, o1, o2] = orow else {
        unreachable!("three output channels")
    };
    let (o0, o1, o2, trow) = (&mut o0[..w], &mut o1[..w], &mut o2[..w], &mut trow[..w]);
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if avx2::available() {
        done = avx2::row_checked(w, frames, tabs, t, [o0, o1, o2], trow);
    }
    for x in done..w {
        let (o, k) = fused_pixel(x, frames, tabs, t);
        (o0[x], o1[x], o2[x], trow[x]) = (o[0], o[1], o[2], k);
    }
}

/// One output pixel of [`merge_fused_rgb8`]: every frame sampled and merged in registers,
/// the same sums in the same order as [`merge_row_rgb`]. Returns the RGB radiance and the
/// trusted frame.
#[inline(always)]
fn fused_pixel(
    x: usize,
    frames: &[FusedFrame],
    tabs: &[[[f32; 4]; LUT]],
    t: &Tables,
) -> ([f32; 3], u8) {
    let n = frames.len();
    let mut zs = [[0.0f32; 3]; FUSED_MAX_FRAMES];
    let mut acc = RgbAcc::new();
    for (i, (f, zi)) in frames.iter().zip(zs.iter_mut()).enumerate() {
        if x < f.lo || x >= f.hi {
            // outside: the warp's value 0 (read only by the no-frame fallback)
            continue;
        }
        let z = match &f.warp {
            Some(rw) => rw.sample_rgb8(f.v, x),
            None => {
                let p = &f.v[3 * x..3 * x + 3];
                [p[0] as f32, p[1] as f32, p[2] as f32]
            }
        };
        *zi = z;
        acc.add(i, z, &tabs[3 * i..3 * i + 3], t);
    }
    acc.finish(n, t, |k, c| zs[k][c])
}

/// The running sums of one RGB output pixel over the frames, shortest first (shared by
/// [`merge_row_rgb`] and [`fused_pixel`]; the AVX2 kernel does the same in lanes).
struct RgbAcc {
    num: [f32; 3],
    den: [f32; 3],
    /// best green weight so far and its frame (`u8::MAX`: none)
    bw: f32,
    bi: u8,
    /// first and last frame measuring the pixel (`u8::MAX`: none)
    first: u8,
    last: u8,
    any_unclipped: bool,
}

impl RgbAcc {
    #[inline(always)]
    fn new() -> Self {
        RgbAcc {
            num: [0.0; 3],
            den: [0.0; 3],
            bw: 0.0,
            bi: u8::MAX,
            first: u8::MAX,
            last: 0,
            any_unclipped: false,
        }
    }

    /// Frame `i` measures the pixel with codes `z`; `tab` is its three packed tables.
    #[inline(always)]
    fn add(&mut self, i: usize, z: [f32; 3], tab: &[[[f32; 4]; LUT]], t: &Tables) {
        if self.first == u8::MAX {
            self.first = i as u8;
        }
        self.last = i as u8;
        let s = lookup_hi(&t.hi_packed, 0.0f32.max(z[0]).max(z[1]).max(z[2]));
        if s > 0.0 {
            self.any_unclipped = true;
        }
        if s == 0.0 {
            return;
        }
        for (c, tc) in tab.iter().enumerate().take(3) {
            let (lw, lx) = lookup_packed(tc, z[c]);
            let wt = lw * s;
            self.num[c] += lx * s;
            self.den[c] += wt;
            if c == 1 && wt > self.bw {
                self.bw = wt;
                self.bi = i as u8;
            }
        }
    }

    /// The radiance and the trusted frame; where no frame weighs in, the fallback frame's
    /// code `code(k, c)` through its curve.
    #[inline(always)]
    fn finish(&self, n: usize, t: &Tables, code: impl Fn(usize, usize) -> f32) -> ([f32; 3], u8) {
        let k = fallback(self.first, self.last, self.any_unclipped, n);
        let o = std::array::from_fn(|c| {
            if self.den[c] > 0.0 {
                self.num[c] / self.den[c]
            } else {
                lookup(&t.xs[c], code(k, c)) * t.inv_t[k]
            }
        });
        (o, if self.bi == u8::MAX { k as u8 } else { self.bi })
    }
}

/// The merge's output buffers (`nc` planes and the trusted-frame map), rows filled in
/// parallel (rayon) by `row(y, channel rows, trusted row)`.
fn par_rows<F>(nc: usize, w: usize, h: usize, row: F) -> MergeOutput
where
    F: Fn(usize, &mut [&mut [f32]], &mut [u8]) + Sync + Send,
{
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
        rows.into_par_iter()
            .for_each(|(y, mut orow, trow)| row(y, &mut orow, trow));
    }
    let radiance = Image::from_planes(out.into_iter().map(|d| Plane::from_vec(w, h, d)).collect());
    MergeOutput {
        radiance,
        trusted: Plane::from_vec(w, h, trusted),
    }
}

/// The per-code tables of the merge, per frame and channel.
struct Tables {
    /// Per channel: X(z) = exp(g(z)).
    xs: Vec<[f32; LUT]>,
    /// Per frame and channel: the weight without the high taper, including t^2 (or t),
    /// normalised so that the largest is 1 (f32 range safety).
    #[cfg_attr(not(test), allow(dead_code))] // the packed tables' reference (tests)
    wl: Vec<Vec<[f32; LUT]>>,
    /// Per frame and channel: weight x exposure / t (the numerator in one lookup).
    #[cfg_attr(not(test), allow(dead_code))] // the packed tables' reference (tests)
    wxl: Vec<Vec<[f32; LUT]>>,
    /// The common high-end taper.
    #[cfg_attr(not(test), allow(dead_code))] // the packed tables' reference (tests)
    hi: [f32; LUT],
    /// Per frame: 1 / t.
    inv_t: Vec<f32>,
    /// Per frame and channel, per code `z`: `(wl[z], wl[z+1] - wl[z], wxl[z], wxl[z+1] -
    /// wxl[z])` (differences 0 at code 255): [`lookup2`] in one load ([`lookup_packed`]).
    /// Index `i * nc + c` (frame i, channel c).
    packed: Vec<[[f32; 4]; LUT]>,
    /// `(hi[z], hi[z+1] - hi[z])`, the same for the high taper.
    hi_packed: [[f32; 2]; LUT],
    /// The codes below which [`lookup_hi`] is exactly 1: the number of leading
    /// `hi_packed` entries `[1, 0]` (the AVX2 kernel skips the lookup there).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    hi_flat: f32,
}

/// `(t[z], t[z+1] - t[z])` per code, the difference 0 at the last code.
fn pair(t: &[f32; LUT], z: usize) -> [f32; 2] {
    let d = if z + 1 < LUT { t[z + 1] - t[z] } else { 0.0 };
    [t[z], d]
}

impl Tables {
    fn new(
        curve: &ResponseCurve,
        exposures: &[f64],
        weighting: Weighting,
        nc: usize,
    ) -> Result<Tables> {
        let n = exposures.len();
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
        let packed = (0..n * nc)
            .map(|k| {
                let (i, c) = (k / nc, k % nc);
                let mut t = [[0.0f32; 4]; LUT];
                for (z, e) in t.iter_mut().enumerate() {
                    let (a, b) = (pair(&wl[i][c], z), pair(&wxl[i][c], z));
                    *e = [a[0], a[1], b[0], b[1]];
                }
                t
            })
            .collect();
        let mut hi_packed = [[0.0f32; 2]; LUT];
        for (z, e) in hi_packed.iter_mut().enumerate() {
            *e = pair(&hi, z);
        }
        let hi_flat = hi_packed.iter().take_while(|e| **e == [1.0, 0.0]).count() as f32;

        Ok(Tables {
            xs,
            wl,
            wxl,
            hi,
            inv_t,
            packed,
            hi_packed,
            hi_flat,
        })
    }
}

/// The merge's row loop: rows in parallel (rayon), each output row computed from the input
/// rows that `fill(state, y, consume)` hands to `consume(zrows, vrows)` (`zrows[i * nc + c]`:
/// frame i, channel c; `vrows[i]`: frame i's validity), with `state` made once per worker by
/// `init`. Every pixel
/// is computed independently: the output does not depend on the thread count.
#[allow(clippy::too_many_arguments)]
fn run_rows<S, I, F>(
    n: usize,
    nc: usize,
    w: usize,
    h: usize,
    init: I,
    fill: F,
    t: &Tables,
) -> Result<MergeOutput>
where
    I: Fn() -> S + Sync + Send,
    F: Fn(&mut S, usize, &mut dyn FnMut(&[&[f32]], &[&[u8]])) + Sync + Send,
{
    let gc = if nc == 3 { 1 } else { 0 };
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
            || (RowScratch::new(n, w), init()),
            |(sc, st), (y, mut orow, trow)| {
                fill(st, y, &mut |zrows, vrows| {
                    merge_row(n, nc, gc, w, zrows, vrows, t, sc, &mut orow, trow)
                });
            },
        );
    }
    let radiance = Image::from_planes(out.into_iter().map(|d| Plane::from_vec(w, h, d)).collect());
    Ok(MergeOutput {
        radiance,
        trusted: Plane::from_vec(w, h, trusted),
    })
}

/// One output row of the merge from its input rows (see [`run_rows`]).
#[allow(clippy::too_many_arguments)]
#[inline]
fn merge_row(
    n: usize,
    nc: usize,
    gc: usize,
    w: usize,
    zrows: &[&[f32]],
    vrows: &[&[u8]],
    t: &Tables,
    sc: &mut RowScratch,
    orow: &mut [&mut [f32]],
    trow: &mut [u8],
) {
    if nc == 3 {
        merge_row_rgb(n, w, zrows, vrows, t, orow, trow);
        return;
    }
    // per frame: the common high-end taper (0 where invalid)
    sc.first.fill(u8::MAX);
    sc.last.fill(0);
    sc.any_unclipped.fill(false);
    for i in 0..n {
        let vr = &vrows[i][..w];
        let srow = &mut sc.s[i * w..(i + 1) * w];
        let rows = &zrows[i * nc..(i + 1) * nc];
        // the largest code over the channels (0 where invalid: never read)
        if nc == 3 {
            let (r0, r1, r2) = (&rows[0][..w], &rows[1][..w], &rows[2][..w]);
            for ((((s, &a), &b), &c), &v) in srow.iter_mut().zip(r0).zip(r1).zip(r2).zip(vr) {
                let m = 0.0f32.max(a).max(b).max(c);
                *s = if v == 0 {
                    0.0
                } else {
                    lookup_hi(&t.hi_packed, m)
                };
            }
        } else {
            for ((s, &a), &v) in srow.iter_mut().zip(&rows[0][..w]).zip(vr) {
                let m = 0.0f32.max(a);
                *s = if v == 0 {
                    0.0
                } else {
                    lookup_hi(&t.hi_packed, m)
                };
            }
        }
        for ((((s, &v), f), l), u) in srow
            .iter()
            .zip(vr)
            .zip(sc.first.iter_mut())
            .zip(sc.last.iter_mut())
            .zip(sc.any_unclipped.iter_mut())
        {
            if v != 0 {
                if *f == u8::MAX {
                    *f = i as u8;
                }
                *l = i as u8;
                *u |= *s > 0.0;
            }
        }
    }
    sc.best_w.fill(0.0);
    sc.best_i.fill(u8::MAX);
    for c in 0..nc {
        sc.num.fill(0.0);
        sc.den.fill(0.0);
        for i in 0..n {
            let zr = &zrows[i * nc + c][..w];
            let srow = &sc.s[i * w..(i + 1) * w];
            let tab = &t.packed[i * nc + c];
            let (num, den) = (&mut sc.num[..w], &mut sc.den[..w]);
            if c == gc {
                let (bw, bi) = (&mut sc.best_w[..w], &mut sc.best_i[..w]);
                for (((((&s, &z), num), den), bw), bi) in srow
                    .iter()
                    .zip(zr)
                    .zip(num.iter_mut())
                    .zip(den.iter_mut())
                    .zip(bw.iter_mut())
                    .zip(bi.iter_mut())
                {
                    if s == 0.0 {
                        continue;
                    }
                    let (lw, lx) = lookup_packed(tab, z);
                    let wt = lw * s;
                    *num += lx * s;
                    *den += wt;
                    if wt > *bw {
                        *bw = wt;
                        *bi = i as u8;
                    }
                }
            } else {
                for (((&s, &z), num), den) in
                    srow.iter().zip(zr).zip(num.iter_mut()).zip(den.iter_mut())
                {
                    if s == 0.0 {
                        continue;
                    }
                    let (lw, lx) = lookup_packed(tab, z);
                    *num += lx * s;
                    *den += lw * s;
                }
            }
        }
        let o = &mut orow[c][..w];
        for (x, ((o, &nu), &de)) in o.iter_mut().zip(&sc.num[..w]).zip(&sc.den[..w]).enumerate() {
            *o = if de > 0.0 {
                nu / de
            } else {
                let k = fallback(sc.first[x], sc.last[x], sc.any_unclipped[x], n);
                lookup(&t.xs[c], zrows[k * nc + c][x]) * t.inv_t[k]
            };
        }
    }
    for (x, tv) in trow.iter_mut().enumerate() {
        *tv = if sc.best_i[x] == u8::MAX {
            fallback(sc.first[x], sc.last[x], sc.any_unclipped[x], n) as u8
        } else {
            sc.best_i[x]
        };
    }
}

/// [`merge_row`] of RGB frames, one pixel at a time with every frame and channel in
/// registers: the same sums in the same order (per channel over the frames, shortest first),
/// so the same values, bit for bit.
#[allow(clippy::too_many_arguments)]
fn merge_row_rgb(
    n: usize,
    w: usize,
    zrows: &[&[f32]],
    vrows: &[&[u8]],
    t: &Tables,
    orow: &mut [&mut [f32]],
    trow: &mut [u8],
) {
    let zrows: Vec<&[f32]> = zrows.iter().map(|r| &r[..w]).collect();
    let vrows: Vec<&[u8]> = vrows.iter().map(|r| &r[..w]).collect();
    let tabs = &t.packed[..n * 3];
    let [o0, o1, o2] = orow else {
        unreachable!("three output channels")
    };
    let (o0, o1, o2, trow) = (&mut o0[..w], &mut o1[..w], &mut o2[..w], &mut trow[..w]);
    for x in 0..w {
        let mut acc = RgbAcc::new();
        for i in 0..n {
            if vrows[i][x] == 0 {
                continue;
            }
            let z = [zrows[3 * i][x], zrows[3 * i + 1][x], zrows[3 * i + 2][x]];
            acc.add(i, z, &tabs[3 * i..3 * i + 3], t);
        }
        let (o, k) = acc.finish(n, t, |k, c| zrows[k * 3 + c][x]);
        (o0[x], o1[x], o2[x], trow[x]) = (o[0], o[1], o[2], k);
    }
}

/// [`lookup2`] of a frame's weight and numerator tables from their packed form: the same
/// values, bit for bit (the entries are non-negative and finite, so a fraction of 0 adds
/// `+0` to the entry, and the difference past code 255 is 0), without branches.
#[inline(always)]
fn lookup_packed(t: &[[f32; 4]; LUT], z: f32) -> (f32, f32) {
    let z = z.clamp(0.0, 255.0);
    // truncation of a value in [0, 255]
    let i = z as u8;
    let f = z - i as f32;
    let e = &t[i as usize];
    (e[0] + e[1] * f, e[2] + e[3] * f)
}

/// [`lookup`] of the high taper from its packed form (as [`lookup_packed`]).
#[inline(always)]
fn lookup_hi(t: &[[f32; 2]; LUT], z: f32) -> f32 {
    let z = z.clamp(0.0, 255.0);
    let i = z as u8;
    let f = z - i as f32;
    let e = &t[i as usize];
    e[0] + e[1] * f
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

/// Checks the shapes shared by [`merge_warped`] and the response recovery on compact frames:
/// at least one frame, one transform and one exposure per frame, one size and channel count,
/// positive finite exposures.
pub(crate) fn check_compact_inputs(
    codes: &[Codes],
    transforms: &[Transform],
    exposures: &[f64],
) -> Result<()> {
    let n = codes.len();
    if n == 0 {
        return Err(Error::Bracket("no frames given".into()));
    }
    if transforms.len() != n || exposures.len() != n {
        return Err(Error::InvalidParameter(format!(
            "{n} frames but {} transforms and {} exposures; expected one of each per frame",
            transforms.len(),
            exposures.len()
        )));
    }
    let (w, h, nc) = (codes[0].width(), codes[0].height(), codes[0].n_channels());
    for (i, f) in codes.iter().enumerate() {
        if f.width() != w || f.height() != h || f.n_channels() != nc {
            return Err(Error::Bracket(format!(
                "frame {i} is {}x{} with {} channel(s); frame 0 is {w}x{h} with {nc}",
                f.width(),
                f.height(),
                f.n_channels()
            )));
        }
    }
    check_exposures(exposures)
}

/// Refuses relative exposures that are not positive and finite (shared by the merge and the
/// response recovery).
pub(crate) fn check_exposures(exposures: &[f64]) -> Result<()> {
    if let Some((i, t)) = exposures
        .iter()
        .enumerate()
        .find(|(_, t)| !(t.is_finite() && **t > 0.0))
    {
        return Err(Error::InvalidParameter(format!(
            "exposure {i} is {t}; expected a positive finite relative exposure"
        )));
    }
    Ok(())
}

/// [`lookup`] of two tables at one code: the index and fraction computed once, the same
/// values as two calls (the reference of [`lookup_packed`]).
#[cfg(test)]
fn lookup2(a: &[f32; LUT], b: &[f32; LUT], z: f32) -> (f32, f32) {
    let z = z.clamp(0.0, 255.0);
    let i = z as usize;
    if i >= LUT - 1 {
        return (a[LUT - 1], b[LUT - 1]);
    }
    let f = z - i as f32;
    if f == 0.0 {
        (a[i], b[i])
    } else {
        (a[i] + (a[i + 1] - a[i]) * f, b[i] + (b[i + 1] - b[i]) * f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::align::rigid::{warp_codes, warp_sampled};
    use rand::{Rng, SeedableRng};

    /// Random codes over the whole range (0 and 255 included, so that clipped pixels, the
    /// fallbacks and the tapers are all exercised), odd sizes.
    fn random_codes(w: usize, h: usize, nc: usize, bits: u8, seed: u64) -> Codes {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let data = if bits == 8 {
            CodeData::U8((0..w * h * nc).map(|_| rng.gen::<u8>()).collect())
        } else {
            CodeData::U16((0..w * h * nc).map(|_| rng.gen::<u16>()).collect())
        };
        Codes::new(w, h, nc, data)
    }

    /// 8-bit codes that are mostly clipped (255) or black (0), channel by channel: with four
    /// such frames about two pixels in three have no weight in some channel, so the merge's
    /// no-weight fallback (the shortest or longest frame's value) is exercised everywhere.
    fn extreme_codes(w: usize, h: usize, nc: usize, seed: u64) -> Codes {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let data = (0..w * h * nc)
            .map(|_| match rng.gen_range(0..20) {
                0..=8 => 255u8,
                9..=17 => 0,
                _ => rng.gen(),
            })
            .collect();
        Codes::new(w, h, nc, CodeData::U8(data))
    }

    fn gamma_curve(nc: usize) -> ResponseCurve {
        let mut t = [0.0; 256];
        for (z, v) in t.iter_mut().enumerate() {
            *v = 2.2 * ((z as f64).max(0.5) / 128.0).ln();
        }
        ResponseCurve { g: vec![t; nc] }
    }

    fn bits_of(img: &Image) -> Vec<u32> {
        img.channels
            .iter()
            .flat_map(|p| p.data().iter().map(|v| v.to_bits()))
            .collect()
    }

    /// The fused warp + merge is the plain merge of the warped frames, bit for bit (the
    /// pipeline picks either path by frame size; results must not depend on it), for 8-bit
    /// RGB and 16-bit grey, with shifts, rotations and the identity; and it does not depend on
    /// the thread count.
    /// The fused 8-bit kernel at the small angles of hand-held brackets (most blocks of
    /// eight pixels on one source row pair, some straddling a row change), on a row width
    /// that leaves a partial last block, with frames below the high taper throughout and
    /// frames over the whole code range: the same bits as merging the warped frames.
    #[test]
    fn fused_merge_matches_at_small_angles() {
        let ts = [
            Transform {
                dx: 1.3,
                dy: -0.6,
                theta_deg: 0.05,
            },
            Transform {
                dx: -2.0,
                dy: 1.0,
                theta_deg: -0.3,
            },
            Transform::default(),
            Transform {
                dx: 0.5,
                dy: 2.25,
                theta_deg: 1.1,
            },
        ];
        let exposures = [0.25, 1.0, 4.0, 16.0];
        // two frames below the high taper throughout (the kernel skips its lookup there),
        // two over the whole code range
        let codes: Vec<Codes> = (0..4)
            .map(|i| {
                let c = random_codes(203, 29, 3, 8, 70 + i as u64);
                match (c.data(), i % 2) {
                    (CodeData::U8(v), 0) => Codes::new(
                        203,
                        29,
                        3,
                        CodeData::U8(v.iter().map(|&z| z % 200).collect()),
                    ),
                    _ => c,
                }
            })
            .collect();
        let curve = gamma_curve(3);
        let (frames, valid): (Vec<Image>, Vec<Plane<u8>>) =
            codes.iter().zip(&ts).map(|(c, t)| warp_codes(c, t)).unzip();
        let plain = merge(&frames, &valid, &exposures, &curve).unwrap();
        let fused = merge_warped(&codes, &ts, &exposures, &curve).unwrap();
        assert_eq!(bits_of(&plain.radiance), bits_of(&fused.radiance));
        assert_eq!(plain.trusted, fused.trusted);
    }

    #[test]
    fn merge_warped_is_merge_of_warped_frames_bit_for_bit() {
        let ts = [
            Transform {
                dx: 3.25,
                dy: -1.5,
                theta_deg: 0.8,
            },
            Transform::default(),
            Transform {
                dx: -7.0,
                dy: 2.0,
                theta_deg: 0.0,
            },
            Transform {
                dx: 0.4,
                dy: 0.7,
                theta_deg: -2.5,
            },
        ];
        let exposures = [0.25, 1.0, 4.0, 16.0];
        for (nc, bits, extreme) in [(3, 8, false), (1, 16, false), (3, 8, true)] {
            let codes: Vec<Codes> = (0..4)
                .map(|i| {
                    let seed = i as u64 + 10 * bits as u64;
                    if extreme {
                        extreme_codes(61, 47, nc, seed)
                    } else {
                        random_codes(61, 47, nc, bits, seed)
                    }
                })
                .collect();
            let curve = gamma_curve(nc);
            let (frames, valid): (Vec<Image>, Vec<Plane<u8>>) =
                codes.iter().zip(&ts).map(|(c, t)| warp_codes(c, t)).unzip();
            // some pixels come from outside the frame: the masks matter
            assert!(valid[0].data().contains(&0) && valid[3].data().contains(&0));
            let plain = merge(&frames, &valid, &exposures, &curve).unwrap();
            let fused = merge_warped(&codes, &ts, &exposures, &curve).unwrap();
            assert_eq!(
                bits_of(&plain.radiance),
                bits_of(&fused.radiance),
                "{nc} {bits}"
            );
            assert_eq!(plain.trusted, fused.trusted);
            let hat = Weighting::HatTimesExposure;
            let a = merge_with(&frames, &valid, &exposures, &curve, hat).unwrap();
            let b = merge_warped_with(&codes, &ts, &exposures, &curve, hat).unwrap();
            assert_eq!(bits_of(&a.radiance), bits_of(&b.radiance));
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let again = pool.install(|| merge_warped(&codes, &ts, &exposures, &curve).unwrap());
                assert_eq!(bits_of(&again.radiance), bits_of(&fused.radiance));
            }
        }
    }

    /// The response recovered from compact frames and their motions is the one recovered
    /// from the warped frames, bit for bit (8-bit RGB and 16-bit grey, the reference at the
    /// identity), and does not depend on the thread count.
    #[test]
    fn recover_warped_is_recover_of_warped_frames_bit_for_bit() {
        let (w, h) = (97, 71);
        let ts = [
            Transform {
                dx: 3.25,
                dy: -1.5,
                theta_deg: 0.8,
            },
            Transform {
                dx: -7.0,
                dy: 2.0,
                theta_deg: 0.0,
            },
            Transform::default(),
            Transform {
                dx: 0.4,
                dy: 0.7,
                theta_deg: -2.5,
            },
        ];
        let exposures = [0.25, 0.5, 1.0, 2.0];
        for (nc, bits) in [(3, 8), (1, 16)] {
            let codes: Vec<Codes> = exposures
                .iter()
                .map(|&t| {
                    let mut v = Vec::with_capacity(w * h * nc);
                    for y in 0..h {
                        for x in 0..w {
                            for c in 0..nc {
                                let e = (0.02 + (x as f64 / w as f64).powi(2) * 1.5)
                                    * (1.0 + 0.3 * ((y / 9) % 3) as f64)
                                    * (1.0 - 0.1 * c as f64)
                                    * t;
                                v.push((e.min(1.0).powf(1.0 / 2.2) * 65535.0).round());
                            }
                        }
                    }
                    let data = if bits == 8 {
                        CodeData::U8(v.iter().map(|&s| (s / 257.0).round() as u8).collect())
                    } else {
                        CodeData::U16(v.iter().map(|&s| s as u16).collect())
                    };
                    Codes::new(w, h, nc, data)
                })
                .collect();
            let (frames, valid): (Vec<Image>, Vec<Plane<u8>>) =
                codes.iter().zip(&ts).map(|(c, t)| warp_codes(c, t)).unzip();
            let p = crate::response::ResponseParams {
                samples: 300,
                ..Default::default()
            };
            let a = crate::response::recover(&frames, &valid, &exposures, 2, &p).unwrap();
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let b = pool.install(|| {
                    crate::response::recover_warped(&codes, &ts, &exposures, 2, &p).unwrap()
                });
                for (ga, gb) in a.g.iter().zip(&b.g) {
                    let ba: Vec<u64> = ga.iter().map(|v| v.to_bits()).collect();
                    let bb: Vec<u64> = gb.iter().map(|v| v.to_bits()).collect();
                    assert_eq!(ba, bb, "{nc} {bits} {threads}");
                }
            }
            assert!(crate::response::recover_warped(&codes, &ts[..2], &exposures, 2, &p).is_err());
            assert!(crate::response::recover_warped(&codes, &ts, &exposures, 9, &p).is_err());
        }
    }

    /// The packed lookups are the plain ones, bit for bit, over fractional and integer
    /// codes, the ends and beyond.
    #[test]
    fn packed_lookups_match() {
        let curve = gamma_curve(3);
        let t = Tables::new(&curve, &[0.25, 1.0, 4.0], Weighting::Noise, 3).unwrap();
        let mut zs = vec![-1.0f32, 0.0, 254.99998, 255.0, 255.5, 300.0];
        let mut s = 7u32;
        for k in 0..256 {
            zs.push(k as f32);
            zs.push(k as f32 + 0.5);
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            zs.push(k as f32 + (s >> 8) as f32 / (1u32 << 24) as f32);
        }
        // the AVX2 kernel's shortcut: exactly 1 below hi_flat (232: the taper's full range)
        assert_eq!(t.hi_flat, 232.0);
        for &z in &zs {
            let h = lookup(&t.hi, z).to_bits();
            assert_eq!(lookup_hi(&t.hi_packed, z).to_bits(), h, "{z}");
            if z < t.hi_flat {
                assert_eq!(h, 1.0f32.to_bits(), "{z}");
            }
            for i in 0..3 {
                for c in 0..3 {
                    let (a, b) = lookup2(&t.wl[i][c], &t.wxl[i][c], z);
                    let (pa, pb) = lookup_packed(&t.packed[i * 3 + c], z);
                    assert_eq!(
                        (a.to_bits(), b.to_bits()),
                        (pa.to_bits(), pb.to_bits()),
                        "{z}"
                    );
                }
            }
        }
    }

    /// The subsample the response is recovered from holds exactly the warped frame's values
    /// and validity at every `step`-th pixel.
    #[test]
    fn sampled_warp_is_a_subsample_of_the_warp() {
        let codes = random_codes(50, 37, 3, 8, 3);
        for t in [
            Transform::default(),
            Transform {
                dx: 5.5,
                dy: -3.0,
                theta_deg: 1.2,
            },
        ] {
            let (full, fm) = warp_codes(&codes, &t);
            let (sub, sm) = warp_sampled(&codes, &t, 3);
            assert_eq!((sub.width(), sub.height()), (17, 13));
            for y in 0..13 {
                for x in 0..17 {
                    assert_eq!(sm.get(x, y), fm.get(3 * x, 3 * y));
                    for c in 0..3 {
                        assert_eq!(
                            sub.channels[c].get(x, y).to_bits(),
                            full.channels[c].get(3 * x, 3 * y).to_bits()
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn merge_warped_refuses_inconsistent_inputs() {
        let a = random_codes(20, 20, 3, 8, 1);
        let b = random_codes(21, 20, 3, 8, 2);
        let c = gamma_curve(3);
        let t = [Transform::default(); 2];
        let m = merge_warped(&[a.clone(), b], &t, &[1.0, 2.0], &c)
            .unwrap_err()
            .to_string();
        assert!(m.contains("frame 1 is 21x20"), "{m}");
        assert!(merge_warped(&[a.clone(), a.clone()], &t[..1], &[1.0, 2.0], &c).is_err());
        assert!(merge_warped(&[a.clone(), a.clone()], &t, &[1.0, 0.0], &c).is_err());
        assert!(merge_warped(&[a.clone(), a], &t, &[1.0, 2.0], &gamma_curve(1)).is_err());
    }

    /// The response subsample: every pixel up to 4 MP (the 2000x1500 speed case keeps the
    /// full-frame path), then the smallest step that fits.
    #[test]
    fn response_step_by_size() {
        use crate::pipeline::{response_step, RESPONSE_MAX_PIXELS};
        assert_eq!(response_step(2000, 1500), 1);
        assert_eq!(response_step(3000, 2000), 2);
        assert_eq!(response_step(6000, 4000), 3);
        for (w, h) in [(2001, 2000), (6000, 4000), (12000, 9000), (7, 100_000_000)] {
            let s = response_step(w, h);
            assert!(w.div_ceil(s) * h.div_ceil(s) <= RESPONSE_MAX_PIXELS);
            assert!(s == 1 || w.div_ceil(s - 1) * h.div_ceil(s - 1) > RESPONSE_MAX_PIXELS);
        }
    }
}
