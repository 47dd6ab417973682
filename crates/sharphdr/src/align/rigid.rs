//! Rigid transforms and warping.
//!
//! Convention (OpenCV's `getRotationMatrix2D`, y down): a scene point at pixel p of the
//! reference appears in the frame at `A (p - c) + c + (dx, dy)`, `c = ((w-1)/2, (h-1)/2)`,
//! `A = [[cos t, sin t], [-sin t, cos t]]`.

use super::Transform;
use crate::image::{CodeData, Codes, Image, Plane};
use rayon::prelude::*;

/// The affine map p -> `A (p - c) + c + (dx, dy)` of `t` for a `w` x `h` image, as
/// `(m00, m01, m02, m10, m11, m12)`: `x' = m00 x + m01 y + m02`, `y' = m10 x + m11 y + m12`.
pub fn matrix(t: &Transform, w: usize, h: usize) -> [f64; 6] {
    let (s, c) = t.theta_deg.to_radians().sin_cos();
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    [
        c,
        s,
        cx + t.dx - c * cx - s * cy,
        -s,
        c,
        cy + t.dy + s * cx - c * cy,
    ]
}

/// True when `t` is exactly the identity.
pub fn is_identity(t: &Transform) -> bool {
    t.dx == 0.0 && t.dy == 0.0 && t.theta_deg == 0.0
}

/// Samples `p` bilinearly at `(x, y)`; `None` outside `[0, w-1] x [0, h-1]` (a margin of
/// 1e-6 px absorbs rounding).
#[inline]
fn bilinear(p: &Plane<f32>, x: f64, y: f64) -> Option<f32> {
    const EPS: f64 = 1e-6;
    let (w, h) = (p.width(), p.height());
    if !(x >= -EPS && y >= -EPS && x <= w as f64 - 1.0 + EPS && y <= h as f64 - 1.0 + EPS) {
        return None;
    }
    let x = x.clamp(0.0, w as f64 - 1.0);
    let y = y.clamp(0.0, h as f64 - 1.0);
    let x0 = (x.floor() as usize).min(w.saturating_sub(2));
    let y0 = (y.floor() as usize).min(h.saturating_sub(2));
    let fx = (x - x0 as f64) as f32;
    let fy = (y - y0 as f64) as f32;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let d = p.data();
    let (a, b) = (d[y0 * w + x0], d[y0 * w + x1]);
    let (c, e) = (d[y1 * w + x0], d[y1 * w + x1]);
    // written so that fx = 0 (fy = 0) returns the left (top) value exactly
    let top = if fx == 0.0 { a } else { a + (b - a) * fx };
    let bot = if fx == 0.0 { c } else { c + (e - c) * fx };
    Some(if fy == 0.0 {
        top
    } else {
        top + (bot - top) * fy
    })
}

/// Resamples `img` (a frame) into the reference geometry: output pixel p takes the frame's
/// value at `A (p - c) + c + (dx, dy)` (bilinear). Returns the warped image and a validity mask
/// (1 where the sample came from inside the frame, 0 elsewhere; such pixels hold 0). The
/// identity returns `img` unchanged, bit for bit. Parallel over rows.
pub fn warp(img: &Image, t: &Transform) -> (Image, Plane<u8>) {
    let (w, h) = (img.width(), img.height());
    if is_identity(t) {
        return (img.clone(), Plane::filled(w, h, 1u8));
    }
    let src: Vec<&[f32]> = img.channels.iter().map(|p| p.data()).collect();
    let nc = src.len();
    warp_into(w, h, nc, t, 1, &|c, i| src[c][i])
}

/// [`warp`] of compact codes: the same values, bit for bit, as
/// `warp(&codes.to_image(), t)`, without the `f32` copy of the unwarped frame.
pub fn warp_codes(codes: &Codes, t: &Transform) -> (Image, Plane<u8>) {
    warp_sampled(codes, t, 1)
}

