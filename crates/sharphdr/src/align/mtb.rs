//! Median-threshold and exclusion bitmaps (Ward 2003), pyramids, XOR cost.
//!
//! A [`Mtb`] holds two packed bitmaps of one grey plane: the threshold bitmap (1 where the value
//! is above the plane's median) and the validity bitmap (1 where the pixel takes part: inside the
//! frame, farther than [`EXCLUSION_CODES`] from the median, and not clipped). Rows are packed
//! into `u64` words, bit `j` of word `i` being pixel `x = 64 i + j`; the bits past the row's end
//! are 0 in both bitmaps.

use crate::image::Plane;

/// Pixels within this many codes of the median are excluded (Ward's exclusion bitmap; his
/// default is 4).
pub const EXCLUSION_CODES: f32 = 4.0;
/// Values at or below this code count as clipped (black) and are excluded from the bitmaps
/// (level values are box averages: only pixels black throughout).
pub const CLIP_LOW: f32 = 1.0;
/// Values at or above this code count as clipped (white) and are excluded from the bitmaps.
pub const CLIP_HIGH: f32 = 254.0;

/// Halves a plane by 2x2 box averaging (odd last row/column dropped). Level pixel `i` covers
/// pixels `2i` and `2i + 1`. NaN (outside) propagates.
pub fn downsample(p: &Plane<f32>) -> Plane<f32> {
    let (w, h) = (p.width() / 2, p.height() / 2);
    Plane::from_fn(w, h, |x, y| {
        0.25 * (p.get(2 * x, 2 * y)
            + p.get(2 * x + 1, 2 * y)
            + p.get(2 * x, 2 * y + 1)
            + p.get(2 * x + 1, 2 * y + 1))
    })
}

/// Rotates a plane about its centre by nearest-neighbour sampling, NaN outside: the
/// rotation of [`super::rigid::matrix`] with no shift. (The nearest sample is found as
/// `floor(s + 0.5)` by truncation of non-negative values, which avoids a libm call per pixel;
/// it differs from rounding half away from zero only where `s + 0.5` rounds up in floating
/// point, i.e. `s` within one ulp below a half-integer.)
pub fn rotate_nearest(p: &Plane<f32>, theta_deg: f64) -> Plane<f32> {
    use rayon::prelude::*;
    let (w, h) = (p.width(), p.height());
    assert!(
        w < i32::MAX as usize && h < i32::MAX as usize,
        "plane too large to rotate"
    );
    if theta_deg == 0.0 {
        // the matrix is then the identity exactly (sin 0 = 0, cos 0 = 1, no offset), and
        // every pixel samples itself: a copy
        return p.clone();
    }
    let m = super::rigid::matrix(
        &super::Transform {
            dx: 0.0,
            dy: 0.0,
            theta_deg,
        },
        w,
        h,
    );
    let mut out = Plane::<f32>::new(w, h);
    out.data_mut()
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let yf = y as f64;
            let (bx, by) = (m[1] * yf + m[2] + 0.5, m[4] * yf + m[5] + 0.5);
            for (x, v) in row.iter_mut().enumerate() {
                let xf = x as f64;
                let (fx, fy) = (m[0] * xf + bx, m[3] * xf + by);
                *v = if fx >= 0.0 && fy >= 0.0 {
                    // through i32 (a cheaper conversion): the same index below 2^31, and a
                    // saturated one (at least w or h, so outside as before) above it
                    let (ix, iy) = (fx as i32 as usize, fy as i32 as usize);
                    if ix < w && iy < h {
                        p.data()[iy * w + ix]
                    } else {
                        f32::NAN
                    }
                } else {
                    f32::NAN
                };
            }
        });
    out
}

/// Median of the finite values of `p` (see [`percentile`]).
pub fn median(p: &Plane<f32>) -> f32 {
    percentile(p, 0.5)
}

