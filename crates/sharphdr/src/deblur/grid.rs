//! Small operations on row-major grids shared by the solves: box means, forward differences,
//! erosion, windowed extremes, transposes, circular rolls and relative changes.

use super::Kernel;
use crate::image::Plane;
use rayon::prelude::*;

/// Box mean with radius `r` on a `w x h` grid (circular), separable: a running sum along each
/// row, then one down the columns (all columns at once, a row at a time).
pub(super) fn box_blur(v: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    if r == 0 {
        return v.to_vec();
    }
    let n = (2 * r + 1) as f32;
    // the circular index `k - r` (mod len) of window position k
    let wrap = |k: usize, len: usize| (k + len - r % len) % len;
    let mut tmp = vec![0.0f32; w * h];
    // the columns entering and leaving the window at each x, and the rows at each y
    let (enter_x, leave_x): (Vec<usize>, Vec<usize>) =
        (0..w).map(|x| ((x + r + 1) % w, wrap(x, w))).unzip();
    tmp.par_chunks_mut(w)
        .zip(v.par_chunks(w))
        .for_each(|(out, row)| {
            let mut s: f32 = (0..=2 * r).map(|k| row[wrap(k, w)]).sum();
            for x in 0..w {
                out[x] = s / n;
                s += row[enter_x[x]] - row[leave_x[x]];
            }
        });
    let mut out = vec![0.0f32; w * h];
    // per column, the same running sum in the same order as one column at a time
    let mut s: Vec<f32> = (0..w)
        .map(|x| (0..=2 * r).map(|k| tmp[wrap(k, h) * w + x]).sum())
        .collect();
    for y in 0..h {
        let (enter, leave) = ((y + r + 1) % h, wrap(y, h));
        let o = &mut out[y * w..(y + 1) * w];
        let (te, tl) = (&tmp[enter * w..][..w], &tmp[leave * w..][..w]);
        for x in 0..w {
            o[x] = s[x] / n;
            s[x] += te[x] - tl[x];
        }
    }
    out
}

/// Forward differences (x, y) on a `w x h` grid; a difference is kept (weight 1) only where
/// both pixels have `valid > 0`.
pub(super) fn gradients(
    v: &[f32],
    valid: &[f32],
    w: usize,
    h: usize,
) -> ([Vec<f32>; 2], [Vec<f32>; 2]) {
    let mut gx = vec![0.0f32; w * h];
    let mut gy = vec![0.0f32; w * h];
    let mut mx = vec![0.0f32; w * h];
    let mut my = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x + 1 < w {
                gx[i] = v[i + 1] - v[i];
                mx[i] = (valid[i] > 0.0 && valid[i + 1] > 0.0) as u8 as f32;
            }
            if y + 1 < h {
                gy[i] = v[i + w] - v[i];
                my[i] = (valid[i] > 0.0 && valid[i + w] > 0.0) as u8 as f32;
            }
        }
    }
    ([gx, gy], [mx, my])
}

/// 1 where every pixel within `r` (square) has `valid > 0`.
pub(super) fn erode(valid: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let inv: Vec<f32> = valid.iter().map(|&v| (v <= 0.0) as u8 as f32).collect();
    let b = box_blur(&inv, w, h, r);
    b.iter().map(|&v| (v < 1e-4) as u8 as f32).collect()
}

/// The minimum and the maximum of `p` over the `(2r+1)^2` window around each pixel (clamped
/// at the borders: only pixels inside count), row-major `w * h` each. Separable, each pass
/// the van Herk / Gil-Werman running extreme (three comparisons per pixel whatever `r`), rows
/// in parallel; the column pass runs on the transpose. NaNs are ignored as by `f32::min`.
pub(crate) fn window_extremes(p: &Plane<f32>, r: usize) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (p.width(), p.height());
    let lo = extreme_rows(p.data(), h, w, r, f32::min, f32::INFINITY);
    let hi = extreme_rows(p.data(), h, w, r, f32::max, f32::NEG_INFINITY);
    let (lo_t, hi_t) = (transpose(&lo, w, h), transpose(&hi, w, h));
    let lo = transpose(&extreme_rows(&lo_t, w, h, r, f32::min, f32::INFINITY), h, w);
    let hi = transpose(
        &extreme_rows(&hi_t, w, h, r, f32::max, f32::NEG_INFINITY),
        h,
        w,
    );
    (lo, hi)
}

