//! Choosing sample pixels: flat, unclipped, valid in every frame, spread over the codes.
//!
//! The paper (3.5) takes samples from the regions of the mid-exposed reference frame that are
//! not on edges, so that residual misalignment (~0.5 px) and different blur between frames do
//! not corrupt the response fit. Here: the reference channel is blurred slightly (Gaussian,
//! sigma 1 px), its gradient magnitude computed (central differences), and within each band of
//! reference codes only the flattest quarter of pixels are candidates. Candidates must be
//! valid in every aligned frame and unclipped in the reference (codes 1..=254 in that
//! channel). The bands (16 codes each) get equal shares of the samples, so that the dark and
//! bright ends are as well sampled as the mid tones; a share a band cannot fill goes to the
//! others. The choice within a band is random with a seeded ChaCha generator: deterministic.

use crate::image::{Image, Plane};
use rand::SeedableRng;

/// Width of a stratification band in codes.
const BAND: usize = 16;
/// Fraction of the pixels of a band (the flattest) that are candidates.
const FLAT_FRACTION: f64 = 0.25;

/// The taps of [`blur1`]: a Gaussian of sigma 1 px, radius 3, normalised.
fn blur_taps() -> [f32; 7] {
    let raw: Vec<f32> = (-3i32..=3).map(|d| (-(d * d) as f32 / 2.0).exp()).collect();
    let s: f32 = raw.iter().sum();
    std::array::from_fn(|i| raw[i] / s)
}

/// The horizontal pass of [`blur1`] on one row: per pixel the sum over the taps in order,
/// from 0, clamped at the ends (the interior as whole-row passes, vectorisable; the three
/// columns at each end with clamped indices).
fn blur_row(k: &[f32; 7], src: &[f32], dst: &mut [f32]) {
    let w = src.len();
    let edge = |x: usize| {
        let mut acc = 0.0;
        for (j, kv) in k.iter().enumerate() {
            let xx = (x as isize + j as isize - 3).clamp(0, w as isize - 1) as usize;
            acc += kv * src[xx];
        }
        acc
    };
    if w <= 6 {
        for (x, d) in dst.iter_mut().enumerate() {
            *d = edge(x);
        }
        return;
    }
    let inner = &mut dst[3..w - 3];
    inner.fill(0.0);
    for (j, &kv) in k.iter().enumerate() {
        for (d, &s) in inner.iter_mut().zip(&src[j..j + w - 6]) {
            *d += kv * s;
        }
    }
    for x in (0..3).chain(w - 3..w) {
        dst[x] = edge(x);
    }
}

/// The vertical pass of [`blur1`] at row `y` of a plane of height `h` whose rows `row(r)`
/// gives: per pixel the sum over the taps in order, from 0, rows clamped.
fn blur_column<'a>(
    k: &[f32; 7],
    y: usize,
    h: usize,
    row: impl Fn(usize) -> &'a [f32],
    dst: &mut [f32],
) {
    dst.fill(0.0);
    for (j, &kv) in k.iter().enumerate() {
        let r = row((y as isize + j as isize - 3).clamp(0, h as isize - 1) as usize);
        for (d, &s) in dst.iter_mut().zip(r) {
            *d += kv * s;
        }
    }
}

/// Blurs a plane with a separable Gaussian of sigma 1 px (radius 3), clamped borders. Rows
/// in parallel; every output is the same sum in the same order whatever the thread count.
fn blur1(p: &Plane<f32>) -> Plane<f32> {
    use rayon::prelude::*;
    let k = blur_taps();
    let (w, h) = (p.width(), p.height());
    let mut tmp = Plane::<f32>::new(w, h);
    tmp.data_mut()
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, dst)| blur_row(&k, p.row(y), dst));
    let mut out = Plane::<f32>::new(w, h);
    out.data_mut()
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, dst)| blur_column(&k, y, h, |r| tmp.row(r), dst));
    out
}

