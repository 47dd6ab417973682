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
    downsample_with(p, |v| v)
}

/// [`downsample`] of the plane of values `f(v)` (rows in parallel), without making it.
pub fn downsample_with(p: &Plane<f32>, f: impl Fn(f32) -> f32 + Sync) -> Plane<f32> {
    use rayon::prelude::*;
    let (w, h) = (p.width() / 2, p.height() / 2);
    let mut out = Plane::<f32>::new(w, h);
    out.data_mut()
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let (a, b) = (p.row(2 * y), p.row(2 * y + 1));
            for (x, o) in row.iter_mut().enumerate() {
                *o = 0.25 * (f(a[2 * x]) + f(a[2 * x + 1]) + f(b[2 * x]) + f(b[2 * x + 1]));
            }
        });
    out
}

/// Rotates a plane about its centre by nearest-neighbour sampling, NaN outside: the
/// rotation of [`super::rigid::matrix`] with no shift, each pixel taking the source pixel
/// nearest its position (see [`rotate_row`] for how the positions are computed).
pub fn rotate_nearest(p: &Plane<f32>, theta_deg: f64) -> Plane<f32> {
    use rayon::prelude::*;
    let (w, h) = (p.width(), p.height());
    let span = plane_span(p);
    let rows = rotated_rows(w, h, theta_deg, &span);
    let mut out = Plane::<f32>::new(w, h);
    out.data_mut()
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| rows(y, row));
    out
}

/// A plane as the `span(y, x0, out)` closure of [`rotated_rows`]: `out[i]` is its value at
/// `(x0 + i, y)`.
pub fn plane_span(p: &Plane<f32>) -> impl Fn(usize, usize, &mut [f32]) + Sync + '_ {
    move |y: usize, x0: usize, out: &mut [f32]| out.copy_from_slice(&p.row(y)[x0..x0 + out.len()])
}

/// The rows `(y, row)` of the nearest-neighbour rotation by `theta_deg` about the centre of
/// the `w` x `h` plane whose row spans `span(y, x0, out)` writes (`out[i]` the value at
/// `(x0 + i, y)`, inside the plane): [`rotate_row`], or, at angle 0 (where the matrix is the
/// identity exactly: sin 0 = 0, cos 0 = 1, no offset, and every pixel samples itself), the
/// plane's own rows.
fn rotated_rows<'a>(
    w: usize,
    h: usize,
    theta_deg: f64,
    span: &'a (impl Fn(usize, usize, &mut [f32]) + Sync),
) -> impl Fn(usize, &mut [f32]) + Sync + 'a {
    let m = (theta_deg != 0.0).then(|| rotation(theta_deg, w, h));
    move |y: usize, row: &mut [f32]| match &m {
        Some(m) => rotate_row(m, w, h, y, row, span),
        None => span(y, 0, &mut row[..w]),
    }
}

/// The matrix of a rotation by `theta_deg` about the centre of a `w` x `h` plane.
fn rotation(theta_deg: f64, w: usize, h: usize) -> [f64; 6] {
    assert!(
        w < i32::MAX as usize && h < i32::MAX as usize,
        "plane too large to rotate"
    );
    super::rigid::matrix(
        &super::Transform {
            dx: 0.0,
            dy: 0.0,
            theta_deg,
        },
        w,
        h,
    )
}

/// Fractional bits of [`rotate_row`]'s fixed-point positions.
const FRACTION_BITS: u32 = 24;

/// A row's fixed-point positions: `floor((b + x s) / 2^FRACTION_BITS)` at pixel `x`.
#[derive(Clone, Copy)]
struct Ramp {
    b: i64,
    s: i64,
}

impl Ramp {
    #[inline]
    fn at(self, x: i64) -> i64 {
        (self.b + x * self.s) >> FRACTION_BITS
    }

