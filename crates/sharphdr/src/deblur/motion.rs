//! A frame's motion re-fitted against the reference with the blur of both known
//! ("cross-blur" registration).
//!
//! The classic alignment compares a blurred frame with a differently blurred reference, and
//! where the two blurs differ no rigid motion makes them agree: the fit's rotation is pulled
//! off (up to 0.4 degree on the dev brackets). With the deblurring's kernels `K_r`, `K_i` the
//! two sides can be made to carry the same blur: if `B_i = W(K_i * E)` and `B_r = K_r * E`,
//! then `K_r * W^-1(B_i) = K_i * B_r`. [`refine_motion`] fits the rigid motion (and a gain)
//! to that identity by Gauss-Newton on the whole frame.

use super::Kernel;
use crate::align::Transform;
use crate::fft::SameConvolver;
use crate::image::Plane;
use rayon::prelude::*;

/// Largest kernel-weighted share of clipped, black or outside samples that a pixel's two
/// sides may hold to enter the fit.
const MAX_BAD_SHARE: f32 = 0.02;
/// Fewest usable pixels, as a fraction of the frame, for a fit to be made.
const MIN_USABLE: f64 = 0.01;
/// The fit runs on the frames area-downscaled by the smallest integer factor that brings them
/// to at most this many pixels (the kernels downscaled with them; the motion stays in
/// full-resolution pixels): on the 2000x1500 speed case a factor of 2.
const MAX_FIT_PIXELS: usize = 1_200_000;
/// Gauss-Newton iterations at most.
const MAX_ITERATIONS: usize = 12;
/// A fit that moves the rotation further than this (degrees), or the shift further than the
/// larger kernel's side, is not trusted (the classic estimate is within a few tenths of a
/// degree and the kernels' extent on the dev brackets).
const MAX_ROTATION_CHANGE: f64 = 1.0;

/// A frame's linear radiance in its own geometry with the samples that measure it.
pub struct Linear<'a> {
    /// Linear radiance (any common scale), row-major.
    pub values: &'a Plane<f32>,
    /// Per pixel, true where the value is measured (neither clipped, black nor invalid).
    pub ok: &'a [bool],
}

/// Re-fits `start` (the motion of `frame` against `reference`, the convention of
/// [`Transform`]) so that `K_r * W(frame)` matches `gain * K_i * reference`, by Gauss-Newton
/// with a soft-L1 loss over the pixels whose both sides are measured (see
/// [`MAX_BAD_SHARE`]), and returns it with the shift read at the kernels' centroids: the
/// motion of the frame's content (`shift + mu_i - A mu_r`, `mu` a kernel's centroid from its
/// centre), the convention the classic alignment estimates and the one the kernels then
/// come out centred in. `None` when the two differ in size (or a mask in length), when
/// under 1 % of the frame is usable, when the fit fails,
/// or when it moves the motion further than [`MAX_ROTATION_CHANGE`] or the kernels' side.
pub fn refine_motion(
    reference: &Linear,
    frame: &Linear,
    k_ref: &Kernel,
    k_frame: &Kernel,
    start: &Transform,
) -> Option<Transform> {
    fit(reference, frame, k_ref, k_frame, start, MAX_FIT_PIXELS)
}