/// Squared gradient magnitude by central differences (one-sided at the borders).
fn grad2(p: &Plane<f32>) -> Plane<f32> {
    use rayon::prelude::*;
    let (w, h) = (p.width(), p.height());
    let mut out = Plane::<f32>::new(w, h);
    out.data_mut()
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, dst)| {
            let (y0, y1) = (y.saturating_sub(1), (y + 1).min(h - 1));
            let (r, ra, rb) = (p.row(y), p.row(y0), p.row(y1));
            let dy = (y1 - y0).max(1) as f32;
            let at = |x: usize| {
                let (x0, x1) = (x.saturating_sub(1), (x + 1).min(w - 1));
                let gx = (r[x1] - r[x0]) / (x1 - x0).max(1) as f32;
                let gy = (rb[x] - ra[x]) / dy;
                gx * gx + gy * gy
            };
            if w < 3 {
                for (x, d) in dst.iter_mut().enumerate() {
                    *d = at(x);
                }
                return;
            }
            // the interior (x0 = x - 1, x1 = x + 1: the same operations) as slices, vectorisable
            let inner = dst[1..w - 1]
                .iter_mut()
                .zip(r[2..].iter().zip(&r[..w - 2]))
                .zip(rb[1..w - 1].iter().zip(&ra[1..w - 1]));
            for ((d, (&right, &left)), (&below, &above)) in inner {
                let gx = (right - left) / 2.0;
                let gy = (below - above) / dy;
                *d = gx * gx + gy * gy;
            }
            dst[0] = at(0);
            dst[w - 1] = at(w - 1);
        });
    out
}

/// Squared gradient magnitude of the slightly blurred guide channel (green, or the only
/// channel) of the reference frame: the flatness map shared by every channel's selection.
pub fn flatness(reference: &Image) -> Plane<f32> {
    flatness_of(reference.guide_channel())
}

/// [`flatness`] of the guide plane itself.
pub fn flatness_of(guide: &Plane<f32>) -> Plane<f32> {
    grad2(&blur1(guide))
}

/// The sampler's candidate pixels: on large frames a regular grid of 150 000 to 600 000
/// (the stride the largest whose grid keeps at least 150 000: the default 1000 samples per
/// channel come from the flattest quarter of each of 16 code bands, so a denser grid only
/// costs time; `docs/tuning.md`), every interior pixel
/// on frames under 600 000 pixels; candidate `k` is pixel
/// `(xs[k % nx], ys[k / nx])`, row-major, so that k's order is the pixel index's.
#[derive(Clone, Debug)]
pub struct Grid {
    w: usize,
    xs: Vec<usize>,
    ys: Vec<usize>,
}

impl Grid {
    /// The grid of a `w` x `h` frame.
    pub fn new(w: usize, h: usize) -> Grid {
        let stride = (((w * h) as f64 / 150_000.0).sqrt().floor() as usize).max(1);
        Grid {
            w,
            xs: (1..w.saturating_sub(1)).step_by(stride).collect(),
            ys: (1..h.saturating_sub(1)).step_by(stride).collect(),
        }
    }

    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.xs.len() * self.ys.len()
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The pixel `(x, y)` of candidate `k`.
    #[inline]
    pub fn xy(&self, k: usize) -> (usize, usize) {
        let nx = self.xs.len();
        (self.xs[k % nx], self.ys[k / nx])
    }

    /// The pixel index (`y * width + x`) of candidate `k`.
    #[inline]
    pub fn index(&self, k: usize) -> usize {
        let (x, y) = self.xy(k);
        y * self.w + x
    }

    /// `flat` (a frame-sized plane) at the candidates.
    pub fn values(&self, flat: &Plane<f32>) -> Vec<f32> {
        (0..self.len())
            .map(|k| flat.data()[self.index(k)])
            .collect()
    }
}

/// Grid rows per parallel band of [`grid_flatness`].
const GRID_BAND: usize = 32;