/// [`warp_codes`] on a grid of every `step`-th pixel: output pixel (x, y) of the
/// `ceil(w / step)` x `ceil(h / step)` result is the warped frame's pixel
/// `(step x, step y)`, with its validity. Point samples, not averages: each value is
/// exactly the one [`warp_codes`] gives at that pixel (a subsample for the response
/// recovery). `step` 0 is taken as 1.
pub fn warp_sampled(codes: &Codes, t: &Transform, step: usize) -> (Image, Plane<u8>) {
    let step = step.max(1);
    let (w, h, nc) = (codes.width(), codes.height(), codes.n_channels());
    if is_identity(t) {
        let (wd, hd) = (w.div_ceil(step), h.div_ceil(step));
        let chans = (0..nc)
            .map(|c| Plane::from_fn(wd, hd, |x, y| codes.get(c, x * step, y * step)))
            .collect();
        return (Image::from_planes(chans), Plane::filled(wd, hd, 1u8));
    }
    match codes.data() {
        CodeData::U8(v) => warp_into(w, h, nc, t, step, &|c, i| v[i * nc + c] as f32),
        CodeData::U16(v) => warp_into(w, h, nc, t, step, &|c, i| v[i * nc + c] as f32 / 257.0),
    }
}

/// The shared kernel of the full-frame warps: a `w` x `h` source read through
/// `get(channel, pixel index)`, sampled at every `step`-th output pixel.
fn warp_into<F: Fn(usize, usize) -> f32 + Sync>(
    w: usize,
    h: usize,
    nc: usize,
    t: &Transform,
    step: usize,
    get: &F,
) -> (Image, Plane<u8>) {
    let (wd, hd) = (w.div_ceil(step), h.div_ceil(step));
    let m = matrix(t, w, h);
    let mut mask = Plane::<u8>::new(wd, hd);
    let mut outs: Vec<Plane<f32>> = (0..nc).map(|_| Plane::new(wd, hd)).collect();
    // one pass over the pixels for the mask and every channel: rows in parallel, each row
    // writes its own slice of every output
    let mut rows: Vec<(&mut [u8], Vec<&mut [f32]>)> = {
        let mut chans: Vec<std::slice::ChunksMut<'_, f32>> = outs
            .iter_mut()
            .map(|p| p.data_mut().chunks_mut(wd.max(1)))
            .collect();
        mask.data_mut()
            .chunks_mut(wd.max(1))
            .map(|mrow| (mrow, chans.iter_mut().map(|c| c.next().unwrap()).collect()))
            .collect()
    };
    rows.par_iter_mut()
        .enumerate()
        .for_each(|(y, (mrow, crow))| {
            warp_row(w, h, &m, y * step, step, get, crow, mrow);
        });
    drop(rows);
    (Image { channels: outs }, mask)
}

/// One output row `y` of a warp with matrix `m` ([`matrix`]) of a `w` x `h` source read
/// through `get(channel, pixel index)`: output pixels `x = j * step` for `j` in
/// `0..mask.len()`, channel c into `outs[c][j]`, validity into `mask[j]` (outside: value 0,
/// mask 0). Every warp of this module computes its samples here, so they agree bit for bit.
#[allow(clippy::too_many_arguments)]
#[inline]
pub(crate) fn warp_row<F: Fn(usize, usize) -> f32, O: AsMut<[f32]>>(
    w: usize,
    h: usize,
    m: &[f64; 6],
    y: usize,
    step: usize,
    get: &F,
    outs: &mut [O],
    mask: &mut [u8],
) {
    let yf = y as f64;
    let (bx, by) = (m[1] * yf + m[2], m[4] * yf + m[5]);
    for j in 0..mask.len() {
        let xf = (j * step) as f64;
        let sx = m[0] * xf + bx;
        let sy = m[3] * xf + by;
        sample_into(w, h, sx, sy, get, outs, mask, j);
    }
}

/// [`warp_row`] (step 1) of 8-bit interleaved codes with `NC` channels: the same values and
/// mask, bit for bit, faster. The four neighbours of a sample are two pairs of adjacent
/// pixels (frames of at least 2 x 2: `x1 = x0 + 1`, `y1 = y0 + 1`), read as two slices;
/// the interpolation has no branches: the codes are non-negative, so a fraction of 0 adds
/// `+0` and leaves the value as the branches of [`warp_row`] do.
#[allow(clippy::too_many_arguments)]
pub(crate) fn warp_row_u8<const NC: usize>(
    w: usize,
    h: usize,
    m: &[f64; 6],
    y: usize,
    v: &[u8],
    mut outs: [&mut [f32]; NC],
    mask: &mut [u8],
) {
    if w < 2 || h < 2 {
        warp_row(w, h, m, y, 1, &|c, k| v[k * NC + c] as f32, &mut outs, mask);
        return;
    }
    let n = mask.len();
    for o in outs.iter_mut() {
        assert!(o.len() >= n, "output row shorter than the mask");
    }
    let rw = RowWarp::new(w, h, m, y);
    for (j, mj) in mask.iter_mut().enumerate() {
        if !rw.inside(j) {
            *mj = 0;
            for o in outs.iter_mut() {
                o[j] = 0.0;
            }
            continue;
        }
        *mj = 1;
        let z = rw.sample::<NC>(v, j);
        for (o, z) in outs.iter_mut().zip(z) {
            o[j] = z;
        }
    }
}