/// [`refine_motion`] on a working grid of at most `max_pixels`.
fn fit(
    reference: &Linear,
    frame: &Linear,
    k_ref: &Kernel,
    k_frame: &Kernel,
    start: &Transform,
    max_pixels: usize,
) -> Option<Transform> {
    let (wf, hf) = (reference.values.width(), reference.values.height());
    if frame.values.width() != wf
        || frame.values.height() != hf
        || wf < 8
        || hf < 8
        || reference.ok.len() != wf * hf
        || frame.ok.len() != wf * hf
    {
        return None;
    }
    let f = (1..)
        .find(|&f: &usize| (wf / f) * (hf / f) <= max_pixels.max(64))
        .unwrap_or(1);
    let grid = Grid {
        w: wf / f,
        h: hf / f,
        f: f as f64,
        cx: (wf as f64 - 1.0) / 2.0,
        cy: (hf as f64 - 1.0) / 2.0,
    };
    let (w, h) = (grid.w, grid.h);
    if w < 8 || h < 8 {
        return None;
    }
    let (kr, ki) = (downscale_kernel(k_ref, f), downscale_kernel(k_frame, f));
    let conv_r = SameConvolver::new(w, h, kr.data(), kr.size());
    let conv_i = SameConvolver::new(w, h, ki.data(), ki.size());
    let reference = downscale(reference, f);
    let frame = downscale(frame, f);

    // the frame with its unmeasured samples at 0, and its gradients where both neighbours
    // are measured
    let ok_i = &frame.1;
    let src: Vec<f32> = frame
        .0
        .iter()
        .zip(ok_i)
        .map(|(&v, &o)| if o && v.is_finite() { v } else { 0.0 })
        .collect();
    let (gx, gy) = gradients(&src, ok_i, w, h);

    // the fixed side K_i * B_r and the pixels that enter the fit (at the start motion)
    let rsrc: Vec<f32> = reference
        .0
        .iter()
        .zip(&reference.1)
        .map(|(&v, &o)| if o && v.is_finite() { v } else { 0.0 })
        .collect();
    let target = conv_i.apply(&rsrc);
    let okf: Vec<f32> = ok_i.iter().map(|&o| if o { 1.0 } else { 0.0 }).collect();
    let okw = warp(&okf, &grid, start);
    let bad_i = conv_r.apply(
        &okw.iter()
            .map(|&v| if v > 0.999 { 0.0 } else { 1.0 })
            .collect::<Vec<_>>(),
    );
    let bad_r = conv_i.apply(
        &reference
            .1
            .iter()
            .map(|&o| if o { 0.0 } else { 1.0 })
            .collect::<Vec<_>>(),
    );
    let margin = kr.size().max(ki.size()) + 8;
    let mask: Vec<bool> = (0..w * h)
        .map(|p| {
            let (x, y) = (p % w, p / w);
            x >= margin
                && y >= margin
                && x + margin < w
                && y + margin < h
                && bad_i[p] + bad_r[p] < MAX_BAD_SHARE
        })
        .collect();
    let used = mask.iter().filter(|&&m| m).count();
    if (used as f64) < MIN_USABLE * (w * h) as f64 {
        return None;
    }
    let mut on: Vec<f32> = mask
        .iter()
        .zip(&target)
        .filter(|(m, _)| **m)
        .map(|(_, &t)| t)
        .collect();
    let mid = on.len() / 2;
    let median = *on.select_nth_unstable_by(mid, f32::total_cmp).1 as f64;
    if !(median.is_finite() && median > 0.0) {
        return None;
    }
    let floor = 0.05 * median;
    // the soft-L1 loss's scale: about a 1.4 % error at the median level
    let fscale = 0.01 * median.sqrt();

    let motion = |q: &[f64; 4]| Transform {
        theta_deg: q[0],
        dx: q[1],
        dy: q[2],
    };
    // the prediction K_r * W(frame) at q
    let predict = |q: &[f64; 4]| conv_r.apply(&warp(&src, &grid, &motion(q)));
    // its derivatives in theta, dx, dy (before the gain): the warped gradients per working
    // pixel; a full-resolution position moves the working one by 1/f
    let jacobian = |q: &[f64; 4]| -> [Vec<f32>; 3] {
        let t = motion(q);
        let wx = warp(&gx, &grid, &t);
        let wy = warp(&gy, &grid, &t);
        let (s, c) = q[0].to_radians().sin_cos();
        let deg = std::f64::consts::PI / 180.0 / grid.f;
        let dth: Vec<f32> = (0..w * h)
            .map(|p| {
                let (x, y) = grid.full(p % w, p / w);
                let (u, v) = (x - grid.cx, y - grid.cy);
                let dxdt = -s * u + c * v;
                let dydt = -c * u - s * v;
                ((wx[p] as f64 * dxdt + wy[p] as f64 * dydt) * deg) as f32
            })
            .collect();
        let inv = (1.0 / grid.f) as f32;
        let sx: Vec<f32> = wx.iter().map(|v| v * inv).collect();
        let sy: Vec<f32> = wy.iter().map(|v| v * inv).collect();
        [conv_r.apply(&dth), conv_r.apply(&sx), conv_r.apply(&sy)]
    };
    // the robust cost at q from its prediction, and with the Jacobian the normal equations
    let sums = |q: &[f64; 4],
                pred: &[f32],
                jac: Option<&[Vec<f32>; 3]>|
     -> Option<(f64, [[f64; 4]; 4], [f64; 4])> {
        let gain = (-q[3]).exp();
        // per row partial sums, added in row order (deterministic whatever the threads)
        let rows: Vec<(f64, [[f64; 4]; 4], [f64; 4])> = (0..h)
            .into_par_iter()
            .map(|y| {
                let mut cost = 0.0f64;
                let mut hh = [[0.0f64; 4]; 4];
                let mut g = [0.0f64; 4];
                for x in 0..w {
                    let p = y * w + x;
                    if !mask[p] {
                        continue;
                    }
                    let pv = pred[p] as f64 * gain;
                    let rv = target[p] as f64;
                    let sigma = (pv + rv).max(floor).sqrt();
                    let e = (pv - rv) / sigma;
                    let z = (e / fscale).powi(2);
                    cost += 2.0 * fscale * fscale * ((1.0 + z).sqrt() - 1.0);
                    if let Some([jt, jx, jy]) = jac {
                        let wgt = 1.0 / (1.0 + z).sqrt();
                        let j = [
                            jt[p] as f64 * gain / sigma,
                            jx[p] as f64 * gain / sigma,
                            jy[p] as f64 * gain / sigma,
                            -pv / sigma,
                        ];
                        for a in 0..4 {
                            g[a] += wgt * j[a] * e;
                            for b in 0..4 {
                                hh[a][b] += wgt * j[a] * j[b];
                            }
                        }
                    }
                }
                (cost, hh, g)
            })
            .collect();
        let mut cost = 0.0;
        let mut hh = [[0.0f64; 4]; 4];
        let mut g = [0.0f64; 4];
        for (c, rh, rg) in rows {
            cost += c;
            for a in 0..4 {
                g[a] += rg[a];
                for b in 0..4 {
                    hh[a][b] += rh[a][b];
                }
            }
        }
        cost.is_finite().then_some((cost, hh, g))
    };

    // q = (theta_deg, dx, dy, ln gain)
    let mut q = [start.theta_deg, start.dx, start.dy, 0.0f64];
    let (mut cost, mut hh, mut g) = sums(&q, &predict(&q), Some(&jacobian(&q)))?;
    let mut damping = 1e-3;
    for _ in 0..MAX_ITERATIONS {
        let mut a = hh;
        for (k, row) in a.iter_mut().enumerate() {
            row[k] += damping * hh[k][k].max(1e-30);
        }
        let Some(step) = solve4(a, [-g[0], -g[1], -g[2], -g[3]]) else {
            break;
        };
        let trial = [
            q[0] + step[0],
            q[1] + step[1],
            q[2] + step[2],
            q[3] + step[3],
        ];
        let pred = predict(&trial);
        match sums(&trial, &pred, None) {
            Some((c, _, _)) if c < cost => {
                q = trial;
                // the accepted trial's prediction reused: only its Jacobian is new
                (cost, hh, g) = sums(&q, &pred, Some(&jacobian(&q)))?;
                damping = (damping * 0.3).max(1e-6);
                if step[0].abs() < 1e-4 && step[1].hypot(step[2]) < 1e-3 {
                    break;
                }
            }
            _ => {
                damping *= 10.0;
                if damping > 1e4 {
                    break;
                }
            }
        }
    }
    if !q.iter().all(|v| v.is_finite()) {
        return None;
    }
    // the shift read at the kernels' centroids
    let r = (k_ref.size() / 2) as f64;
    let (mr, mi) = (k_ref.centroid(), k_frame.centroid());
    let (mrx, mry) = (mr.0 - r, mr.1 - r);
    let ri = (k_frame.size() / 2) as f64;
    let (mix, miy) = (mi.0 - ri, mi.1 - ri);
    let (s, c) = q[0].to_radians().sin_cos();
    let out = Transform {
        theta_deg: q[0],
        dx: q[1] + mix - (c * mrx + s * mry),
        dy: q[2] + miy - (-s * mrx + c * mry),
    };
    let side = k_ref.size().max(k_frame.size()) as f64;
    ((out.theta_deg - start.theta_deg).abs() <= MAX_ROTATION_CHANGE
        && (out.dx - start.dx).hypot(out.dy - start.dy) <= side)
        .then_some(out)
}