/// [`running_extreme`] over each of the `n` rows of length `len` of `src`, rows in parallel.
/// Generic in `pick` so that the comparison is inlined (a function pointer is not).
pub(super) fn extreme_rows<F: Fn(f32, f32) -> f32 + Copy + Sync>(
    src: &[f32],
    n: usize,
    len: usize,
    r: usize,
    pick: F,
    id: f32,
) -> Vec<f32> {
    let mut out = vec![0.0f32; src.len()];
    out.par_chunks_mut(len.max(1))
        .zip(src.par_chunks(len.max(1)))
        .for_each_init(
            || {
                (
                    vec![0.0f32; len + 2 * r],
                    vec![0.0f32; len + 2 * r],
                    vec![0.0f32; len + 2 * r],
                )
            },
            |(pad, g, hs), (o, s)| running_extreme(s, o, r, pick, id, pad, g, hs),
        );
    debug_assert_eq!(out.len(), n * len);
    out
}

/// `out[i] = pick` of `s[i - r ..= i + r]` (clipped to the slice), by van Herk / Gil-Werman:
/// block-wise prefix and suffix extremes of the slice padded with `id` (the identity of
/// `pick`) by `r` on both sides. `pad`, `g`, `hs`: scratch of `s.len() + 2r`.
#[allow(clippy::too_many_arguments)]
pub(super) fn running_extreme<F: Fn(f32, f32) -> f32>(
    s: &[f32],
    out: &mut [f32],
    r: usize,
    pick: F,
    id: f32,
    pad: &mut [f32],
    g: &mut [f32],
    hs: &mut [f32],
) {
    let n = s.len();
    let m = n + 2 * r;
    let k = 2 * r + 1;
    pad[..r].fill(id);
    pad[r..r + n].copy_from_slice(s);
    pad[r + n..m].fill(id);
    for b in (0..m).step_by(k) {
        let e = (b + k).min(m);
        g[b] = pad[b];
        for i in b + 1..e {
            g[i] = pick(g[i - 1], pad[i]);
        }
        hs[e - 1] = pad[e - 1];
        for i in (b..e - 1).rev() {
            hs[i] = pick(hs[i + 1], pad[i]);
        }
    }
    for (i, o) in out.iter_mut().enumerate() {
        // window pad[i .. i + k]
        *o = pick(hs[i], g[i + k - 1]);
    }
}

/// The transpose of a row-major `w x h` grid (`h x w` out), in 32 x 32 tiles, tile rows in
/// parallel.
pub(super) fn transpose(v: &[f32], w: usize, h: usize) -> Vec<f32> {
    const T: usize = 32;
    let mut out = vec![0.0f32; w * h];
    // output rows (source columns) in bands of T, one task each
    out.par_chunks_mut((T * h).max(1))
        .enumerate()
        .for_each(|(bx, band)| {
            let x0 = bx * T;
            let x1 = (x0 + T).min(w);
            for y0 in (0..h).step_by(T) {
                let y1 = (y0 + T).min(h);
                for x in x0..x1 {
                    let row = &mut band[(x - x0) * h..(x - x0 + 1) * h];
                    for y in y0..y1 {
                        row[y] = v[y * w + x];
                    }
                }
            }
        });
    out
}

/// Moves every kernel and the grid image `e` (`gw x gh`) together so that the kernel-space
/// point `offset` (pixels from the kernels' centre) comes to the centre, to the nearest whole
/// pixel: each kernel shifted by s = -round(offset) and `e` by -s, so that K' * E' = K * E.
pub(super) fn move_together(
    kernels: &mut [Kernel],
    e: &mut Vec<f32>,
    gw: usize,
    gh: usize,
    offset: (f64, f64),
) {
    let (sx, sy) = (-offset.0.round() as isize, -offset.1.round() as isize);
    if sx != 0 || sy != 0 {
        for k in kernels.iter_mut() {
            *k = k.shifted(sx, sy);
        }
        *e = roll(e, gw, gh, -sx, -sy);
    }
}

/// Rolls a grid image by an integer shift (circular).
pub(super) fn roll(v: &[f32], w: usize, h: usize, dx: isize, dy: isize) -> Vec<f32> {
    let mut out = vec![0.0; v.len()];
    for y in 0..h {
        let ty = (y as isize + dy).rem_euclid(h as isize) as usize;
        for x in 0..w {
            let tx = (x as isize + dx).rem_euclid(w as isize) as usize;
            out[ty * w + tx] = v[y * w + x];
        }
    }
    out
}