/// One output row of an 8-bit warp ([`warp_row_u8`]) of a `w` x `h` source (at least 2 x 2):
/// the row's constants, and the sample at one output pixel.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RowWarp {
    pub(crate) m0: f64,
    pub(crate) m3: f64,
    pub(crate) bx: f64,
    pub(crate) by: f64,
    pub(crate) wmax: f64,
    pub(crate) hmax: f64,
    pub(crate) w: usize,
    pub(crate) h: usize,
}

impl RowWarp {
    /// Row `y` of the warp with matrix `m` ([`matrix`]); `w`, `h` at least 2.
    #[inline]
    pub(crate) fn new(w: usize, h: usize, m: &[f64; 6], y: usize) -> RowWarp {
        // (sample converts positions through i32)
        assert!(
            w >= 2 && h >= 2 && w < i32::MAX as usize && h < i32::MAX as usize,
            "frame of {w}x{h}: expected 2 to 2^31 - 2 pixels a side"
        );
        let yf = y as f64;
        RowWarp {
            m0: m[0],
            m3: m[3],
            bx: m[1] * yf + m[2],
            by: m[4] * yf + m[5],
            wmax: w as f64 - 1.0,
            hmax: h as f64 - 1.0,
            w,
            h,
        }
    }

    /// Whether output pixel `j` samples inside the frame (margin 1e-6 px; as [`inside`]).
    #[inline(always)]
    pub(crate) fn inside(&self, j: usize) -> bool {
        const EPS: f64 = 1e-6;
        let xf = j as f64;
        let sx = self.m0 * xf + self.bx;
        let sy = self.m3 * xf + self.by;
        sx >= -EPS && sy >= -EPS && sx <= self.wmax + EPS && sy <= self.hmax + EPS
    }

    /// The bilinear sample of the `NC` interleaved channels of `v` at output pixel `j`, which
    /// must be [`RowWarp::inside`]. The four neighbours are two pairs of adjacent pixels
    /// (`x1 = x0 + 1`, `y1 = y0 + 1`), read as two slices; no branches: the codes are
    /// non-negative, so a fraction of 0 adds `+0` and leaves the value as [`warp_row`]'s
    /// branches do.
    #[inline(always)]
    pub(crate) fn sample<const NC: usize>(&self, v: &[u8], j: usize) -> [f32; NC] {
        let xf = j as f64;
        let sx = (self.m0 * xf + self.bx).clamp(0.0, self.wmax);
        let sy = (self.m3 * xf + self.by).clamp(0.0, self.hmax);
        // truncation is floor for non-negative values
        // (through i32: the same value for these non-negative, in-range positions, and a
        // cheaper conversion than to usize)
        let x0 = (sx as i32 as usize).min(self.w - 2);
        let y0 = (sy as i32 as usize).min(self.h - 2);
        let fx = (sx - x0 as f64) as f32;
        let fy = (sy - y0 as f64) as f32;
        let i0 = (y0 * self.w + x0) * NC;
        let top = &v[i0..i0 + 2 * NC];
        let i1 = i0 + self.w * NC;
        let bot = &v[i1..i1 + 2 * NC];
        let mut out = [0.0f32; NC];
        for (c, o) in out.iter_mut().enumerate() {
            let (a, b) = (top[c] as f32, top[NC + c] as f32);
            let (cc, e) = (bot[c] as f32, bot[NC + c] as f32);
            let t = a + (b - a) * fx;
            let u = cc + (e - cc) * fx;
            *o = t + (u - t) * fy;
        }
        out
    }

