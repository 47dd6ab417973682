//! Sub-pixel refinement of a rigid motion: Gauss-Newton (forward-additive Lucas-Kanade) on
//! smoothed, histogram-matched planes, clipped pixels masked in both frames.
//!
//! The moving plane is first mapped onto the reference's code scale by matching histograms
//! (exposure invariance: the comparagram of two exposures through one monotonic response is
//! monotonic), then both are smoothed by a Gaussian (the frames carry different blur; at scales
//! above the blur, a centred kernel acts like the identity). The cost is the sum of squared
//! differences over pixels valid in both frames; the reduction uses fixed row chunks, so the
//! result does not depend on the number of threads.

use super::Transform;
use crate::image::Plane;
use rayon::prelude::*;

/// Rows per reduction chunk (fixed for determinism).
const CHUNK_ROWS: usize = 16;
/// Residuals (in codes of the reference) beyond this get Huber weights.
const HUBER_CODES: f64 = 6.0;
/// Codes at or below this count as clipped (black) in the refinement (JPEG ringing and noise
/// spread a clipped region by a few codes).
pub const CLIP_LOW: f32 = 3.0;
/// Codes at or above this count as clipped (white) in the refinement.
pub const CLIP_HIGH: f32 = 252.0;

/// A 256-entry lookup table mapping codes of `moving` onto the code scale of `reference` by
/// histogram (CDF) matching. Values are linearly interpolated between integer codes.
pub fn histogram_lut(reference: &Plane<f32>, moving: &Plane<f32>) -> [f32; 256] {
    let hist = |p: &Plane<f32>| {
        let mut h = [0f64; 256];
        for &v in p.data() {
            if v.is_finite() {
                h[v.round().clamp(0.0, 255.0) as usize] += 1.0;
            }
        }
        let n: f64 = h.iter().sum::<f64>().max(1.0);
        // CDF at each bin's centre
        let mut acc = 0.0;
        let mut c = [0f64; 256];
        for i in 0..256 {
            c[i] = (acc + 0.5 * h[i]) / n;
            acc += h[i];
        }
        (h, c)
    };
    let (hr, cr) = hist(reference);
    let (_, cm) = hist(moving);
    // reference bins that hold pixels, with their CDF; the inverse CDF interpolates them
    let pts: Vec<(f64, f64)> = (0..256)
        .filter(|&i| hr[i] > 0.0)
        .map(|i| (cr[i], i as f64))
        .collect();
    let mut lut = [0f32; 256];
    for i in 0..256 {
        let q = cm[i];
        let v = if pts.is_empty() {
            i as f64
        } else if q <= pts[0].0 {
            pts[0].1
        } else if q >= pts[pts.len() - 1].0 {
            pts[pts.len() - 1].1
        } else {
            let k = pts.partition_point(|p| p.0 < q);
            let (a, b) = (pts[k - 1], pts[k]);
            let f = if b.0 > a.0 {
                (q - a.0) / (b.0 - a.0)
            } else {
                0.0
            };
            a.1 + f * (b.1 - a.1)
        };
        lut[i] = v as f32;
    }
    lut
}

/// Applies a 256-entry table with linear interpolation.
pub fn apply_lut(p: &Plane<f32>, lut: &[f32; 256]) -> Plane<f32> {
    p.map(|v| {
        let v = v.clamp(0.0, 255.0);
        let i = (v.floor() as usize).min(254);
        let f = v - i as f32;
        lut[i] + (lut[i + 1] - lut[i]) * f
    })
}