/// Central differences of `v` where both neighbours are measured, else 0.
fn gradients(v: &[f32], ok: &[bool], w: usize, h: usize) -> (Vec<f32>, Vec<f32>) {
    let mut gx = vec![0.0f32; w * h];
    let mut gy = vec![0.0f32; w * h];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let p = y * w + x;
            if ok[p - 1] && ok[p + 1] {
                gx[p] = 0.5 * (v[p + 1] - v[p - 1]);
            }
            if ok[p - w] && ok[p + w] {
                gy[p] = 0.5 * (v[p + w] - v[p - w]);
            }
        }
    }
    (gx, gy)
}

/// The working grid: the frames area-downscaled by `f` (`w x h` pixels; working pixel (x, y)
/// covers full-resolution pixels `f x .. f x + f - 1`), and the full-resolution centre.
struct Grid {
    w: usize,
    h: usize,
    f: f64,
    cx: f64,
    cy: f64,
}

impl Grid {
    /// The full-resolution position of working pixel (x, y)'s centre.
    fn full(&self, x: usize, y: usize) -> (f64, f64) {
        (
            (x as f64 + 0.5) * self.f - 0.5,
            (y as f64 + 0.5) * self.f - 0.5,
        )
    }
}

/// `v` (working grid, the frame's geometry) resampled into the reference geometry under `t`
/// (full-resolution convention; bilinear, 0 outside).
fn warp(v: &[f32], g: &Grid, t: &Transform) -> Vec<f32> {
    let (w, h) = (g.w, g.h);
    let m = crate::align::rigid::matrix(
        t,
        (g.cx * 2.0 + 1.0).round() as usize,
        (g.cy * 2.0 + 1.0).round() as usize,
    );
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            let (fx, fy) = g.full(x, y);
            let sx = (m[0] * fx + m[1] * fy + m[2] + 0.5) / g.f - 0.5;
            let sy = (m[3] * fx + m[4] * fy + m[5] + 0.5) / g.f - 0.5;
            if sx >= 0.0 && sy >= 0.0 && sx <= (w - 1) as f64 && sy <= (h - 1) as f64 {
                let x0 = (sx.floor() as usize).min(w - 2);
                let y0 = (sy.floor() as usize).min(h - 2);
                let (ax, ay) = ((sx - x0 as f64) as f32, (sy - y0 as f64) as f32);
                let p = y0 * w + x0;
                let top = v[p] + (v[p + 1] - v[p]) * ax;
                let bot = v[p + w] + (v[p + w + 1] - v[p + w]) * ax;
                *o = top + (bot - top) * ay;
            }
        }
    });
    out
}