pub(super) fn rel_change(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let den: f64 = a.iter().map(|&x| (x as f64).powi(2)).sum();
    (num / den.max(1e-300)).sqrt()
}

/// [`rel_change`] over the pixels where `mask > 0`.
pub(super) fn rel_change_where(a: &[f32], b: &[f32], mask: &[f32]) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for ((&x, &y), &m) in a.iter().zip(b).zip(mask) {
        if m > 0.0 {
            num += ((x - y) as f64).powi(2);
            den += (x as f64).powi(2);
        }
    }
    (num / den.max(1e-300)).sqrt()
}

pub(super) fn kernel_rel_change(a: &Kernel, b: &Kernel) -> f64 {
    let rms: f64 =
        (a.data().iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / a.data().len() as f64).sqrt();
    a.rms_difference(b) / rms.max(1e-300)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Plane;

    /// The box mean one column at a time (the earlier implementation): the row-at-a-time
    /// column pass must give the same bits, and both the circular mean of the definition.
    fn box_blur_by_columns(v: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
        let n = (2 * r + 1) as f32;
        let mut tmp = vec![0.0f32; w * h];
        for y in 0..h {
            let row = &v[y * w..(y + 1) * w];
            let mut s: f32 = (0..=2 * r).map(|k| row[(k + w - r % w) % w]).sum();
            for x in 0..w {
                tmp[y * w + x] = s / n;
                s += row[(x + r + 1) % w] - row[(x + w - r % w) % w];
            }
        }
        let mut out = vec![0.0f32; w * h];
        for x in 0..w {
            let mut s: f32 = (0..=2 * r)
                .map(|k| tmp[((k + h - r % h) % h) * w + x])
                .sum();
            for y in 0..h {
                out[y * w + x] = s / n;
                s += tmp[((y + r + 1) % h) * w + x] - tmp[((y + h - r % h) % h) * w + x];
            }
        }
        out
    }

    #[test]
    fn box_blur_matches_the_column_pass_and_the_definition() {
        let mut state = 3u64;
        for (w, h) in [(37usize, 23usize), (5, 9), (64, 1), (1, 17)] {
            let v: Vec<f32> = (0..w * h)
                .map(|_| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    ((state >> 40) as f32 / (1u64 << 24) as f32) - 0.3
                })
                .collect();
            for r in [1usize, 2, 4, 11, 30] {
                let got = box_blur(&v, w, h, r);
                let old = box_blur_by_columns(&v, w, h, r);
                assert!(
                    got.iter()
                        .zip(&old)
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{w}x{h} r {r}: not the same bits"
                );
                let n = (2 * r + 1) as f64;
                for y in 0..h {
                    for x in 0..w {
                        let mut m = 0.0f64;
                        for dy in -(r as isize)..=r as isize {
                            for dx in -(r as isize)..=r as isize {
                                let xx = (x as isize + dx).rem_euclid(w as isize) as usize;
                                let yy = (y as isize + dy).rem_euclid(h as isize) as usize;
                                m += v[yy * w + xx] as f64;
                            }
                        }
                        let m = m / (n * n);
                        // f32 running sums over up to 61 x 61 values of magnitude < 1
                        assert!((got[y * w + x] as f64 - m).abs() < 1e-4, "{w}x{h} r {r}");
                    }
                }
            }
        }
    }

    #[test]
    fn window_extremes_match_the_naive_windows() {
        let (w, h) = (37usize, 23usize);
        let mut state = 7u64;
        let p = Plane::from_fn(w, h, |_, _| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32
        });
        for r in [0usize, 1, 3, 15, 40] {
            let (lo, hi) = window_extremes(&p, r);
            for y in 0..h {
                for x in 0..w {
                    let (mut a, mut b) = (f32::INFINITY, f32::NEG_INFINITY);
                    for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                        for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                            a = a.min(p.get(xx, yy));
                            b = b.max(p.get(xx, yy));
                        }
                    }
                    assert_eq!(
                        (lo[y * w + x], hi[y * w + x]),
                        (a, b),
                        "r {r} at ({x}, {y})"
                    );
                }
            }
        }
    }
}