    /// The first pixel after `x` (at most `end`) where [`Ramp::at`] differs from its value
    /// at `x`: the quotient's estimate, then moved until exact (the ramp is monotonic).
    #[inline]
    fn next_change(self, x: i64, end: i64) -> i64 {
        if self.s == 0 || x + 1 >= end {
            return end;
        }
        let f = self.at(x);
        let one = 1i64 << FRACTION_BITS;
        let mut n = if self.s > 0 {
            // first x' with b + x' s >= (f + 1) 2^k
            let num = (f + 1) * one - self.b;
            num.div_euclid(self.s) + (num.rem_euclid(self.s) != 0) as i64
        } else {
            // first x' with b + x' s < f 2^k
            (self.b - f * one).div_euclid(-self.s) + 1
        };
        n = n.clamp(x + 1, end);
        while n > x + 1 && self.at(n - 1) != f {
            n -= 1;
        }
        while n < end && self.at(n) == f {
            n += 1;
        }
        n
    }
}

/// Row `y` of the nearest-neighbour rotation by the matrix `m` of a `w` x `h` plane whose
/// row spans `span(y, x0, out)` writes, NaN outside. The source position of pixel `x`, plus
/// one half, is `base + x step` in fixed point with [`FRACTION_BITS`] fractional bits (base
/// and step rounded once per row from the `f64` matrix; exact integer products after that,
/// so no error accumulates along the row: at most `x 2^-25` px, 6e-5 px at x = 2000), and
/// its integer part is the nearest pixel. Sides below 2^31 keep every product within `i64`.
///
/// The output row is cut where the source row or the source column's offset from `x`
/// changes (every few hundred pixels at a small angle, both integer parts being exact
/// functions of `x`): between cuts the source is one contiguous span of one row, copied by
/// `span`, so the per-pixel work is a copy. The same pixels as computing each position
/// (tested against [`rotate_row_per_pixel`]).
#[inline(always)]
fn rotate_row(
    m: &[f64; 6],
    w: usize,
    h: usize,
    y: usize,
    out: &mut [f32],
    span: &impl Fn(usize, usize, &mut [f32]),
) {
    let (bx, by, sx, sy) = fixed_point_row(m, y);
    let one = 1i64 << FRACTION_BITS;
    // iy(x) = floor((by + x sy) / 2^k); ix(x) - x = floor((bx + x (sx - 2^k)) / 2^k)
    let row = Ramp { b: by, s: sy };
    let offset = Ramp { b: bx, s: sx - one };
    let (wi, hi) = (w as i64, h as i64);
    let n = out.len() as i64;
    let mut x = 0i64;
    while x < n {
        let end = row.next_change(x, n).min(offset.next_change(x, n));
        let (iy, d) = (row.at(x), offset.at(x));
        // [x, end) has one source row iy and offset d; inside where 0 <= x' + d < w
        let (lo, up) = if (0..hi).contains(&iy) {
            let lo = x.max(-d).min(end);
            (lo, end.min(wi - d).max(lo))
        } else {
            (end, end)
        };
        let (xs, lo, up, end_u) = (x as usize, lo as usize, up as usize, end as usize);
        out[xs..lo].fill(f32::NAN);
        if up > lo {
            span(iy as usize, lo.wrapping_add(d as usize), &mut out[lo..up]);
        }
        out[up..end_u].fill(f32::NAN);
        x = end;
    }
}

/// Row `y`'s fixed-point base positions plus one half and steps `(bx, by, sx, sy)`.
#[inline]
fn fixed_point_row(m: &[f64; 6], y: usize) -> (i64, i64, i64, i64) {
    let one = (1u64 << FRACTION_BITS) as f64;
    let yf = y as f64;
    let bx = ((m[1] * yf + m[2] + 0.5) * one).floor() as i64;
    let by = ((m[4] * yf + m[5] + 0.5) * one).floor() as i64;
    let (sx, sy) = ((m[0] * one).round() as i64, (m[3] * one).round() as i64);
    (bx, by, sx, sy)
}

/// [`rotate_row`] pixel by pixel (its definition; the test's oracle).
#[cfg(test)]
fn rotate_row_per_pixel(
    m: &[f64; 6],
    w: usize,
    h: usize,
    y: usize,
    out: &mut [f32],
    sample: &impl Fn(usize, usize) -> f32,
) {
    let (bx, by, sx, sy) = fixed_point_row(m, y);
    let (wu, hu) = (w as u64, h as u64);
    for (x, v) in out.iter_mut().enumerate() {
        let (qx, qy) = (bx + x as i64 * sx, by + x as i64 * sy);
        // a negative position becomes a huge unsigned one: outside
        let (ix, iy) = ((qx >> FRACTION_BITS) as u64, (qy >> FRACTION_BITS) as u64);
        *v = if ix < wu && iy < hu {
            sample(ix as usize, iy as usize)
        } else {
            f32::NAN
        };
    }
}

