//! The latent step: the sharp radiance `E` of one channel with the kernels fixed.
//!
//! - `solve_weighted` (default): `min_E sum_i || sqrt(W_i) (K_i * E - B_i) ||^2
//!   + lambda sum_x Omega(x) |grad E(x)|^2 + sum_x mu(x) (E(x) - F(x))^2` by conjugate
//!   gradients with FFT convolutions, optionally preconditioned by the Fourier-diagonal solve
//!   with the weights replaced by their means. `W_i` is zero at clipped, invalid and padded
//!   pixels, so the circular FFT never couples the borders. `Omega` carries the per-pixel data
//!   precision (so `lambda` is dimensionless) times optional IRLS weights of a sparse prior;
//!   `mu` is a weak pull to the merge `F` where no frame measures the pixel.
//! - `landweber_fourier`: the paper's unweighted Tikhonov-Landweber update (section 3.4).

use crate::fft::{multiply, nonzero_rows, Fft2, C32};
use rayon::prelude::*;

/// Chunk length for deterministic parallel reductions (fixed, independent of threads).
const CHUNK: usize = 1 << 14;

/// `sum a b` in f64 with fixed chunking (identical for any thread count).
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f64 {
    let parts: Vec<f64> = a
        .par_chunks(CHUNK)
        .zip(b.par_chunks(CHUNK))
        .map(|(a, b)| a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum())
        .collect();
    parts.iter().sum()
}

/// One channel's weighted deconvolution problem on an FFT grid.
pub(crate) struct WeightedSystem<'a> {
    pub fft: &'a Fft2,
    /// Observations `B_i` on the grid (any value where the weight is 0).
    pub b: Vec<&'a [f32]>,
    /// Weights `W_i` on the grid.
    pub w: Vec<&'a [f32]>,
    /// Kernel spectra on the grid.
    pub k: Vec<&'a [C32]>,
    /// Per frame: `Some(o)` when the kernel is one tap at offset `o` from the centre (a pure
    /// shift, `(K e)(p) = e(p - o)`), computed in space instead of by FFTs; see
    /// [`super::Kernel::single_tap`].
    pub shift: Vec<Option<(isize, isize)>>,
    /// Gradient prior weight (dimensionless).
    pub lambda: f32,
    /// Per-pixel prior weights for the x and y gradients.
    pub omega: [&'a [f32]; 2],
    /// Per-pixel pull strength `mu` towards `fill`.
    pub mu: &'a [f32],
    pub fill: &'a [f32],
}

/// Buffers of [`WeightedSystem::apply`], allocated once per solve.
struct Work {
    es: Vec<C32>,
    acc: Vec<C32>,
    spec: Vec<C32>,
    tmp: Vec<f32>,
    /// `sum_i W_i(p + o_i)` over the single-tap frames (`K^T W K` of a shift is the weight
    /// moved back by the shift), `None` when there are none.
    shift_weight: Option<Vec<f32>>,
    /// Per frame, the grid rows where `W_i` is not zero throughout (the others need no
    /// transform: their products with `W_i` are zero).
    weighted_rows: Vec<Vec<bool>>,
}

/// Index of the grid pixel `p + (dx, dy)`, circular.
#[inline]
fn wrap(x: usize, y: usize, dx: isize, dy: isize, gw: usize, gh: usize) -> usize {
    let tx = (x as isize + dx).rem_euclid(gw as isize) as usize;
    let ty = (y as isize + dy).rem_euclid(gh as isize) as usize;
    ty * gw + tx
}