/// The `q`-quantile (`q` in `[0, 1]`) of the finite values of `p`, clipped ones included, on a
/// 1024-bin histogram of `[0, 256)`; 127.5 when there is no finite value.
pub fn percentile(p: &Plane<f32>, q: f64) -> f32 {
    // four interleaved histograms (no store-to-load chain on a repeated bin), non-finite
    // values counted in a bin of their own (1024), no branches; the counts are exact, so
    // their sums are the single histogram's
    let mut sub = [[0u32; 1025]; 4];
    let bin = |v: f32| -> usize {
        if v.is_finite() {
            // as `((v.max(0.0) * 4.0) as usize).min(1023)` (equal for every finite v)
            (v.max(0.0) * 4.0).min(1023.0) as u32 as usize
        } else {
            1024
        }
    };
    let data = p.data();
    let mut quads = data.chunks_exact(4);
    for q in &mut quads {
        for (h, &v) in sub.iter_mut().zip(q) {
            h[bin(v)] += 1;
        }
    }
    for &v in quads.remainder() {
        sub[0][bin(v)] += 1;
    }
    let mut hist = [0u64; 1024];
    for (b, hv) in hist.iter_mut().enumerate() {
        *hv = sub.iter().map(|h| h[b] as u64).sum();
    }
    let n: u64 = hist.iter().sum();
    if n == 0 {
        return 127.5;
    }
    let target = ((q.clamp(0.0, 1.0) * n as f64).ceil() as u64).max(1);
    let mut acc = 0u64;
    for (i, &c) in hist.iter().enumerate() {
        acc += c;
        if acc >= target {
            return (i as f32 + 0.5) / 4.0;
        }
    }
    127.5
}

/// The rank at which to threshold both frames of a pair, from each frame's fractions of pixels
/// at most code 2 and at least 253: Ward's median, moved to the middle of the ranks that are
/// unclipped in both frames when one of them is clipped at more than its lower or upper half
/// (a short exposure that is mostly black has a median of 0, and its median bitmap is noise).
/// The same rank in both frames picks the same scene radiance.
pub fn pair_quantile_of(reference: (f64, f64), moving: (f64, f64)) -> f64 {
    let lo = reference.0.max(moving.0);
    let hi = 1.0 - reference.1.max(moving.1);
    if hi <= lo {
        return 0.5;
    }
    // keep the median where it is inside the common unclipped range with some room
    let room = 0.1 * (hi - lo);
    if 0.5 > lo + room && 0.5 < hi - room {
        0.5
    } else {
        0.5 * (lo + hi)
    }
}

/// Threshold and validity bitmaps of one plane, packed in `u64` words per row.
#[derive(Clone, Debug)]
pub struct Mtb {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Words per row.
    pub wpr: usize,
    /// 1 where the value is above the median.
    pub thr: Vec<u64>,
    /// 1 where the pixel takes part in the cost.
    pub valid: Vec<u64>,
}

impl Mtb {
    /// Median bitmaps of `p`; NaN values mark pixels outside the frame (never valid).
    pub fn new(p: &Plane<f32>) -> Mtb {
        Mtb::with_quantile(p, 0.5)
    }

    /// Bitmaps of `p` thresholded at its `q`-quantile (see [`pair_quantile_of`]).
    pub fn with_quantile(p: &Plane<f32>, q: f64) -> Mtb {
        let (w, h) = (p.width(), p.height());
        let wpr = w.div_ceil(64).max(1);
        let med = percentile(p, q);
        let mut thr = vec![0u64; wpr * h];
        let mut valid = vec![0u64; wpr * h];
        for y in 0..h {
            let row = p.row(y);
            let (tr, vr) = (
                &mut thr[y * wpr..(y + 1) * wpr],
                &mut valid[y * wpr..(y + 1) * wpr],
            );
            // one word of 64 pixels at a time, branch-free
            for ((chunk, t), v) in row.chunks(64).zip(tr.iter_mut()).zip(vr.iter_mut()) {
                let (mut tw, mut vw) = (0u64, 0u64);
                for (b, &x) in chunk.iter().enumerate() {
                    tw |= ((x > med) as u64) << b;
                    let ok = x.is_finite()
                        & ((x - med).abs() > EXCLUSION_CODES)
                        & (x > CLIP_LOW)
                        & (x < CLIP_HIGH);
                    vw |= (ok as u64) << b;
                }
                *t = tw;
                *v = vw;
            }
        }
        Mtb {
            width: w,
            height: h,
            wpr,
            thr,
            valid,
        }
    }

