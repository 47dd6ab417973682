//! The merge's per-code tables ([`Tables`]) and its row loops over aligned frames: the
//! weighted sum per pixel and channel, the fallback where every weight is zero, and the
//! table lookups with linear interpolation of fractional codes.

use super::{MergeOutput, Weighting, LUT};
use crate::error::{Error, Result};
use crate::image::{Image, Plane};
use crate::response::weights::{self, NoiseModel};
use crate::response::ResponseCurve;
use rayon::prelude::*;

/// The merge's output buffers (`nc` planes and the trusted-frame map), rows filled in
/// parallel (rayon) by `row(y, channel rows, trusted row)`.
pub(super) fn par_rows<F>(nc: usize, w: usize, h: usize, row: F) -> MergeOutput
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
pub(super) struct Tables {
    /// Per channel: X(z) = exp(g(z)).
    pub(super) xs: Vec<[f32; LUT]>,
    /// Per frame and channel: the weight without the high taper, including t^2 (or t),
    /// normalised so that the largest is 1 (f32 range safety).
    #[cfg_attr(not(test), allow(dead_code))] // the packed tables' reference (tests)
    pub(super) wl: Vec<Vec<[f32; LUT]>>,
    /// Per frame and channel: weight x exposure / t (the numerator in one lookup).
    #[cfg_attr(not(test), allow(dead_code))] // the packed tables' reference (tests)
    pub(super) wxl: Vec<Vec<[f32; LUT]>>,
    /// The common high-end taper.
    #[cfg_attr(not(test), allow(dead_code))] // the packed tables' reference (tests)
    pub(super) hi: [f32; LUT],
    /// Per frame: 1 / t.
    pub(super) inv_t: Vec<f32>,
    /// Per frame and channel, per code `z`: `(wl[z], wl[z+1] - wl[z], wxl[z], wxl[z+1] -
    /// wxl[z])` (differences 0 at code 255): [`lookup2`] in one load ([`lookup_packed`]).
    /// Index `i * nc + c` (frame i, channel c).
    pub(super) packed: Vec<[[f32; 4]; LUT]>,
    /// `(hi[z], hi[z+1] - hi[z])`, the same for the high taper.
    pub(super) hi_packed: [[f32; 2]; LUT],
    /// The codes below which [`lookup_hi`] is exactly 1: the number of leading
    /// `hi_packed` entries `[1, 0]` (the AVX2 kernel skips the lookup there).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(super) hi_flat: f32,
}

/// `(t[z], t[z+1] - t[z])` per code, the difference 0 at the last code.
pub(super) fn pair(t: &[f32; LUT], z: usize) -> [f32; 2] {
    let d = if z + 1 < LUT { t[z + 1] - t[z] } else { 0.0 };
    [t[z], d]
}

impl Tables {
    pub(super) fn new(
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
pub(super) fn run_rows<S, I, F>(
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
pub(super) fn merge_row(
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
pub(super) fn merge_row_rgb(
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
pub(super) fn lookup_packed(t: &[[f32; 4]; LUT], z: f32) -> (f32, f32) {
    let z = z.clamp(0.0, 255.0);
    // truncation of a value in [0, 255]
    let i = z as u8;
    let f = z - i as f32;
    let e = &t[i as usize];
    (e[0] + e[1] * f, e[2] + e[3] * f)
}

/// [`lookup`] of the high taper from its packed form (as [`lookup_packed`]).
#[inline(always)]
pub(super) fn lookup_hi(t: &[[f32; 2]; LUT], z: f32) -> f32 {
    let z = z.clamp(0.0, 255.0);
    let i = z as u8;
    let f = z - i as f32;
    let e = &t[i as usize];
    e[0] + e[1] * f
}

/// Per-thread row buffers of the merge.
pub(super) struct RowScratch {
    /// Per frame and pixel, the common high-end taper (0 where invalid).
    pub(super) s: Vec<f32>,
    pub(super) first: Vec<u8>,
    pub(super) last: Vec<u8>,
    pub(super) any_unclipped: Vec<bool>,
    pub(super) num: Vec<f32>,
    pub(super) den: Vec<f32>,
    pub(super) best_w: Vec<f32>,
    pub(super) best_i: Vec<u8>,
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
pub(super) fn fallback(first: u8, last: u8, any_unclipped: bool, n: usize) -> usize {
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
pub(super) fn lookup(t: &[f32; LUT], z: f32) -> f32 {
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

/// [`lookup`] of two tables at one code: the index and fraction computed once, the same
/// values as two calls (the reference of [`lookup_packed`]).
#[cfg(test)]
pub(super) fn lookup2(a: &[f32; LUT], b: &[f32; LUT], z: f32) -> (f32, f32) {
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

/// The running sums of one RGB output pixel over the frames, shortest first (shared by
/// [`merge_row_rgb`] and [`fused_pixel`]; the AVX2 kernel does the same in lanes).
pub(super) struct RgbAcc {
    pub(super) num: [f32; 3],
    pub(super) den: [f32; 3],
    /// best green weight so far and its frame (`u8::MAX`: none)
    pub(super) bw: f32,
    pub(super) bi: u8,
    /// first and last frame measuring the pixel (`u8::MAX`: none)
    pub(super) first: u8,
    pub(super) last: u8,
    pub(super) any_unclipped: bool,
}

impl RgbAcc {
    #[inline(always)]
    pub(super) fn new() -> Self {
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
    pub(super) fn add(&mut self, i: usize, z: [f32; 3], tab: &[[[f32; 4]; LUT]], t: &Tables) {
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
    pub(super) fn finish(
        &self,
        n: usize,
        t: &Tables,
        code: impl Fn(usize, usize) -> f32,
    ) -> ([f32; 3], u8) {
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