/// Median of the finite values of `p` (see [`percentile`]).
pub fn median(p: &Plane<f32>) -> f32 {
    percentile(p, 0.5)
}

/// The `q`-quantile (`q` in `[0, 1]`) of the finite values of `p`, clipped ones included, on a
/// 1024-bin histogram of `[0, 256)`; 127.5 when there is no finite value (the quantile of
/// [`Histogram::of`]).
pub fn percentile(p: &Plane<f32>, q: f64) -> f32 {
    Histogram::of(p.data()).quantile(q)
}

/// Bin of a value in [`Histogram`]: a quarter code wide over `[0, 256)`, non-finite values in
/// bin 1024 (not counted).
#[inline]
fn bin(v: f32) -> usize {
    // as `((v.max(0.0) * 4.0) as usize).min(1023)` for every finite v, in operations a loop
    // of it vectorises (a float-to-integer `as` does not, on the x86-64 baseline): the
    // clamped value is rounded to an integer by adding and removing 2^23 (exact in [0, 1023]),
    // stepped down where that rounded up (floor), and read off the bits of floor + 2^23
    const MAGIC: f32 = 8_388_608.0;
    let c = v * 4.0;
    let c = if c > 0.0 { c } else { 0.0 };
    let c = if c < 1023.0 { c } else { 1023.0 };
    let r = (c + MAGIC) - MAGIC;
    let f = if r > c { r - 1.0 } else { r };
    let i = ((f + MAGIC).to_bits() - MAGIC.to_bits()) as usize;
    let finite = (v.to_bits() & 0x7fff_ffff) < 0x7f80_0000;
    if finite {
        i
    } else {
        1024
    }
}

/// A 1024-bin histogram of the finite values of a plane over `[0, 256)` (values below 0 in
/// the first bin, above in the last): made once per plane, it answers every quantile the
/// bitmaps of its rotations and pairings ask for.
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram {
    bins: Vec<u64>,
}

/// Bin-wise sum of two histograms' counts.
fn add_counts(mut a: Vec<u64>, b: Vec<u64>) -> Vec<u64> {
    for (x, y) in a.iter_mut().zip(b) {
        *x += y;
    }
    a
}

/// Four interleaved partial histograms (no store-to-load chain where neighbouring values
/// share a bin, as they do in flat or black regions), non-finite values counted in a bin of
/// their own (1024), no branches.
struct SubCounts(Vec<[u32; 1025]>);

impl SubCounts {
    fn new() -> Self {
        SubCounts(vec![[0u32; 1025]; 4])
    }

    #[inline]
    fn add(&mut self, values: &[f32]) {
        // the bins of 64 values first (a loop the compiler vectorises), then the counts
        let mut idx = [0u32; 64];
        for c in values.chunks(64) {
            for (i, &v) in idx.iter_mut().zip(c) {
                *i = bin(v) as u32;
            }
            let mut quads = idx[..c.len()].chunks_exact(4);
            for q in &mut quads {
                for (h, &b) in self.0.iter_mut().zip(q) {
                    h[b as usize] += 1;
                }
            }
            for &b in quads.remainder() {
                self.0[0][b as usize] += 1;
            }
        }
    }

    /// The summed counts of the finite values' bins.
    fn total(&self) -> Vec<u64> {
        (0..1024)
            .map(|b| self.0.iter().map(|h| h[b] as u64).sum())
            .collect()
    }
}

impl Histogram {
    /// The histogram of `data` (chunks in parallel; exact counts, so the same whatever the
    /// thread count).
    pub fn of(data: &[f32]) -> Histogram {
        use rayon::prelude::*;
        let bins = data
            .par_chunks(1 << 18)
            .map(|c| {
                let mut sub = SubCounts::new();
                sub.add(c);
                sub.total()
            })
            .reduce(|| vec![0u64; 1024], add_counts);
        Histogram { bins }
    }