    /// Word `i` of row `y` of `bits` shifted so that bit `j` holds pixel `64 i + j + sx`
    /// (0 outside the row).
    #[inline]
    fn shifted_word(&self, bits: &[u64], y: usize, i: usize, sx: i64) -> u64 {
        let q = sx.div_euclid(64);
        let r = sx.rem_euclid(64) as u32;
        let row = &bits[y * self.wpr..(y + 1) * self.wpr];
        let get = |k: i64| -> u64 {
            if k >= 0 && (k as usize) < self.wpr {
                row[k as usize]
            } else {
                0
            }
        };
        let k = i as i64 + q;
        if r == 0 {
            get(k)
        } else {
            (get(k) >> r) | (get(k + 1) << (64 - r))
        }
    }
}

/// XOR cost of `reference` against `moving` displaced by `(sx, sy)`: pixel p of the reference
/// is compared with pixel `p + (sx, sy)` of `moving`. Returns (differing pixels, compared
/// pixels); only pixels valid in both count, pixels falling outside `moving` do not.
pub fn xor_cost(reference: &Mtb, moving: &Mtb, sx: i64, sy: i64) -> (u64, u64) {
    let (mut diff, mut count) = (0u64, 0u64);
    let h = reference.height.min(moving.height) as i64;
    for y in 0..h {
        let ym = y + sy;
        if ym < 0 || ym >= moving.height as i64 {
            continue;
        }
        let (y, ym) = (y as usize, ym as usize);
        for i in 0..reference.wpr {
            let rv = reference.valid[y * reference.wpr + i];
            if rv == 0 {
                continue;
            }
            let mv = moving.shifted_word(&moving.valid, ym, i, sx);
            let both = rv & mv;
            if both == 0 {
                continue;
            }
            let rt = reference.thr[y * reference.wpr + i];
            let mt = moving.shifted_word(&moving.thr, ym, i, sx);
            diff += ((rt ^ mt) & both).count_ones() as u64;
            count += both.count_ones() as u64;
        }
    }
    (diff, count)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(reference: &Plane<f32>, moving: &Plane<f32>, sx: i64, sy: i64) -> (u64, u64) {
        let (a, b) = (Mtb::new(reference), Mtb::new(moving));
        let bit =
            |m: &Mtb, bits: &[u64], x: usize, y: usize| (bits[y * m.wpr + x / 64] >> (x % 64)) & 1;
        let (mut d, mut c) = (0, 0);
        for y in 0..reference.height() {
            for x in 0..reference.width() {
                let (xm, ym) = (x as i64 + sx, y as i64 + sy);
                if xm < 0 || ym < 0 || xm >= moving.width() as i64 || ym >= moving.height() as i64 {
                    continue;
                }
                let (xm, ym) = (xm as usize, ym as usize);
                if bit(&a, &a.valid, x, y) == 1 && bit(&b, &b.valid, xm, ym) == 1 {
                    c += 1;
                    d += bit(&a, &a.thr, x, y) ^ bit(&b, &b.thr, xm, ym);
                }
            }
        }
        (d, c)
    }

    #[test]
    fn packed_cost_matches_naive() {
        // a pseudo-random plane, 150 px wide so rows span three words with a partial last word
        let mut s = 12345u32;
        let mut rnd = || {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            (s >> 8) as f32 / (1u32 << 24) as f32 * 255.0
        };
        let a = Plane::from_fn(150, 40, |_, _| rnd());
        let b = Plane::from_fn(150, 40, |_, _| rnd());
        for &(sx, sy) in &[
            (0, 0),
            (1, 0),
            (-1, 2),
            (63, -3),
            (64, 1),
            (-65, 0),
            (70, 5),
            (-149, 0),
        ] {
            assert_eq!(
                xor_cost(&Mtb::new(&a), &Mtb::new(&b), sx, sy),
                naive(&a, &b, sx, sy),
                "{sx},{sy}"
            );
        }
    }

    #[test]
    fn median_of_ramp() {
        let p = Plane::from_fn(100, 1, |x, _| 50.0 + x as f32);
        assert!((median(&p) - 99.5).abs() <= 0.5);
    }
}