    /// [`RowWarp::sample`] of RGB.
    #[inline(always)]
    pub(crate) fn sample_rgb8(&self, v: &[u8], j: usize) -> [f32; 3] {
        self.sample::<3>(v, j)
    }
}

/// The bilinear sample of every channel at source position `(sx, sy)` into `outs[c][j]`, its
/// validity into `mask[j]` (outside `[0, w-1] x [0, h-1]`, with a margin of 1e-6 px: value 0,
/// mask 0): the kernel of every warp of this module.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn sample_into<F: Fn(usize, usize) -> f32, O: AsMut<[f32]>>(
    w: usize,
    h: usize,
    sx: f64,
    sy: f64,
    get: &F,
    outs: &mut [O],
    mask: &mut [u8],
    j: usize,
) {
    const EPS: f64 = 1e-6;
    let (wmax, hmax) = (w as f64 - 1.0, h as f64 - 1.0);
    if !(sx >= -EPS && sy >= -EPS && sx <= wmax + EPS && sy <= hmax + EPS) {
        mask[j] = 0;
        for o in outs.iter_mut() {
            o.as_mut()[j] = 0.0;
        }
        return;
    }
    let sx = sx.clamp(0.0, wmax);
    let sy = sy.clamp(0.0, hmax);
    // truncation is floor for non-negative values
    let x0 = (sx as usize).min(w.saturating_sub(2));
    let y0 = (sy as usize).min(h.saturating_sub(2));
    let fx = (sx - x0 as f64) as f32;
    let fy = (sy - y0 as f64) as f32;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let (i00, i01, i10, i11) = (y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1);
    mask[j] = 1;
    for (c, o) in outs.iter_mut().enumerate() {
        let (a, b, cc, e) = (get(c, i00), get(c, i01), get(c, i10), get(c, i11));
        // fx = 0 (fy = 0) returns the left (top) value exactly
        let top = if fx == 0.0 { a } else { a + (b - a) * fx };
        let bot = if fx == 0.0 { cc } else { cc + (e - cc) * fx };
        o.as_mut()[j] = if fy == 0.0 {
            top
        } else {
            top + (bot - top) * fy
        };
    }
}

/// Whether output pixel `(x, y)` of a warp with matrix `m` of a `w` x `h` source samples
/// inside the frame: the validity [`warp_row`] gives it, bit for bit.
#[inline]
#[cfg(test)]
pub(crate) fn inside(w: usize, h: usize, m: &[f64; 6], x: usize, y: usize) -> bool {
    const EPS: f64 = 1e-6;
    let (wmax, hmax) = (w as f64 - 1.0, h as f64 - 1.0);
    let yf = y as f64;
    let (bx, by) = (m[1] * yf + m[2], m[4] * yf + m[5]);
    let xf = x as f64;
    let sx = m[0] * xf + bx;
    let sy = m[3] * xf + by;
    sx >= -EPS && sy >= -EPS && sx <= wmax + EPS && sy <= hmax + EPS
}

/// The output pixels `lo..hi` of row `y` that [`inside`] accepts (`lo >= hi`: none). The
/// source position is monotonic along a row (a product by a constant, then a sum with a
/// constant, both rounded monotonically), so each of the four bounds holds on a half-line and
/// their intersection is one interval: found by bisection, the same set as testing every pixel.
pub(crate) fn inside_span(w: usize, h: usize, m: &[f64; 6], y: usize) -> (usize, usize) {
    const EPS: f64 = 1e-6;
    let (wmax, hmax) = (w as f64 - 1.0, h as f64 - 1.0);
    let yf = y as f64;
    let (bx, by) = (m[1] * yf + m[2], m[4] * yf + m[5]);
    let sx = |x: usize| m[0] * x as f64 + bx;
    let sy = |x: usize| m[3] * x as f64 + by;
    let conds: [&dyn Fn(usize) -> bool; 4] = [
        &|x| sx(x) >= -EPS,
        &|x| sy(x) >= -EPS,
        &|x| sx(x) <= wmax + EPS,
        &|x| sy(x) <= hmax + EPS,
    ];
    let (mut lo, mut hi) = (0usize, w);
    for c in conds {
        if w == 0 {
            break;
        }
        let (a, b) = (c(0), c(w - 1));
        let span = if a == b {
            (0, if a { w } else { 0 })
        } else {
            // the condition changes once along the row: bisect for the first x where it
            // differs from c(0); true before it is (0, r), false before it is (r, w)
            let (mut l, mut r) = (0, w - 1);
            while r - l > 1 {
                let mid = l + (r - l) / 2;
                if c(mid) == a {
                    l = mid
                } else {
                    r = mid
                }
            }
            if a {
                (0, r)
            } else {
                (r, w)
            }
        };
        lo = lo.max(span.0);
        hi = hi.min(span.1);
    }
    (lo, hi.max(lo))
}