/// Separable Gaussian blur with standard deviation `sigma` pixels (edges clamped); `sigma <= 0`
/// returns a copy.
pub fn gaussian(p: &Plane<f32>, sigma: f64) -> Plane<f32> {
    if sigma <= 0.0 {
        return p.clone();
    }
    let r = (3.0 * sigma).ceil() as i64;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    let (w, h) = (p.width(), p.height());
    let mut tmp = Plane::<f32>::new(w, h);
    tmp.data_mut()
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let src = p.row(y);
            for (x, o) in row.iter_mut().enumerate() {
                let mut a = 0f32;
                for (j, &kv) in k.iter().enumerate() {
                    let xx = (x as i64 + j as i64 - r).clamp(0, w as i64 - 1) as usize;
                    a += kv * src[xx];
                }
                *o = a;
            }
        });
    let mut out = Plane::<f32>::new(w, h);
    out.data_mut()
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            for (j, &kv) in k.iter().enumerate() {
                let yy = (y as i64 + j as i64 - r).clamp(0, h as i64 - 1) as usize;
                let src = tmp.row(yy);
                for (o, &s) in row.iter_mut().zip(src) {
                    *o += kv * s;
                }
            }
        });
    out
}

/// Central-difference gradients (one-sided at the borders).
fn gradients(p: &Plane<f32>) -> (Plane<f32>, Plane<f32>) {
    let (w, h) = (p.width(), p.height());
    let gx = Plane::from_fn(w, h, |x, y| {
        let (a, b) = (x.saturating_sub(1), (x + 1).min(w - 1));
        (p.get(b, y) - p.get(a, y)) / (b - a).max(1) as f32
    });
    let gy = Plane::from_fn(w, h, |x, y| {
        let (a, b) = (y.saturating_sub(1), (y + 1).min(h - 1));
        (p.get(x, b) - p.get(x, a)) / (b - a).max(1) as f32
    });
    (gx, gy)
}

/// Bilinear sample without bounds checks beyond clamping (callers check the range).
#[inline]
fn sample(p: &Plane<f32>, x: f64, y: f64) -> f32 {
    let (w, h) = (p.width(), p.height());
    let x0 = (x.floor().max(0.0) as usize).min(w - 2);
    let y0 = (y.floor().max(0.0) as usize).min(h - 2);
    let fx = (x - x0 as f64) as f32;
    let fy = (y - y0 as f64) as f32;
    let d = p.data();
    let i = y0 * w + x0;
    let top = d[i] + (d[i + 1] - d[i]) * fx;
    let bot = d[i + w] + (d[i + w + 1] - d[i + w]) * fx;
    top + (bot - top) * fy
}

/// A pixel takes part in the refinement where both smoothed usability masks reach this.
pub const FULLY_USABLE: f32 = 0.999;

/// The fraction of the pixels sampled at `stride` (every `stride`-th row and column, as
/// [`Level::refine`] samples) where the smoothed reference mask `ref_valid` reaches
/// [`FULLY_USABLE`]: an upper bound of the fraction that [`Level::refine`] reports, which
/// counts only such pixels among the same sampled ones.
pub fn usable_bound(ref_valid: &Plane<f32>, stride: usize) -> f64 {
    let stride = stride.max(1);
    let (w, h) = (ref_valid.width(), ref_valid.height());
    let sampled = w.div_ceil(stride) * h.div_ceil(stride);
    let n = (0..h)
        .step_by(stride)
        .map(|y| {
            ref_valid
                .row(y)
                .iter()
                .step_by(stride)
                .filter(|&&v| v >= FULLY_USABLE)
                .count()
        })
        .sum::<usize>();
    n as f64 / sampled.max(1) as f64
}

/// One level of the refinement: planes at this level and where the full-resolution centre
/// lies in its coordinates.
pub struct Level {
    /// Smoothed reference.
    pub reference: Plane<f32>,
    /// 1 where the reference is usable (not clipped, after smoothing), else less.
    pub ref_valid: Plane<f32>,
    /// Smoothed, histogram-matched moving plane.
    pub moving: Plane<f32>,
    /// Its gradients.
    pub mgx: Plane<f32>,
    /// Its gradients.
    pub mgy: Plane<f32>,
    /// 1 where the moving plane is usable.
    pub mov_valid: Plane<f32>,
    /// Downsampling factor of this level (1, 2, 4...).
    pub scale: f64,
    /// Full-resolution image centre in this level's pixel coordinates.
    pub centre: (f64, f64),
    /// Pixels this close to a border are ignored (smoothing support).
    pub margin: f64,
}

