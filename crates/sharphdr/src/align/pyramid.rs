//! The box pyramids the alignment searches on: cleaned codes halved level by level, and the
//! clipping fractions that pick the bitmaps' threshold; a frame's half level read straight
//! from its compact codes.

use super::mtb;
use crate::image::{CodeData, Codes, Plane};
use rayon::prelude::*;

/// NaN codes would poison the bitmaps and the histogram: non-finite values become 0, the
/// others are clamped to `[0, 255]`.
#[inline]
pub(super) fn clean(v: f32) -> f32 {
    if v.is_finite() {
        v.clamp(0.0, 255.0)
    } else {
        0.0
    }
}

/// The box pyramid of the cleaned plane, levels `0..=levels`; level 0 is left empty (0x0)
/// when `!full` and then never built: level 1 is made from the raw plane in one pass,
/// cleaning on the way (the same sums as cleaning first, so the same bits).
pub(super) fn clean_pyramid(p: &Plane<f32>, levels: usize, full: bool) -> Vec<Plane<f32>> {
    if full {
        return clean_pyramid_of(p.clone(), levels);
    }
    extend_pyramid(
        vec![Plane::new(0, 0), mtb::downsample_with(p, clean)],
        levels,
    )
}

/// [`clean_pyramid`] with level 0, of a plane it may keep (cleaned in place).
pub(super) fn clean_pyramid_of(mut p: Plane<f32>, levels: usize) -> Vec<Plane<f32>> {
    p.data_mut()
        .par_chunks_mut(1 << 16)
        .for_each(|ch| ch.iter_mut().for_each(|v| *v = clean(*v)));
    extend_pyramid(vec![p], levels)
}

/// `v` (levels `0..v.len()`, the last one built) halved on to levels `0..=levels`.
pub(super) fn extend_pyramid(mut v: Vec<Plane<f32>>, levels: usize) -> Vec<Plane<f32>> {
    while v.len() <= levels {
        let next = mtb::downsample(v.last().expect("non-empty"));
        v.push(next);
    }
    v.truncate(levels + 1);
    v
}

/// The fractions of pixels clipped low (cleaned code at most 2) and high (at least 253), the
/// inputs of [`mtb::pair_quantile_of`].
pub(super) fn clip_fractions(p: &Plane<f32>) -> (f64, f64) {
    let (lo, hi) = p
        .data()
        .par_chunks(1 << 16)
        .map(|c| {
            c.iter().fold((0u64, 0u64), |(lo, hi), &v| {
                let v = clean(v);
                (lo + (v <= 2.0) as u64, hi + (v >= 253.0) as u64)
            })
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    let n = p.len().max(1) as f64;
    (lo as f64 / n, hi as f64 / n)
}

/// Level 1 of [`clean_pyramid`] and [`clip_fractions`] of a frame's guide channel, read from
/// its compact codes in one pass (rows in parallel): the same values, bit for bit, as from
/// the `f32` guide plane (the same cleaned codes, summed in the same order; integer counts).
/// 8-bit codes are read straight from the bytes (box sums of integer codes are exact in
/// `f32` in any order, and `clean` is the identity on `0..=255`), other depths through their
/// guide rows as `f32` ([`half_level_of_rows`]).
pub(super) fn half_level_of_codes(codes: &Codes) -> (Plane<f32>, (f64, f64)) {
    let (w, h, nc) = (codes.width(), codes.height(), codes.n_channels());
    let g = codes.guide_index();
    let CodeData::U8(v) = codes.data() else {
        return half_level_of_rows(codes);
    };
    let row = |y: usize| &v[y * w * nc..(y + 1) * w * nc];
    let count = |r: &[u8]| {
        r.iter()
            .skip(g)
            .step_by(nc)
            .fold((0u64, 0u64), |(lo, hi), &c| {
                (lo + (c <= 2) as u64, hi + (c >= 253) as u64)
            })
    };
    half_level_with(
        w,
        h,
        &|y, out| {
            let (a, b) = (row(2 * y), row(2 * y + 1));
            for (x, o) in out.iter_mut().enumerate() {
                let i = 2 * x * nc + g;
                let s = a[i] as u32 + a[i + nc] as u32 + b[i] as u32 + b[i + nc] as u32;
                *o = 0.25 * s as f32;
            }
            let (ca, cb) = (count(a), count(b));
            (ca.0 + cb.0, ca.1 + cb.1)
        },
        &|y| count(row(y)),
    )
}

/// [`half_level_of_codes`] from the guide channel's rows as `f32` (any bit depth).
pub(super) fn half_level_of_rows(codes: &Codes) -> (Plane<f32>, (f64, f64)) {
    let (w, h) = (codes.width(), codes.height());
    let g = codes.guide_index();
    let count = |row: &[f32]| {
        row.iter().fold((0u64, 0u64), |(lo, hi), &v| {
            let v = clean(v);
            (lo + (v <= 2.0) as u64, hi + (v >= 253.0) as u64)
        })
    };
    half_level_with(
        w,
        h,
        &|y, out| {
            let (mut a, mut b) = (vec![0.0f32; w], vec![0.0f32; w]);
            codes.row_into(g, 2 * y, &mut a);
            codes.row_into(g, 2 * y + 1, &mut b);
            for (x, o) in out.iter_mut().enumerate() {
                *o = 0.25
                    * (clean(a[2 * x])
                        + clean(a[2 * x + 1])
                        + clean(b[2 * x])
                        + clean(b[2 * x + 1]));
            }
            let (ca, cb) = (count(&a), count(&b));
            (ca.0 + cb.0, ca.1 + cb.1)
        },
        &|y| {
            let mut a = vec![0.0f32; w];
            codes.row_into(g, y, &mut a);
            count(&a)
        },
    )
}

/// Pixels clipped low and high (see [`clip_fractions`]).
type ClipCounts = (u64, u64);

/// The half level of a `w` x `h` plane and its clip fractions: `box_row(y, out)` writes
/// output row `y` (the 2 x 2 means of source rows `2y` and `2y + 1`) and returns those two
/// rows' (low, high) clip counts, `count_row(y)` counts source row `y` alone (the last row of
/// an odd height, or every row when there is no output row). Rows in parallel; integer
/// counts, so the same whatever the thread count.
pub(super) fn half_level_with(
    w: usize,
    h: usize,
    box_row: &(impl Fn(usize, &mut [f32]) -> ClipCounts + Sync),
    count_row: &(impl Fn(usize) -> ClipCounts + Sync),
) -> (Plane<f32>, (f64, f64)) {
    let (hw, hh) = (w / 2, h / 2);
    let mut l1 = Plane::<f32>::new(hw, hh);
    let add = |a: (u64, u64), b: (u64, u64)| (a.0 + b.0, a.1 + b.1);
    let (lo, hi) = if hh == 0 {
        (0..h).map(count_row).fold((0, 0), add)
    } else {
        l1.data_mut()
            .par_chunks_mut(hw.max(1))
            .enumerate()
            .map(|(y, out)| {
                let c = box_row(y, &mut out[..hw]);
                if y + 1 == hh && h % 2 == 1 {
                    add(c, count_row(h - 1))
                } else {
                    c
                }
            })
            .collect::<Vec<_>>()
            .into_iter()
            .fold((0, 0), add)
    };
    let n = (w * h).max(1) as f64;
    (l1, (lo as f64 / n, hi as f64 / n))
}