impl WeightedSystem<'_> {
    fn work(&self) -> Work {
        let fft = self.fft;
        let (gw, gh) = (fft.width(), fft.height());
        let mut shift_weight: Option<Vec<f32>> = None;
        for (i, s) in self.shift.iter().enumerate() {
            if let Some((ox, oy)) = *s {
                let sw = shift_weight.get_or_insert_with(|| vec![0.0; gw * gh]);
                let w = self.w[i];
                sw.par_chunks_mut(gw).enumerate().for_each(|(y, row)| {
                    for (x, v) in row.iter_mut().enumerate() {
                        *v += w[wrap(x, y, ox, oy, gw, gh)];
                    }
                });
            }
        }
        let weighted_rows = self.w.iter().map(|w| nonzero_rows(w, gw)).collect();
        Work {
            es: fft.new_spectrum(),
            acc: fft.new_spectrum(),
            spec: fft.new_spectrum(),
            tmp: vec![0.0; gw * gh],
            shift_weight,
            weighted_rows,
        }
    }

    fn apply(&self, e: &[f32], out: &mut [f32], wk: &mut Work) {
        let fft = self.fft;
        let Work {
            es,
            acc,
            spec,
            tmp,
            shift_weight,
            weighted_rows,
        } = wk;
        let mut any = false;
        for (i, rows) in weighted_rows.iter().enumerate() {
            if self.shift[i].is_some() {
                continue;
            }
            if !any {
                fft.forward(e, es);
                acc.par_iter_mut().for_each(|a| *a = C32::new(0.0, 0.0));
                any = true;
            }
            let k = self.k[i];
            let es = &*es;
            // rows without weight are not transformed either way: left as they were (finite)
            // and multiplied by 0; the spectra's products are fused into the transforms
            fft.inverse_rows_from(
                spec,
                |o, band| {
                    let n = band.len();
                    for (s, (&x, &k)) in band.iter_mut().zip(es[o..o + n].iter().zip(&k[o..o + n]))
                    {
                        *s = x * k;
                    }
                },
                |y| rows[y],
                tmp,
            );
            tmp.par_iter_mut()
                .zip(self.w[i].par_iter())
                .for_each(|(t, &w)| *t *= w);
            fft.forward_rows_then(
                tmp,
                |y| rows[y],
                spec,
                acc,
                |o, band, acc| {
                    let n = band.len();
                    for (a, (&s, &k)) in acc.iter_mut().zip(band.iter().zip(&k[o..o + n])) {
                        *a += s * k.conj();
                    }
                },
            );
        }
        if any {
            fft.inverse(acc, out);
        } else {
            out.par_iter_mut().for_each(|o| *o = 0.0);
        }
        if let Some(sw) = shift_weight {
            out.par_iter_mut()
                .zip(sw.par_iter().zip(e.par_iter()))
                .for_each(|(o, (&w, &v))| *o += w * v);
        }
        self.add_prior(e, out);
    }

    /// `(K_i e)(p)` of every pixel into `out` (FFT, or the shift of a single-tap kernel).
    fn blur(&self, i: usize, e: &[f32], es: &[C32], spec: &mut [C32], out: &mut [f32]) {
        let (gw, gh) = (self.fft.width(), self.fft.height());
        match self.shift[i] {
            Some((ox, oy)) => out.par_chunks_mut(gw).enumerate().for_each(|(y, row)| {
                for (x, v) in row.iter_mut().enumerate() {
                    *v = e[wrap(x, y, -ox, -oy, gw, gh)];
                }
            }),
            None => {
                spec.par_iter_mut()
                    .zip(es.par_iter().zip(self.k[i].par_iter()))
                    .for_each(|(s, (&x, &k))| *s = x * k);
                self.fft.inverse(spec, out);
            }
        }
    }

    /// `out += lambda D^T Omega D e + mu e` (circular forward differences).
    fn add_prior(&self, e: &[f32], out: &mut [f32]) {
        let (gw, gh) = (self.fft.width(), self.fft.height());
        let l = self.lambda;
        let [ox, oy] = self.omega;
        out.par_chunks_mut(gw).enumerate().for_each(|(y, row)| {
            let yn = (y + 1) % gh;
            let yp = (y + gh - 1) % gh;
            for (x, o) in row.iter_mut().enumerate() {
                let xn = (x + 1) % gw;
                let xp = (x + gw - 1) % gw;
                let i = y * gw + x;
                let v = e[i];
                // D_x e at i and at its left neighbour; D^T v (i) = v(i - 1) - v(i)
                let gx = ox[i] * (e[y * gw + xn] - v);
                let gxl = ox[y * gw + xp] * (v - e[y * gw + xp]);
                let gy = oy[i] * (e[yn * gw + x] - v);
                let gyu = oy[yp * gw + x] * (v - e[yp * gw + x]);
                *o += l * (gxl - gx + gyu - gy) + self.mu[i] * v;
            }
        });
    }

    fn rhs(&self) -> Vec<f32> {
        let fft = self.fft;
        let (gw, gh) = (fft.width(), fft.height());
        let mut acc = fft.new_spectrum();
        let mut spec = fft.new_spectrum();
        let mut tmp = vec![0.0f32; gw * gh];
        let mut out = vec![0.0f32; gw * gh];
        let mut any = false;
        for i in 0..self.b.len() {
            tmp.par_iter_mut()
                .zip(self.b[i].par_iter().zip(self.w[i].par_iter()))
                .for_each(|(t, (&b, &w))| *t = if w > 0.0 { b * w } else { 0.0 });
            if let Some((ox, oy)) = self.shift[i] {
                // K^T t (p) = t(p + o)
                let t = &tmp;
                out.par_chunks_mut(gw).enumerate().for_each(|(y, row)| {
                    for (x, v) in row.iter_mut().enumerate() {
                        *v += t[wrap(x, y, ox, oy, gw, gh)];
                    }
                });
                continue;
            }
            fft.forward(&tmp, &mut spec);
            acc.par_iter_mut()
                .zip(spec.par_iter().zip(self.k[i].par_iter()))
                .for_each(|(a, (&s, &k))| *a += s * k.conj());
            any = true;
        }
        if any {
            fft.inverse(&mut acc, &mut tmp);
            out.par_iter_mut()
                .zip(tmp.par_iter())
                .for_each(|(o, &t)| *o += t);
        }
        out.par_iter_mut()
            .zip(self.mu.par_iter().zip(self.fill.par_iter()))
            .for_each(|(o, (&m, &f))| *o += m * f);
        out
    }

    /// The Fourier-diagonal preconditioner `1 / (sum_i mean(W_i) |K_i|^2
    /// + lambda mean(Omega) |D|^2 + mean(mu))`.
    fn preconditioner(&self) -> Vec<f32> {
        let fft = self.fft;
        let (gw, gh) = (fft.width(), fft.height());
        let n = (gw * gh) as f64;
        let mean = |v: &[f32]| (v.iter().map(|&x| x as f64).sum::<f64>() / n) as f32;
        let wm: Vec<f32> = self.w.iter().map(|w| mean(w)).collect();
        let om = 0.5 * (mean(self.omega[0]) + mean(self.omega[1]));
        let mm = mean(self.mu);
        let wc = gw / 2 + 1;
        let mut p = vec![0.0f32; fft.spectrum_len()];
        // spectrum is column-major: index kx * gh + ky
        p.par_chunks_mut(gh).enumerate().for_each(|(kx, col)| {
            let ax = 2.0 * std::f32::consts::PI * kx as f32 / gw as f32;
            for (ky, v) in col.iter_mut().enumerate() {
                let ay = 2.0 * std::f32::consts::PI * ky as f32 / gh as f32;
                let d2 = 2.0 - 2.0 * ax.cos() + 2.0 - 2.0 * ay.cos();
                let idx = kx * gh + ky;
                let mut s = self.lambda * om * d2 + mm;
                for (i, k) in self.k.iter().enumerate() {
                    s += wm[i] * k[idx].norm_sqr();
                }
                *v = 1.0 / s.max(1e-12);
            }
        });
        debug_assert_eq!(p.len(), wc * gh);
        p
    }

    /// The data part of the system matrix's diagonal, `sum_i (W_i corr K_i^2)` (it does not
    /// depend on the prior, so one computation serves every reweighting of it).
    pub(crate) fn data_diagonal(&self) -> Vec<f32> {
        let fft = self.fft;
        let (gw, gh) = (fft.width(), fft.height());
        let mut acc = fft.new_spectrum();
        let mut spec = fft.new_spectrum();
        // |K_i|^2 in space is K_i squared tap-wise: its spectrum is the autocorrelation of
        // K_i's spectrum, computed in space: square the kernel's circular image
        let mut kimg = vec![0.0f32; gw * gh];
        let mut shifted = vec![0.0f32; gw * gh];
        let mut any = false;
        for i in 0..self.b.len() {
            if let Some((ox, oy)) = self.shift[i] {
                // W corr K^2 of a single tap at o: W(p + o)
                let w = self.w[i];
                shifted.par_chunks_mut(gw).enumerate().for_each(|(y, row)| {
                    for (x, v) in row.iter_mut().enumerate() {
                        *v += w[wrap(x, y, ox, oy, gw, gh)];
                    }
                });
                continue;
            }
            spec.copy_from_slice(self.k[i]);
            fft.inverse(&mut spec, &mut kimg);
            kimg.par_iter_mut().for_each(|v| *v *= *v);
            let mut k2 = fft.new_spectrum();
            fft.forward(&kimg, &mut k2);
            fft.forward(self.w[i], &mut spec);
            multiply(&mut spec, &k2, true);
            acc.par_iter_mut()
                .zip(spec.par_iter())
                .for_each(|(a, s)| *a += s);
            any = true;
        }
        let mut d = vec![0.0f32; gw * gh];
        if any {
            fft.inverse(&mut acc, &mut d);
        }
        d.par_iter_mut()
            .zip(shifted.par_iter())
            .for_each(|(d, &s)| *d = (*d + s).max(0.0));
        d
    }

    /// The inverse of the system matrix's diagonal (the Jacobi preconditioner), from its data
    /// part ([`Self::data_diagonal`]): `1 / (data + lambda (Omega_x(x) + Omega_x(x - 1) +
    /// Omega_y(x) + Omega_y(x - w)) + mu)`.
    fn inverse_diagonal(&self, data: &[f32]) -> Vec<f32> {
        let (gw, gh) = (self.fft.width(), self.fft.height());
        let [ox, oy] = self.omega;
        let mut d = vec![0.0f32; gw * gh];
        d.par_chunks_mut(gw).enumerate().for_each(|(y, row)| {
            for (x, v) in row.iter_mut().enumerate() {
                let i = y * gw + x;
                let xl = y * gw + (x + gw - 1) % gw;
                let yu = ((y + gh - 1) % gh) * gw + x;
                let s = data[i] + self.lambda * (ox[i] + ox[xl] + oy[i] + oy[yu]) + self.mu[i];
                *v = 1.0 / s.max(1e-12);
            }
        });
        d
    }

    /// `0.5 E^T A E - E^T rhs` relative value is not needed; the weighted data energy
    /// `sum_i sum_x W_i (K_i * E - B_i)^2` is (for the iteration records).
    pub fn data_energy(&self, e: &[f32]) -> f64 {
        let fft = self.fft;
        let (gw, gh) = (fft.width(), fft.height());
        let mut es = fft.new_spectrum();
        if self.shift.iter().any(|s| s.is_none()) {
            fft.forward(e, &mut es);
        }
        let mut spec = fft.new_spectrum();
        let mut tmp = vec![0.0f32; gw * gh];
        let mut total = 0.0;
        for i in 0..self.b.len() {
            self.blur(i, e, &es, &mut spec, &mut tmp);
            let parts: Vec<f64> = tmp
                .par_chunks(CHUNK)
                .zip(self.b[i].par_chunks(CHUNK).zip(self.w[i].par_chunks(CHUNK)))
                .map(|(t, (b, w))| {
                    t.iter()
                        .zip(b.iter().zip(w))
                        .map(|(&t, (&b, &w))| {
                            if w > 0.0 {
                                w as f64 * ((t - b) as f64).powi(2)
                            } else {
                                0.0
                            }
                        })
                        .sum()
                })
                .collect();
            total += parts.iter().sum::<f64>();
        }
        total
    }
}