/// [`flatness_of`] at the candidates of `grid` only, of the `w` x `h` guide plane whose row
/// `y` `row(y, out)` writes: the same values, bit for bit (the same blur sums in the same
/// order, the same central differences: every candidate is an interior pixel), without the
/// full-size guide, blurred and gradient planes. Bands of grid rows in parallel, each
/// blurring the source rows it needs (a few rows of overlap with its neighbours).
pub fn grid_flatness(grid: &Grid, h: usize, row: &(impl Fn(usize, &mut [f32]) + Sync)) -> Vec<f32> {
    use rayon::prelude::*;
    let (w, nx) = (grid.w, grid.xs.len());
    let k = blur_taps();
    let mut out = vec![0.0f32; grid.len()];
    if out.is_empty() {
        return out;
    }
    out.par_chunks_mut(nx * GRID_BAND)
        .enumerate()
        .for_each(|(band, dst)| {
            let ys = &grid.ys[band * GRID_BAND..(band * GRID_BAND + dst.len() / nx)];
            // the blurred rows needed: each candidate row and its neighbours
            let mut need: Vec<usize> = ys.iter().flat_map(|&y| [y - 1, y, y + 1]).collect();
            need.sort_unstable();
            need.dedup();
            // the horizontal pass over the source rows those need (rows clamped)
            let t0 = need[0].saturating_sub(3);
            let t1 = (need[need.len() - 1] + 3).min(h - 1);
            let mut src = vec![0.0f32; w];
            let mut t = vec![0.0f32; (t1 - t0 + 1) * w];
            for (r, dst) in (t0..=t1).zip(t.chunks_mut(w)) {
                row(r, &mut src);
                blur_row(&k, &src, dst);
            }
            let t_row = |r: usize| &t[(r - t0) * w..(r - t0 + 1) * w];
            let mut b = vec![0.0f32; need.len() * w];
            for (&r, dst) in need.iter().zip(b.chunks_mut(w)) {
                blur_column(&k, r, h, t_row, dst);
            }
            let b_row = |r: usize| {
                let i = need.binary_search(&r).expect("a needed row");
                &b[i * w..(i + 1) * w]
            };
            for (&y, drow) in ys.iter().zip(dst.chunks_mut(nx)) {
                let (above, mid, below) = (b_row(y - 1), b_row(y), b_row(y + 1));
                for (d, &x) in drow.iter_mut().zip(&grid.xs) {
                    // grad2's interior: x - 1, x + 1 and y - 1, y + 1 (dy = 2)
                    let gx = (mid[x + 1] - mid[x - 1]) / 2.0;
                    let gy = (below[x] - above[x]) / 2.0;
                    *d = gx * gx + gy * gy;
                }
            }
        });
    out
}

/// [`grid_flatness`] of a guide plane's rows.
pub fn grid_flatness_of(grid: &Grid, guide: &Plane<f32>) -> Vec<f32> {
    grid_flatness(grid, guide.height(), &|y, out: &mut [f32]| {
        out.copy_from_slice(guide.row(y))
    })
}

/// `v.round()` (half away from zero), without the library call for the codes of `[0, 2^23)`
/// (truncation, then the fraction, both exact there).
#[inline]
pub(crate) fn round_code(v: f32) -> f32 {
    if (0.0..8_388_608.0).contains(&v) {
        let t = v as u32 as f32;
        if v - t >= 0.5 {
            t + 1.0
        } else {
            t
        }
    } else {
        v.round()
    }
}

/// Picks up to `n` sample pixel indices (`y * width + x`) for channel `channel`: flat in the
/// reference frame (`flat` from [`flatness`]), valid in every frame, unclipped in the
/// reference, spread over the codes of that channel, among the candidates of [`Grid`]. The
/// result is sorted and deterministic for a given `seed`. Returns fewer than `n` when there
/// are not enough candidates (possibly none).
pub fn select(
    frames: &[Image],
    valid: &[Plane<u8>],
    reference: usize,
    flat: &Plane<f32>,
    channel: usize,
    n: usize,
    seed: u64,
) -> Vec<usize> {
    let refp = &frames[reference].channels[channel];
    let grid = Grid::new(flat.width(), flat.height());
    select_with(
        &|idx| refp.data()[idx],
        &|k| {
            let idx = grid.index(k);
            valid.iter().all(|v| v.data()[idx] != 0)
        },
        &grid,
        &grid.values(flat),
        channel,
        n,
        seed,
    )
}