    /// The histogram of the `w` x `h` plane whose row `y` is written by `fill(y, row)` (rows
    /// in parallel).
    pub fn of_rows(w: usize, h: usize, fill: &(impl Fn(usize, &mut [f32]) + Sync)) -> Histogram {
        use rayon::prelude::*;
        // (u32 counts: at most 2^32 - 1 values per fold, far above any frame)
        let bins = (0..h)
            .into_par_iter()
            .fold(
                || (SubCounts::new(), vec![0.0f32; w]),
                |(mut acc, mut row), y| {
                    fill(y, &mut row);
                    acc.add(&row);
                    (acc, row)
                },
            )
            .map(|(acc, _)| acc.total())
            .reduce(|| vec![0u64; 1024], add_counts);
        Histogram { bins }
    }

    /// The `q`-quantile (`q` clamped to `[0, 1]`): the centre of the first bin where the
    /// cumulative count reaches `ceil(q n)` (at least 1); 127.5 for an empty histogram.
    pub fn quantile(&self, q: f64) -> f32 {
        let n: u64 = self.bins.iter().sum();
        if n == 0 {
            return 127.5;
        }
        let target = ((q.clamp(0.0, 1.0) * n as f64).ceil() as u64).max(1);
        let mut acc = 0u64;
        for (i, &c) in self.bins.iter().enumerate() {
            acc += c;
            if acc >= target {
                return (i as f32 + 0.5) / 4.0;
            }
        }
        127.5
    }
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

/// The threshold and validity words of 64 values (bit `j` for value `j`): above `med`; and
/// farther than [`EXCLUSION_CODES`] from it, above [`CLIP_LOW`] and below [`CLIP_HIGH`] (NaN
/// fails every comparison, so it is 0 in both). One byte per value first, then eight bytes
/// at a time gathered into bits by a multiply: the compiler vectorises the comparisons,
/// which it does not for a bit-by-bit loop (3x faster on a 2000x1500 plane).
#[inline(always)]
fn pack_word(c: &[f32; 64], med: f32) -> (u64, u64) {
    let (mut tb, mut vb) = ([0u8; 64], [0u8; 64]);
    for ((t, v), &x) in tb.iter_mut().zip(vb.iter_mut()).zip(c) {
        *t = (x > med) as u8;
        *v = (((x - med).abs() > EXCLUSION_CODES) & (x > CLIP_LOW) & (x < CLIP_HIGH)) as u8;
    }
    // bytes b0..b7 (each 0 or 1) of a little-endian word: the multiply moves byte k's bit
    // to bit 56 + k, no two partial products colliding
    let gather = |b: &[u8]| -> u64 {
        let x = u64::from_le_bytes(b.try_into().expect("8 bytes"));
        x.wrapping_mul(0x0102_0408_1020_4080) >> 56
    };
    let (mut tw, mut vw) = (0u64, 0u64);
    for k in 0..8 {
        tw |= gather(&tb[8 * k..8 * k + 8]) << (8 * k);
        vw |= gather(&vb[8 * k..8 * k + 8]) << (8 * k);
    }
    (tw, vw)
}

/// Rows of a plane for [`Mtb::build`]: borrowed, or written into a scratch row.
trait RowSource: Sync {
    /// Row `y`; `buf` is a scratch row of the plane's width.
    fn row<'a>(&'a self, y: usize, buf: &'a mut [f32]) -> &'a [f32];
}

impl RowSource for Plane<f32> {
    fn row<'a>(&'a self, y: usize, _buf: &'a mut [f32]) -> &'a [f32] {
        Plane::row(self, y)
    }
}

/// Rows written by a closure `(y, row)`.
struct Filled<F>(F);

impl<F: Fn(usize, &mut [f32]) + Sync> RowSource for Filled<F> {
    fn row<'a>(&'a self, y: usize, buf: &'a mut [f32]) -> &'a [f32] {
        (self.0)(y, buf);
        buf
    }
}

/// Threshold and validity bitmaps of one plane, packed in `u64` words per row.
#[derive(Clone, Debug, PartialEq)]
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
        Mtb::with_threshold(p, percentile(p, q))
    }

    /// Bitmaps of `p` thresholded at `med` (rows in parallel).
    pub fn with_threshold(p: &Plane<f32>, med: f32) -> Mtb {
        Mtb::build(p.width(), p.height(), med, p)
    }

    /// The bitmaps of `rotate_nearest` of the `w` x `h` plane whose row spans `span(y, x0,
    /// out)` writes (`out[i]` its value at `(x0 + i, y)`), thresholded at `med`, without the
    /// rotated plane: the same bits as `Mtb::with_threshold(&rotate_nearest(p, theta_deg),
    /// med)` where `span` is [`plane_span`]`(p)` (the same sample positions, computed the
    /// same way).
    pub fn rotated(
        w: usize,
        h: usize,
        theta_deg: f64,
        med: f32,
        span: &(impl Fn(usize, usize, &mut [f32]) + Sync),
    ) -> Mtb {
        Mtb::build(w, h, med, &Filled(rotated_rows(w, h, theta_deg, span)))
    }

    /// The bitmaps of the rotation by `theta_deg` of the `w` x `h` plane of `span` (as
    /// [`Mtb::rotated`]) thresholded at the rotation's own `q`-quantile (of its values inside
    /// the frame): the same bits as `Mtb::with_quantile(&rotate_nearest(p, theta_deg), q)`,
    /// without the rotated plane (its rows are made twice, for the histogram, then the bits).
    pub fn rotated_quantile(
        w: usize,
        h: usize,
        theta_deg: f64,
        q: f64,
        span: &(impl Fn(usize, usize, &mut [f32]) + Sync),
    ) -> Mtb {
        let rows = rotated_rows(w, h, theta_deg, span);
        let med = Histogram::of_rows(w, h, &rows).quantile(q);
        Mtb::build(w, h, med, &Filled(rows))
    }

    /// Bitmaps of the `w` x `h` plane of `rows`, thresholded at `med`; rows in parallel.
    fn build(w: usize, h: usize, med: f32, rows: &impl RowSource) -> Mtb {
        use rayon::prelude::*;
        let wpr = w.div_ceil(64).max(1);
        let mut thr = vec![0u64; wpr * h];
        let mut valid = vec![0u64; wpr * h];
        thr.par_chunks_mut(wpr)
            .zip(valid.par_chunks_mut(wpr))
            .enumerate()
            .for_each_init(
                || vec![0.0f32; w],
                |buf, (y, (tr, vr))| {
                    let r = rows.row(y, buf);
                    let mut words = r.chunks_exact(64);
                    let mut i = 0;
                    for c in &mut words {
                        let c: &[f32; 64] = c.try_into().expect("64 values");
                        (tr[i], vr[i]) = pack_word(c, med);
                        i += 1;
                    }
                    let rest = words.remainder();
                    if !rest.is_empty() {
                        // NaN past the row's end: 0 in both bitmaps
                        let mut c = [f32::NAN; 64];
                        c[..rest.len()].copy_from_slice(rest);
                        (tr[i], vr[i]) = pack_word(&c, med);
                    }
                },
            );
        Mtb {
            width: w,
            height: h,
            wpr,
            thr,
            valid,
        }
    }
}