impl Level {
    /// Prepares one level from code planes (already downsampled by `scale`) and usability masks
    /// (1 unclipped, 0 clipped, box-averaged), smoothing by `sigma` level pixels.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        reference: &Plane<f32>,
        ref_valid: &Plane<f32>,
        moving_matched: &Plane<f32>,
        mov_valid: &Plane<f32>,
        scale: f64,
        full_size: (usize, usize),
        sigma: f64,
    ) -> Level {
        Level::from_smoothed_reference(
            gaussian(reference, sigma),
            gaussian(ref_valid, sigma),
            moving_matched,
            mov_valid,
            scale,
            full_size,
            sigma,
        )
    }

    /// As [`Level::new`], with the reference plane and its mask already smoothed by `sigma`
    /// (a reference shared by several frames is smoothed once).
    pub fn from_smoothed_reference(
        reference: Plane<f32>,
        ref_valid: Plane<f32>,
        moving_matched: &Plane<f32>,
        mov_valid: &Plane<f32>,
        scale: f64,
        full_size: (usize, usize),
        sigma: f64,
    ) -> Level {
        let moving = gaussian(moving_matched, sigma);
        let (mgx, mgy) = gradients(&moving);
        let half = (scale - 1.0) / 2.0;
        let centre = (
            ((full_size.0 as f64 - 1.0) / 2.0 - half) / scale,
            ((full_size.1 as f64 - 1.0) / 2.0 - half) / scale,
        );
        Level {
            reference,
            ref_valid,
            moving,
            mgx,
            mgy,
            mov_valid: gaussian(mov_valid, sigma),
            scale,
            centre,
            margin: (2.0 * sigma).ceil() + 1.0,
        }
    }

    /// Gauss-Newton iterations from `t` (full-resolution units). Returns the refined motion and
    /// the fraction of the sampled pixels that took part in the last iteration (usable in both
    /// planes), or `None` when too few pixels are usable or the system is singular.
    ///
    /// Every `stride`-th row and column of the reference takes part (1: all).
    pub fn refine(&self, t: Transform, max_iter: usize, stride: usize) -> Option<(Transform, f64)> {
        let stride = stride.max(1);
        let (w, h) = (self.reference.width(), self.reference.height());
        if w < 8 || h < 8 {
            return None;
        }
        let mut p = [t.dx / self.scale, t.dy / self.scale, t.theta_deg];
        let sampled = (w.div_ceil(stride) * h.div_ceil(stride)) as f64;
        let mut used = 0.0;
        for _ in 0..max_iter {
            let (s, c) = p[2].to_radians().sin_cos();
            let (cx, cy) = self.centre;
            let (lo_x, hi_x) = (self.margin, w as f64 - 1.0 - self.margin);
            let (lo_y, hi_y) = (self.margin, h as f64 - 1.0 - self.margin);
            let deg = std::f64::consts::PI / 180.0;
            let chunks: Vec<[f64; 10]> = (0..h.div_ceil(CHUNK_ROWS))
                .into_par_iter()
                .map(|ci| {
                    let mut acc = [0f64; 10];
                    for y in (ci * CHUNK_ROWS..((ci + 1) * CHUNK_ROWS).min(h)).step_by(stride) {
                        let yf = y as f64;
                        if yf < lo_y || yf > hi_y {
                            continue;
                        }
                        for x in (0..w).step_by(stride) {
                            let xf = x as f64;
                            if xf < lo_x || xf > hi_x || self.ref_valid.get(x, y) < FULLY_USABLE {
                                continue;
                            }
                            let (qx, qy) = (xf - cx, yf - cy);
                            let sx = c * qx + s * qy + cx + p[0];
                            let sy = -s * qx + c * qy + cy + p[1];
                            if sx < lo_x || sx > hi_x || sy < lo_y || sy > hi_y {
                                continue;
                            }
                            if sample(&self.mov_valid, sx, sy) < FULLY_USABLE {
                                continue;
                            }
                            let r =
                                (sample(&self.moving, sx, sy) - self.reference.get(x, y)) as f64;
                            let gx = sample(&self.mgx, sx, sy) as f64;
                            let gy = sample(&self.mgy, sx, sy) as f64;
                            // d/dtheta of A (p - c): [[-s, c], [-c, -s]] (p - c), per degree
                            let jt = deg * (gx * (-s * qx + c * qy) + gy * (-c * qx - s * qy));
                            // Huber weight: residuals beyond HUBER_CODES (occlusions, clipping
                            // edges, mismatched blur at strong edges) count linearly
                            let wgt = if r.abs() <= HUBER_CODES {
                                1.0
                            } else {
                                HUBER_CODES / r.abs()
                            };
                            let (gx, gy, jt) = (gx * wgt.sqrt(), gy * wgt.sqrt(), jt * wgt.sqrt());
                            let r = r * wgt.sqrt();
                            acc[0] += gx * gx;
                            acc[1] += gx * gy;
                            acc[2] += gx * jt;
                            acc[3] += gy * gy;
                            acc[4] += gy * jt;
                            acc[5] += jt * jt;
                            acc[6] += gx * r;
                            acc[7] += gy * r;
                            acc[8] += jt * r;
                            acc[9] += 1.0;
                        }
                    }
                    acc
                })
                .collect();
            let mut a = [0f64; 10];
            for ch in &chunks {
                for (x, y) in a.iter_mut().zip(ch) {
                    *x += y;
                }
            }
            if a[9] < 64.0 {
                return None;
            }
            used = a[9] / sampled;
            let m = [[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]];
            let d = solve3(m, [-a[6], -a[7], -a[8]])?;
            // limit a step to 1 level pixel / 0.5 degree (Gauss-Newton far from the optimum)
            let lim = |v: f64, l: f64| v.clamp(-l, l);
            p[0] += lim(d[0], 1.0);
            p[1] += lim(d[1], 1.0);
            p[2] += lim(d[2], 0.5);
            if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
                return None;
            }
            if d[0].abs() < 5e-3 && d[1].abs() < 5e-3 && d[2].abs() < 5e-4 {
                break;
            }
        }
        Some((
            Transform {
                dx: p[0] * self.scale,
                dy: p[1] * self.scale,
                theta_deg: p[2],
            },
            used,
        ))
    }
}