/// A frame area-downscaled by `f` (the mean of each `f x f` block; measured where all of
/// the block is), the working grid's size.
fn downscale(l: &Linear, f: usize) -> (Vec<f32>, Vec<bool>) {
    let (wf, w, h) = (
        l.values.width(),
        l.values.width() / f,
        l.values.height() / f,
    );
    if f == 1 {
        return (l.values.data().to_vec(), l.ok.to_vec());
    }
    let d = l.values.data();
    let mut v = vec![0.0f32; w * h];
    let mut ok = vec![true; w * h];
    for y in 0..h {
        for x in 0..w {
            let (mut s, mut all) = (0.0f64, true);
            for yy in y * f..(y + 1) * f {
                for xx in x * f..(x + 1) * f {
                    s += d[yy * wf + xx] as f64;
                    all &= l.ok[yy * wf + xx];
                }
            }
            v[y * w + x] = (s / (f * f) as f64) as f32;
            ok[y * w + x] = all;
        }
    }
    (v, ok)
}

/// A kernel on the working grid: each tap's offset from the centre divided by `f`, its
/// weight shared bilinearly between the working taps around it (the sum kept).
fn downscale_kernel(k: &Kernel, f: usize) -> Kernel {
    if f == 1 {
        return k.clone();
    }
    let r = (k.size() / 2) as f64;
    let rl = (r / f as f64).ceil() as usize + 1;
    let n = 2 * rl + 1;
    let mut taps = vec![0.0f32; n * n];
    for y in 0..k.size() {
        for x in 0..k.size() {
            let v = k.get(x, y);
            if v == 0.0 {
                continue;
            }
            let (u, t) = (
                (x as f64 - r) / f as f64 + rl as f64,
                (y as f64 - r) / f as f64 + rl as f64,
            );
            let (x0, y0) = (u.floor() as usize, t.floor() as usize);
            let (ax, ay) = ((u - x0 as f64) as f32, (t - y0 as f64) as f32);
            for (dx, dy, wgt) in [
                (0, 0, (1.0 - ax) * (1.0 - ay)),
                (1, 0, ax * (1.0 - ay)),
                (0, 1, (1.0 - ax) * ay),
                (1, 1, ax * ay),
            ] {
                let (xx, yy) = ((x0 + dx).min(n - 1), (y0 + dy).min(n - 1));
                taps[yy * n + xx] += v * wgt;
            }
        }
    }
    Kernel::from_taps(n, taps)
}