/// XOR cost of `reference` against `moving` displaced by `(sx, sy)`: pixel p of the reference
/// is compared with pixel `p + (sx, sy)` of `moving`. Returns (differing pixels, compared
/// pixels); only pixels valid in both count, pixels falling outside `moving` do not.
pub fn xor_cost(reference: &Mtb, moving: &Mtb, sx: i64, sy: i64) -> (u64, u64) {
    let (mut diff, mut count) = (0u64, 0u64);
    let h = reference.height.min(moving.height) as i64;
    let (rw, mw) = (reference.wpr, moving.wpr);
    // pixel x of the reference meets pixel x + sx of the moving frame: reference word i
    // meets bits r.. of moving word i + q and bits ..r of word i + q + 1
    let q = sx.div_euclid(64);
    let r = sx.rem_euclid(64) as u32;
    // reference words whose moving words i + q and i + q + 1 both lie inside the row
    let lo = (-q).clamp(0, rw as i64) as usize;
    let hi = (mw as i64 - 1 - q).clamp(lo as i64, rw as i64) as usize;
    let word = |row: &[u64], k: i64| -> u64 {
        if k >= 0 && (k as usize) < row.len() {
            row[k as usize]
        } else {
            0
        }
    };
    let shifted = |row: &[u64], i: usize| -> u64 {
        let k = i as i64 + q;
        if r == 0 {
            word(row, k)
        } else {
            (word(row, k) >> r) | (word(row, k + 1) << (64 - r))
        }
    };
    for y in 0..h {
        let ym = y + sy;
        if ym < 0 || ym >= moving.height as i64 {
            continue;
        }
        let (y, ym) = (y as usize, ym as usize);
        let (rv, rt) = (
            &reference.valid[y * rw..(y + 1) * rw],
            &reference.thr[y * rw..(y + 1) * rw],
        );
        let (mv, mt) = (
            &moving.valid[ym * mw..(ym + 1) * mw],
            &moving.thr[ym * mw..(ym + 1) * mw],
        );
        let mut add = |i: usize, mvw: u64, mtw: u64| {
            let both = rv[i] & mvw;
            diff += ((rt[i] ^ mtw) & both).count_ones() as u64;
            count += both.count_ones() as u64;
        };
        for i in (0..lo).chain(hi..rw) {
            add(i, shifted(mv, i), shifted(mt, i));
        }
        // the interior, no bounds to test (k = i + q and k + 1 inside the row)
        let n = hi - lo;
        if n == 0 {
            continue;
        }
        let k0 = (lo as i64 + q) as usize;
        if r == 0 {
            for j in 0..n {
                add(lo + j, mv[k0 + j], mt[k0 + j]);
            }
        } else {
            let (mv, mt) = (&mv[k0..k0 + n + 1], &mt[k0..k0 + n + 1]);
            for j in 0..n {
                let v = (mv[j] >> r) | (mv[j + 1] << (64 - r));
                let t = (mt[j] >> r) | (mt[j + 1] << (64 - r));
                add(lo + j, v, t);
            }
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
        // one partial word per row, and shifts past the width
        let a = Plane::from_fn(37, 9, |_, _| rnd());
        let b = Plane::from_fn(37, 9, |_, _| rnd());
        for &(sx, sy) in &[(0, 0), (5, 1), (-7, -2), (36, 0), (-40, 3), (200, 0)] {
            assert_eq!(
                xor_cost(&Mtb::new(&a), &Mtb::new(&b), sx, sy),
                naive(&a, &b, sx, sy),
                "{sx},{sy}"
            );
        }
    }

    /// The fused rotation gives the bitmaps of the rotated plane, bit for bit (odd width, a
    /// partial last word, NaN and clipped values, several angles and the identity); the
    /// word packing agrees with a bit-by-bit one.
    #[test]
    fn rotated_bitmaps_match_bitmaps_of_the_rotated_plane() {
        let mut s = 777u32;
        let mut rnd = || {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            (s >> 8) as f32 / (1u32 << 24) as f32 * 260.0 - 2.0
        };
        let mut p = Plane::from_fn(203, 97, |_, _| rnd());
        p.set(5, 5, f32::NAN);
        p.set(100, 50, f32::INFINITY);
        for &th in &[0.0, 0.3, -1.7, 3.5] {
            let med = 120.0;
            let a = Mtb::rotated(203, 97, th, med, &plane_span(&p));
            let rot = rotate_nearest(&p, th);
            assert_eq!(a, Mtb::with_threshold(&rot, med), "{th}");
            for q in [0.3, 0.5, 0.8] {
                let b = Mtb::rotated_quantile(203, 97, th, q, &plane_span(&p));
                assert_eq!(b, Mtb::with_quantile(&rot, q), "{th} {q}");
            }
            // bit by bit
            for y in 0..97 {
                for x in 0..203 {
                    let v = rot.get(x, y);
                    let t = v > med;
                    let ok = v.is_finite()
                        && (v - med).abs() > EXCLUSION_CODES
                        && v > CLIP_LOW
                        && v < CLIP_HIGH;
                    let (w, b) = (y * a.wpr + x / 64, x % 64);
                    assert_eq!((a.thr[w] >> b) & 1 == 1, t, "{th} {x} {y}");
                    assert_eq!((a.valid[w] >> b) & 1 == 1, ok, "{th} {x} {y}");
                }
            }
            // nothing set past the row's end
            for y in 0..97 {
                let last = y * a.wpr + a.wpr - 1;
                assert_eq!(a.thr[last] >> (203 % 64), 0);
                assert_eq!(a.valid[last] >> (203 % 64), 0);
            }
        }
    }

    /// The row rotation by spans picks the same source pixel as computing each position, at
    /// small and large angles of both signs, on planes wider and taller than square, down to
    /// a 1-pixel side.
    #[test]
    fn span_rotation_matches_per_pixel_rotation() {
        for &(w, h) in &[
            (203usize, 97usize),
            (64, 300),
            (2000, 1500),
            (1, 17),
            (17, 1),
        ] {
            let p = Plane::from_fn(w, h, |x, y| (x * 31 + y * 7919) as f32);
            let span = plane_span(&p);
            let mut a = vec![0.0f32; w];
            let mut b = vec![0.0f32; w];
            for &th in &[
                1e-4, -1e-4, 0.05, -0.27, 0.9, -3.5, 10.0, -10.0, 45.0, -80.0, 170.0,
            ] {
                let m = rotation(th, w, h);
                for y in (0..h).step_by((h / 40).max(1)).chain([h - 1]) {
                    rotate_row(&m, w, h, y, &mut a, &span);
                    rotate_row_per_pixel(&m, w, h, y, &mut b, &|x, y| p.get(x, y));
                    let same = a.iter().zip(&b).all(|(u, v)| u.to_bits() == v.to_bits());
                    assert!(same, "{w}x{h} theta {th} row {y}");
                }
            }
        }
    }

    /// The vectorisable bin is the plain formula's, at bin edges, clipped ends, non-finite
    /// and tiny values.
    #[test]
    fn bin_matches_its_definition() {
        let plain = |v: f32| {
            if v.is_finite() {
                ((v.max(0.0) * 4.0) as usize).min(1023)
            } else {
                1024
            }
        };
        let mut vals = vec![
            0.0,
            -0.0,
            -1.0,
            1e-45,
            -1e-45,
            255.75,
            255.9999,
            256.0,
            1e30,
            -1e30,
            f32::MAX,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
        ];
        for k in 0..=1030 {
            let e = k as f32 / 4.0;
            vals.extend([
                e,
                f32::from_bits(e.to_bits().saturating_sub(1)),
                f32::from_bits(e.to_bits() + 1),
            ]);
        }
        let mut s = 99u32;
        for _ in 0..100_000 {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            vals.push((s >> 8) as f32 / (1u32 << 24) as f32 * 270.0 - 5.0);
        }
        for v in vals {
            assert_eq!(bin(v), plain(v), "{v:e}");
        }
    }

    /// Histogram quantiles: a plane's and from rows agree; NaN
    /// is not counted; an empty histogram answers 127.5.
    #[test]
    fn histogram_quantiles_agree() {
        let p = Plane::from_fn(301, 7, |x, y| ((x * 7 + y * 13) % 256) as f32);
        let a = Histogram::of(p.data());
        let c = Histogram::of_rows(301, 7, &|y: usize, row: &mut [f32]| {
            row.copy_from_slice(p.row(y))
        });
        assert_eq!(a, c);
        for q in [0.0, 0.1, 0.5, 0.77, 1.0] {
            // the sorted values' ceil(q n)-th, at the centre of its quarter-code bin
            let mut v = p.data().to_vec();
            v.sort_by(f32::total_cmp);
            let k = ((q * v.len() as f64).ceil() as usize).max(1) - 1;
            assert_eq!(a.quantile(q), v[k] + 0.125, "{q}");
        }
        let nan = Plane::filled(4, 4, f32::NAN);
        assert_eq!(percentile(&nan, 0.5), 127.5);
    }

    #[test]
    fn median_of_ramp() {
        let p = Plane::from_fn(100, 1, |x, _| 50.0 + x as f32);
        assert!((median(&p) - 99.5).abs() <= 0.5);
    }
}