/// Solves a symmetric 3x3 system by Cramer's rule; `None` when (nearly) singular.
fn solve3(m: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    let scale = m[0][0] * m[1][1] * m[2][2];
    if !(d.is_finite() && d.abs() > 1e-12 * scale.abs().max(1e-300)) {
        return None;
    }
    let mut x = [0f64; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut mk = m;
        for i in 0..3 {
            mk[i][k] = b[i];
        }
        *xk = det(&mk) / d;
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lut_of_identical_planes_is_identity() {
        let p = Plane::from_fn(64, 64, |x, y| ((x * 4 + y) % 256) as f32);
        let lut = histogram_lut(&p, &p);
        for (i, &v) in lut.iter().enumerate() {
            assert!((v - i as f32).abs() < 1e-3, "{i} -> {v}");
        }
    }

    #[test]
    fn gaussian_preserves_constant() {
        let p = Plane::filled(20, 10, 3.5f32);
        let g = gaussian(&p, 2.0);
        assert!(g.data().iter().all(|&v| (v - 3.5).abs() < 1e-5));
    }

    #[test]
    fn solve3_matches() {
        let m = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        let x = [1.0, -2.0, 0.5];
        let b = [0, 1, 2].map(|i| m[i][0] * x[0] + m[i][1] * x[1] + m[i][2] * x[2]);
        let y = solve3(m, b).unwrap();
        for i in 0..3 {
            assert!((x[i] - y[i]).abs() < 1e-12);
        }
    }
}