/// Solves the weighted system by (preconditioned) conjugate gradients from `e`, at most
/// `iterations` steps or until the residual norm falls below `tol` times the first one.
/// Returns the number of steps taken.
pub(crate) fn solve_weighted(
    sys: &WeightedSystem,
    e: &mut [f32],
    iterations: usize,
    tol: f64,
    precondition: super::Preconditioner,
) -> usize {
    solve_weighted_with(sys, e, iterations, tol, precondition, None)
}

/// What a solve of a [`WeightedSystem`] computes before iterating that does not depend on
/// its prior: the right-hand side's data part is fixed by `b`, `W`, `K`, `mu` and `fill`,
/// the diagonal's by `W` and `K`. Reused across the reweightings of a sparse prior.
pub(crate) struct Prepared {
    pub rhs: Vec<f32>,
    pub data_diagonal: Option<Vec<f32>>,
}

impl WeightedSystem<'_> {
    /// The parts of a solve that [`Prepared`] keeps.
    pub(crate) fn prepare(&self, precondition: super::Preconditioner) -> Prepared {
        Prepared {
            data_diagonal: (precondition == super::Preconditioner::Diagonal)
                .then(|| self.data_diagonal()),
            rhs: self.rhs(),
        }
    }
}

/// [`solve_weighted`] with the right-hand side and the diagonal's data part given (`prep`,
/// from [`WeightedSystem::prepare`] on a system with the same data, kernels, `mu` and
/// `fill`) instead of computed.
pub(crate) fn solve_weighted_with(
    sys: &WeightedSystem,
    e: &mut [f32],
    iterations: usize,
    tol: f64,
    precondition: super::Preconditioner,
    prep: Option<&Prepared>,
) -> usize {
    let n = e.len();
    let fft = sys.fft;
    // the preconditioner first: its temporaries are freed before the iteration's vectors
    // exist (lower peak memory)
    use super::Preconditioner as P;
    let pre = match precondition {
        P::Fourier => Some(sys.preconditioner()),
        _ => None,
    };
    let diag = match (precondition, prep.and_then(|p| p.data_diagonal.as_ref())) {
        (P::Diagonal, Some(d)) => Some(sys.inverse_diagonal(d)),
        (P::Diagonal, None) => Some(sys.inverse_diagonal(&sys.data_diagonal())),
        _ => None,
    };
    let mut r = match prep {
        Some(p) => p.rhs.clone(),
        None => sys.rhs(),
    };
    let mut wk = sys.work();
    let mut ae = vec![0.0f32; n];
    sys.apply(e, &mut ae, &mut wk);
    r.par_iter_mut()
        .zip(ae.par_iter())
        .for_each(|(r, &a)| *r -= a);
    let apply_pre = |r: &[f32], z: &mut [f32]| match (&pre, &diag) {
        (_, Some(d)) => {
            z.par_iter_mut()
                .zip(r.par_iter().zip(d.par_iter()))
                .for_each(|(z, (&r, &d))| *z = r * d);
        }
        (Some(p), _) => {
            let mut s = fft.new_spectrum();
            fft.forward(r, &mut s);
            s.par_iter_mut()
                .zip(p.par_iter())
                .for_each(|(v, &q)| *v *= q);
            fft.inverse(&mut s, z);
        }
        (None, None) => z.copy_from_slice(r),
    };
    let mut z = vec![0.0f32; n];
    apply_pre(&r, &mut z);
    let mut d = z.clone();
    let mut rz = dot(&r, &z);
    let r0 = dot(&r, &r).sqrt().max(1e-30);
    let mut steps = 0;
    let mut ad = ae;
    for _ in 0..iterations {
        if dot(&r, &r).sqrt() <= tol * r0 {
            break;
        }
        sys.apply(&d, &mut ad, &mut wk);
        let dad = dot(&d, &ad);
        if dad <= 0.0 || !dad.is_finite() {
            break;
        }
        let a = (rz / dad) as f32;
        e.par_iter_mut()
            .zip(d.par_iter())
            .for_each(|(x, &di)| *x += a * di);
        r.par_iter_mut()
            .zip(ad.par_iter())
            .for_each(|(x, &v)| *x -= a * v);
        apply_pre(&r, &mut z);
        let rz_new = dot(&r, &z);
        let b = (rz_new / rz) as f32;
        d.par_iter_mut()
            .zip(z.par_iter())
            .for_each(|(di, &zi)| *di = zi + b * *di);
        rz = rz_new;
        steps += 1;
    }
    steps
}