/// The value of one channel at output pixel `(x, y)` of a warp with matrix `m` of a `w` x `h`
/// source read through `get(pixel index)`: exactly the value [`warp_row`] gives there;
/// `None` outside the frame (where the warp writes 0 with mask 0).
#[inline]
pub(crate) fn warp_pixel<F: Fn(usize) -> f32>(
    w: usize,
    h: usize,
    m: &[f64; 6],
    x: usize,
    y: usize,
    get: &F,
) -> Option<f32> {
    let mut out = [[0.0f32; 1]];
    let mut mask = [0u8; 1];
    // one output pixel: a row of length 1 whose pixel 0 sits at x (step x, y offset kept)
    let yf = y as f64;
    let (bx, by) = (m[1] * yf + m[2], m[4] * yf + m[5]);
    let xf = x as f64;
    let (sx, sy) = (m[0] * xf + bx, m[3] * xf + by);
    sample_into(w, h, sx, sy, &|_, k| get(k), &mut out, &mut mask, 0);
    (mask[0] == 1).then_some(out[0][0])
}

/// Channel `c` of the compact frame `codes` (`w` x `h`) at pixel index `idx` of the reference
/// geometry, under the warp matrix `m` (`None`: the identity, read directly): the value
/// [`warp_codes`] gives there; `None` outside the frame.
#[inline]
pub(crate) fn warped_code(
    codes: &Codes,
    m: Option<&[f64; 6]>,
    w: usize,
    h: usize,
    idx: usize,
    c: usize,
) -> Option<f32> {
    let nc = codes.n_channels();
    match m {
        None => Some(codes.at(idx * nc + c)),
        Some(m) => warp_pixel(w, h, m, idx % w, idx / w, &|k| codes.at(k * nc + c)),
    }
}