/// Solves the 4x4 system `a x = b` (Gaussian elimination, partial pivoting); `None` when
/// singular.
fn solve4(mut a: [[f64; 4]; 4], mut b: [f64; 4]) -> Option<[f64; 4]> {
    for k in 0..4 {
        let p = (k..4).max_by(|&i, &j| a[i][k].abs().total_cmp(&a[j][k].abs()))?;
        let pivot = a[p][k].abs();
        if pivot.is_nan() || pivot <= 1e-300 {
            return None;
        }
        a.swap(k, p);
        b.swap(k, p);
        let top = a[k];
        for i in k + 1..4 {
            let f = a[i][k] / top[k];
            for (x, &t) in a[i][k..].iter_mut().zip(&top[k..]) {
                *x -= f * t;
            }
            b[i] -= f * b[k];
        }
    }
    let mut x = [0.0; 4];
    for k in (0..4).rev() {
        let s: f64 = (k + 1..4).map(|j| a[k][j] * x[j]).sum();
        x[k] = (b[k] - s) / a[k][k];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fft::convolve_same;

    /// A piecewise-constant scene: rectangles and discs of random levels (a fixed hash).
    fn scene(w: usize, h: usize) -> Plane<f32> {
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut rnd = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut p = Plane::filled(w, h, 0.2f32);
        for k in 0..80 {
            let (x0, y0) = (rnd() * w as f64, rnd() * h as f64);
            let (a, b) = (5.0 + rnd() * 35.0, 5.0 + rnd() * 35.0);
            let v = (0.1 + 0.9 * rnd()) as f32;
            for y in 0..h {
                for x in 0..w {
                    let (u, t) = (x as f64 - x0, y as f64 - y0);
                    let inside = if k % 2 == 0 {
                        u.abs() < a && t.abs() < b
                    } else {
                        u * u + t * t < a * a
                    };
                    if inside {
                        p.set(x, y, v);
                    }
                }
            }
        }
        p
    }

    fn streak(size: usize, points: &[(usize, usize)]) -> Kernel {
        let mut taps = vec![0.0f32; size * size];
        for &(x, y) in points {
            taps[y * size + x] += 1.0;
        }
        Kernel::from_taps(size, taps)
    }

    /// Two differently blurred views of one scene, the second rotated and shifted: the fit
    /// started 0.3 degree and 1.3 px off recovers the content's motion. Tolerances: 0.02
    /// degree (0.1 px at the frame's corners) and 0.15 px, several times what this
    /// noise-free case reaches (0.0013 degree, 0.004 px); bilinear resampling of the frame is the
    /// only model error.
    #[test]
    fn recovers_a_rotation_under_different_blurs() {
        let (w, h) = (320, 240);
        let latent = scene(w, h);
        let n = 15;
        // the reference: a short diagonal streak; the frame: an L-shaped one, off centre
        let k_ref = streak(n, &[(6, 6), (7, 7), (8, 8)]);
        let pts: Vec<(usize, usize)> = (3..14)
            .map(|x| (x, 7))
            .chain((8..13).map(|y| (13, y)))
            .collect();
        let k_frame = streak(n, &pts);
        let reference = convolve_same(&latent, k_ref.data(), n);
        let content = convolve_same(&latent, k_frame.data(), n);
        let truth = Transform {
            theta_deg: 0.4,
            dx: 3.3,
            dy: -2.1,
        };
        // the frame: a scene point at p of the reference at A (p - c) + c + d
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let (s, c) = truth.theta_deg.to_radians().sin_cos();
        let mut ok = vec![true; w * h];
        let frame = Plane::from_fn(w, h, |x, y| {
            let (u, v) = (x as f64 - cx - truth.dx, y as f64 - cy - truth.dy);
            let (px, py) = (c * u - s * v + cx, s * u + c * v + cy);
            match content.sample_bilinear(px as f32, py as f32) {
                Some(v) => v,
                None => {
                    ok[y * w + x] = false;
                    0.0
                }
            }
        });
        let all = vec![true; w * h];
        let start = Transform {
            theta_deg: truth.theta_deg + 0.3,
            dx: truth.dx + 1.0,
            dy: truth.dy - 0.8,
        };
        let at = |k_ref: &Kernel, k_frame: &Kernel, max_pixels: usize| {
            fit(
                &Linear {
                    values: &reference,
                    ok: &all,
                },
                &Linear {
                    values: &frame,
                    ok: &ok,
                },
                k_ref,
                k_frame,
                &start,
                max_pixels,
            )
            .expect("a fit")
        };
        let got = at(&k_ref, &k_frame, w * h);
        // on a grid downscaled by 2 (as frames over MAX_FIT_PIXELS are): 0.014 degree and
        // 0.05 px measured on this 160 x 120 working grid
        let half = at(&k_ref, &k_frame, w * h / 4);
        // the content's motion: shift + mu_i - A mu_r
        let r = (n / 2) as f64;
        let (mi, mr) = (k_frame.centroid(), k_ref.centroid());
        let (mix, miy, mrx, mry) = (mi.0 - r, mi.1 - r, mr.0 - r, mr.1 - r);
        let (ex, ey) = (
            truth.dx + mix - (c * mrx + s * mry),
            truth.dy + miy - (-s * mrx + c * mry),
        );
        let dth = (got.theta_deg - truth.theta_deg).abs();
        let dd = (got.dx - ex).hypot(got.dy - ey);
        // ignoring the blur (delta kernels), the same fit lands about 0.011 degree off here
        let d = Kernel::delta(n);
        let plain = at(&d, &d, w * h);
        let plain_dth = (plain.theta_deg - truth.theta_deg).abs();
        assert!(dth < 0.02 && dd < 0.15, "{got:?}: {dth} deg, {dd} px");
        assert!(
            plain_dth > 2.0 * dth,
            "blur ignored {plain_dth} deg, known {dth} deg"
        );
        let hth = (half.theta_deg - truth.theta_deg).abs();
        let hd = (half.dx - ex).hypot(half.dy - ey);
        assert!(hth < 0.02 && hd < 0.15, "{half:?}: {hth} deg, {hd} px");
    }

    #[test]
    fn too_few_usable_pixels_give_none() {
        let p = Plane::filled(64, 64, 1.0f32);
        let none = vec![false; 64 * 64];
        let all = vec![true; 64 * 64];
        let k = Kernel::delta(5);
        let got = refine_motion(
            &Linear {
                values: &p,
                ok: &all,
            },
            &Linear {
                values: &p,
                ok: &none,
            },
            &k,
            &k,
            &Transform::default(),
        );
        assert!(got.is_none());
    }
}