/// The paper's latent update (section 3.4): `inner` Landweber steps
/// `E <- E + beta ( (sum_i K_i* B_i) / (sum_i |K_i|^2 + lambda^2) - E )` in the Fourier
/// domain, each followed by setting negatives to zero. `b_spec` are the observations'
/// spectra, `k_spec` the kernels'.
pub(crate) fn landweber_fourier(
    fft: &Fft2,
    e: &mut [f32],
    b_spec: &[Vec<C32>],
    k_spec: &[Vec<C32>],
    lambda: f64,
    beta: f64,
    inner: usize,
) {
    let l2 = (lambda * lambda) as f32;
    let beta = beta as f32;
    let mut target = fft.new_spectrum();
    for (idx, t) in target.iter_mut().enumerate() {
        let mut num = C32::new(0.0, 0.0);
        let mut den = l2;
        for (b, k) in b_spec.iter().zip(k_spec) {
            num += k[idx].conj() * b[idx];
            den += k[idx].norm_sqr();
        }
        *t = num / den;
    }
    let mut s = fft.new_spectrum();
    for _ in 0..inner {
        fft.forward(e, &mut s);
        for (v, t) in s.iter_mut().zip(&target) {
            *v += (t - *v) * beta;
        }
        fft.inverse(&mut s, e);
        for v in e.iter_mut() {
            if *v < 0.0 {
                *v = 0.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::deblur::Kernel;
    use rand::{Rng, SeedableRng};

    /// The single-tap (shift) path of every operator equals the FFT path on the same kernel.
    #[test]
    fn shift_path_matches_fft_path() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (gw, gh) = (40, 30);
        let n = gw * gh;
        let fft = Fft2::new(gw, gh);
        let rand_vec = |rng: &mut rand_chacha::ChaCha8Rng, lo: f32| -> Vec<f32> {
            (0..n).map(|_| rng.gen_range(lo..1.0)).collect()
        };
        let (b0, b1) = (rand_vec(&mut rng, 0.0), rand_vec(&mut rng, 0.0));
        let (w0, w1) = (rand_vec(&mut rng, 0.0), rand_vec(&mut rng, 0.0));
        let (ox, oy, mu, fill) = (
            rand_vec(&mut rng, 0.1),
            rand_vec(&mut rng, 0.1),
            rand_vec(&mut rng, 0.0),
            rand_vec(&mut rng, 0.0),
        );
        let e = rand_vec(&mut rng, 0.0);
        // a shifted delta (off-centre tap, both signs) and a spread kernel
        let mut taps = vec![0.0f32; 49];
        taps[5 * 7 + 1] = 1.0; // offset (-2, 2)
        let shifted = Kernel::from_taps(7, taps);
        assert_eq!(shifted.single_tap(), Some((-2, 2)));
        let spread = Kernel::from_taps(7, (0..49).map(|i| (i % 5) as f32).collect());
        assert_eq!(spread.single_tap(), None);
        let ks = [
            fft.kernel_spectrum(shifted.data(), 7),
            fft.kernel_spectrum(spread.data(), 7),
        ];
        let system = |shift: Vec<Option<(isize, isize)>>| WeightedSystem {
            fft: &fft,
            b: vec![&b0, &b1],
            w: vec![&w0, &w1],
            k: vec![&ks[0], &ks[1]],
            shift,
            lambda: 0.1,
            omega: [&ox, &oy],
            mu: &mu,
            fill: &fill,
        };
        let (a, b) = (system(vec![None, None]), system(vec![Some((-2, 2)), None]));
        let max_diff = |x: &[f32], y: &[f32]| {
            x.iter()
                .zip(y)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max)
        };
        let (mut oa, mut ob) = (vec![0.0; n], vec![0.0; n]);
        a.apply(&e, &mut oa, &mut a.work());
        b.apply(&e, &mut ob, &mut b.work());
        // values are O(1); f32 FFT rounding ~1e-6, a wrong shift gives O(0.1) differences
        assert!(max_diff(&oa, &ob) < 1e-4, "apply {}", max_diff(&oa, &ob));
        assert!(max_diff(&a.rhs(), &b.rhs()) < 1e-4);
        let (da, db) = (
            a.inverse_diagonal(&a.data_diagonal()),
            b.inverse_diagonal(&b.data_diagonal()),
        );
        let rel = da
            .iter()
            .zip(&db)
            .map(|(p, q)| ((p - q) / p).abs())
            .fold(0.0f32, f32::max);
        assert!(rel < 1e-3, "diagonal {rel}");
        let (ea, eb) = (a.data_energy(&e), b.data_energy(&e));
        assert!((ea - eb).abs() < 1e-4 * ea, "{ea} vs {eb}");
    }
}