/// Warps one plane (bilinear), NaN where the sample falls outside. Used by the estimator.
pub fn warp_plane_nan(p: &Plane<f32>, t: &Transform) -> Plane<f32> {
    let (w, h) = (p.width(), p.height());
    let m = matrix(t, w, h);
    let mut out = Plane::<f32>::new(w, h);
    out.data_mut()
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            for (x, v) in row.iter_mut().enumerate() {
                let (xf, yf) = (x as f64, y as f64);
                let sx = m[0] * xf + m[1] * yf + m[2];
                let sy = m[3] * xf + m[4] * yf + m[5];
                *v = bilinear(p, sx, sy).unwrap_or(f32::NAN);
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The per-pixel kernels agree with the row warp: [`inside`], [`inside_span`] and
    /// [`warp_pixel`] give its mask and values, bit for bit.
    #[test]
    fn pixel_kernels_match_the_row_warp() {
        let (w, h) = (57, 43);
        let u8s: Vec<u8> = (0..w * h * 3)
            .map(|i| ((i * 37 + i / 7) % 256) as u8)
            .collect();
        let codes = Codes::new(w, h, 3, CodeData::U8(u8s));
        for t in [
            Transform {
                dx: 2.5,
                dy: -4.25,
                theta_deg: 1.7,
            },
            Transform {
                dx: -30.0,
                dy: 7.125,
                theta_deg: -9.0,
            },
            Transform {
                dx: 0.0,
                dy: 100.0,
                theta_deg: 0.0,
            },
        ] {
            let (img, mask) = warp_codes(&codes, &t);
            let m = matrix(&t, w, h);
            for y in 0..h {
                let (lo, hi) = inside_span(w, h, &m, y);
                for x in 0..w {
                    let ok = mask.get(x, y) == 1;
                    assert_eq!(inside(w, h, &m, x, y), ok);
                    assert_eq!((lo..hi).contains(&x), ok, "{x},{y}");
                    for c in 0..3 {
                        let v = warp_pixel(w, h, &m, x, y, &|k| codes.at(k * 3 + c));
                        assert_eq!(v.is_some(), ok);
                        if let Some(v) = v {
                            assert_eq!(v.to_bits(), img.channels[c].get(x, y).to_bits());
                        }
                    }
                }
            }
        }
    }

    /// The 8-bit row warp is the generic one, bit for bit (RGB and grey, shifts, rotations,
    /// integer positions where the fractions are 0, tiny frames).
    #[test]
    fn u8_row_warp_matches_the_generic_one() {
        for (w, h) in [(57usize, 43usize), (1, 5), (2, 2)] {
            for nc in [1usize, 3] {
                let v: Vec<u8> = (0..w * h * nc)
                    .map(|i| ((i * 37 + i / 7) % 256) as u8)
                    .collect();
                for t in [
                    Transform {
                        dx: 2.5,
                        dy: -4.25,
                        theta_deg: 1.7,
                    },
                    Transform {
                        dx: -3.0,
                        dy: 2.0,
                        theta_deg: 0.0,
                    },
                    Transform {
                        dx: 0.5,
                        dy: 0.0,
                        theta_deg: -0.3,
                    },
                ] {
                    let m = matrix(&t, w, h);
                    for y in 0..h {
                        let mut a = vec![vec![7.0f32; w]; nc];
                        let mut b = vec![vec![9.0f32; w]; nc];
                        let (mut ma, mut mb) = (vec![5u8; w], vec![6u8; w]);
                        let mut ar: Vec<&mut [f32]> = a.iter_mut().map(|r| &mut r[..]).collect();
                        warp_row(
                            w,
                            h,
                            &m,
                            y,
                            1,
                            &|c, k| v[k * nc + c] as f32,
                            &mut ar,
                            &mut ma,
                        );
                        let mut it = b.iter_mut().map(|r| &mut r[..]);
                        if nc == 3 {
                            let br = std::array::from_fn(|_| it.next().unwrap());
                            warp_row_u8::<3>(w, h, &m, y, &v, br, &mut mb);
                        } else {
                            let br = std::array::from_fn(|_| it.next().unwrap());
                            warp_row_u8::<1>(w, h, &m, y, &v, br, &mut mb);
                        }
                        assert_eq!(ma, mb);
                        for (ra, rb) in a.iter().zip(&b) {
                            let ba: Vec<u32> = ra.iter().map(|x| x.to_bits()).collect();
                            let bb: Vec<u32> = rb.iter().map(|x| x.to_bits()).collect();
                            assert_eq!(ba, bb, "{w}x{h} {nc} {t:?} row {y}");
                        }
                    }
                }
            }
        }
    }

    /// The warp of compact codes is the warp of their `f32` form, bit for bit (8- and 16-bit,
    /// identity included), and leaves 0 with mask 0 outside.
    #[test]
    fn warp_codes_matches_warp_of_f32_codes() {
        let (w, h) = (33, 21);
        let u8s: Vec<u8> = (0..w * h * 3).map(|i| ((i * 37) % 256) as u8).collect();
        let u16s: Vec<u16> = (0..w * h).map(|i| ((i * 7919) % 65536) as u16).collect();
        let codes = [
            Codes::new(w, h, 3, CodeData::U8(u8s)),
            Codes::new(w, h, 1, CodeData::U16(u16s)),
        ];
        for c in &codes {
            for t in [
                Transform::default(),
                Transform {
                    dx: 2.5,
                    dy: -4.25,
                    theta_deg: 1.7,
                },
            ] {
                let (a, am) = warp(&c.to_image(), &t);
                let (b, bm) = warp_codes(c, &t);
                assert_eq!(am, bm);
                for (pa, pb) in a.channels.iter().zip(&b.channels) {
                    let ba: Vec<u32> = pa.data().iter().map(|v| v.to_bits()).collect();
                    let bb: Vec<u32> = pb.data().iter().map(|v| v.to_bits()).collect();
                    assert_eq!(ba, bb);
                }
                if !is_identity(&t) {
                    let outside = bm.data().iter().filter(|&&m| m == 0).count();
                    assert!(outside > 0);
                    for (i, &m) in bm.data().iter().enumerate() {
                        if m == 0 {
                            assert!(b.channels.iter().all(|p| p.data()[i] == 0.0));
                        }
                    }
                } else {
                    assert_eq!(b, c.to_image());
                }
            }
        }
    }
}