/// [`select`] on a bracket read through `code(idx)` (the reference frame's value of `channel`
/// at pixel index `idx`) and `valid(k)` (candidate `k` of `grid` is valid in every frame),
/// with `flat` the flatness at the candidates ([`Grid::values`] of [`flatness`], or
/// [`grid_flatness`]): the same samples as [`select`] on frames and masks holding those
/// values.
pub(crate) fn select_with(
    code: &(impl Fn(usize) -> f32 + Sync),
    valid: &(impl Fn(usize) -> bool + Sync),
    grid: &Grid,
    flat: &[f32],
    channel: usize,
    n: usize,
    seed: u64,
) -> Vec<usize> {
    use rayon::prelude::*;
    let nb = 256usize.div_ceil(BAND);
    // the candidates by number k, each as (flatness, k) in its code band; a first pass finds
    // each candidate's band (in parallel, in chunks of the candidates) and the band sizes,
    // so that the bands are allocated once at their size (half the memory of (flatness,
    // index) pairs, no regrowth)
    const CHUNK: usize = 1 << 14;
    let mut band_of = vec![u8::MAX; grid.len()];
    band_of
        .par_chunks_mut(CHUNK)
        .enumerate()
        .for_each(|(c, chunk)| {
            for (j, bk) in chunk.iter_mut().enumerate() {
                let k = c * CHUNK + j;
                let z = round_code(code(grid.index(k)));
                if (1.0..=254.0).contains(&z) && valid(k) {
                    *bk = (z as usize / BAND) as u8;
                }
            }
        });
    let mut sizes = vec![0usize; nb];
    for &b in &band_of {
        if b != u8::MAX {
            sizes[b as usize] += 1;
        }
    }
    let mut bands: Vec<Vec<(f32, u32)>> = sizes.iter().map(|&n| Vec::with_capacity(n)).collect();
    for (k, &b) in band_of.iter().enumerate() {
        if b != u8::MAX {
            // at most (w h) / stride^2 < 1.6 million candidates: a u32
            bands[b as usize].push((flat[k], k as u32));
        }
    }
    let index_of = |k: u32| grid.index(k as usize);
    // the flattest fraction of each band, in index order (the sampling below is
    // reproducible). A total order (gradient, then index), so the kept set does not depend
    // on the input order: the `keep`-th smallest found on a copy (linear time), then the
    // band filtered in place against it. Each band was pushed in index order, so the filter
    // keeps that order: the same list as selecting and then sorting by index, without the
    // sort (up to 600 000 candidates per channel).
    bands.par_iter_mut().for_each(|b| {
        let keep = ((b.len() as f64 * FLAT_FRACTION).ceil() as usize).min(b.len());
        if keep > 0 && keep < b.len() {
            let order = |a: &(f32, u32), c: &(f32, u32)| a.0.total_cmp(&c.0).then(a.1.cmp(&c.1));
            let mut copy = b.clone();
            let (_, &mut pivot, _) = copy.select_nth_unstable_by(keep - 1, order);
            b.retain(|p| order(p, &pivot) != std::cmp::Ordering::Greater);
            debug_assert_eq!(b.len(), keep);
        }
    });
    // equal shares, leftovers redistributed to bands with spare candidates
    let mut quota = vec![0usize; nb];
    let mut left = n;
    loop {
        let open: Vec<usize> = (0..nb).filter(|&i| quota[i] < bands[i].len()).collect();
        if left == 0 || open.is_empty() {
            break;
        }
        let share = (left / open.len()).max(1);
        for &i in &open {
            let add = share.min(bands[i].len() - quota[i]).min(left);
            quota[i] += add;
            left -= add;
            if left == 0 {
                break;
            }
        }
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
        seed ^ (channel as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
    );
    let mut out = Vec::with_capacity(n);
    for (b, &q) in bands.iter().zip(&quota) {
        if q == 0 {
            continue;
        }
        for k in rand::seq::index::sample(&mut rng, b.len(), q).into_iter() {
            out.push(index_of(b[k].1));
        }
    }
    out.sort_unstable();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_code_is_round() {
        let mut v = vec![
            0.0f32,
            0.5,
            1.5,
            2.5,
            254.5,
            255.0,
            -0.5,
            -3.7,
            1e9,
            f32::NAN,
        ];
        for k in 0..=256 {
            let b = k as f32 + 0.5;
            v.extend([
                b,
                b.next_down(),
                b.next_up(),
                k as f32,
                (k as f32).next_down(),
            ]);
        }
        let mut s = 1u32;
        for _ in 0..100_000 {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            v.push((s >> 8) as f32 / (1u32 << 24) as f32 * 256.0);
        }
        for x in v {
            assert_eq!(round_code(x).to_bits(), x.round().to_bits(), "{x}");
        }
    }

    /// The banded flatness at the grid's candidates is the full map's there, bit for bit,
    /// for grids of stride 1, 2 and 3, odd sizes, and frames too small for the blur's
    /// interior.
    #[test]
    fn grid_flatness_is_the_flatness_map_at_the_candidates() {
        for &(w, h) in &[
            (5usize, 4usize),
            (7, 9),
            (64, 33),
            (1601, 1000),
            (2001, 1800),
        ] {
            let mut s = (w * 31 + h) as u32;
            let p = Plane::from_fn(w, h, |x, y| {
                s = s.wrapping_mul(1664525).wrapping_add(1013904223);
                // texture plus a ramp: every blur tap and difference matters
                ((s >> 9) % 97) as f32 + 0.37 * x as f32 + 0.11 * y as f32
            });
            let grid = Grid::new(w, h);
            let full = grid.values(&flatness_of(&p));
            let banded = grid_flatness_of(&grid, &p);
            assert_eq!(full.len(), banded.len());
            assert!(
                full.iter()
                    .zip(&banded)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{w}x{h}"
            );
        }
    }

    #[test]
    fn samples_avoid_edges_invalid_pixels_and_clipping_and_are_deterministic() {
        // left half a ramp of codes over rows (gradient 1 code/px), right half unclipped
        // pseudo-random texture (codes 27..227: gradients of tens of codes/px after the blur)
        let (w, h) = (64, 256);
        let p = Plane::from_fn(w, h, |x, y| {
            if x < 32 {
                y as f32
            } else {
                let k = (x as u32).wrapping_mul(73_856_093) ^ (y as u32).wrapping_mul(19_349_663);
                let k = k.wrapping_mul(0x9E37_79B1) >> 24;
                27.0 + (k as f32) * 200.0 / 255.0
            }
        });
        let frames = vec![Image::from_planes(vec![p])];
        let mut v = Plane::filled(w, h, 1u8);
        for y in 0..h {
            v.set(5, y, 0);
        }
        let fl = flatness(&frames[0]);
        let s = select(&frames, &[v], 0, &fl, 0, 200, 7);
        assert!(!s.is_empty() && s.len() <= 200);
        let mut on_texture = 0;
        for &i in &s {
            let (x, y) = (i % w, i / w);
            // the blur (radius 3) mixes the texture into x >= 29
            if x >= 29 {
                on_texture += 1;
            }
            assert!(x != 5, "sample on an invalid pixel");
            assert!((1..=254).contains(&y));
        }
        // a blurred random texture has a near-zero gradient at a few per cent of its pixels
        // (saddles and extrema), so a handful may qualify; a selection blind to flatness would
        // put about half of the samples there
        assert!(
            on_texture * 20 <= s.len(),
            "{on_texture} of {} samples on texture",
            s.len()
        );
        let v = Plane::filled(w, h, 1u8);
        assert_eq!(
            select(&frames, std::slice::from_ref(&v), 0, &fl, 0, 200, 7),
            select(&frames, std::slice::from_ref(&v), 0, &fl, 0, 200, 7)
        );
        // spread: every band of the ramp is represented
        let s = select(&frames, &[v], 0, &fl, 0, 320, 1);
        for b in 0..16 {
            let lo = (b * 16).max(1);
            let hi = (b * 16 + 15).min(254);
            assert!(
                s.iter().any(|&i| (lo..=hi).contains(&(i / w))),
                "band {b} empty"
            );
        }
    }
}
