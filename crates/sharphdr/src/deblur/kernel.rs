//! Blur kernels: the [`Kernel`] type and the kernel step (estimate `K_i` with `E` fixed).
//!
//! Two estimators:
//! - [`landweber_fourier`]: the paper's Tikhonov-regularised Landweber update in the Fourier
//!   domain (section 3.3), unweighted, on intensities.
//! - `estimate_gradients`: the default. Weighted least squares on image gradients,
//!   `min_k sum_d sum_x m(x) ((k * dS_d)(x) - dB_d(x))^2 + gamma ||k||^2` over a
//!   `size x size` support, by conjugate gradients with FFT convolutions; `m` is zero at
//!   clipped, invalid and padded pixels. Then negatives are clipped, small taps dropped and the
//!   sum normalised.

use crate::fft::{multiply, nonzero_rows, wrapped_distance, Fft2, C32};

/// A blur kernel: odd `size x size`, non-negative, sums to 1, row-major; the centre tap is
/// at `(size / 2, size / 2)` and means "no shift".
#[derive(Clone, Debug, PartialEq)]
pub struct Kernel {
    size: usize,
    data: Vec<f32>,
}

impl Kernel {
    /// The identity (all weight at the centre) of odd `size`.
    pub fn delta(size: usize) -> Self {
        assert!(size % 2 == 1, "kernel size must be odd");
        let mut data = vec![0.0; size * size];
        data[(size / 2) * size + size / 2] = 1.0;
        Kernel { size, data }
    }

    /// Builds a kernel from raw taps: negatives and non-finite values become 0 and the sum is
    /// normalised to 1; an all-zero input gives the delta. Panics if `data.len() != size^2` or
    /// `size` is even (programming errors).
    pub fn from_taps(size: usize, mut data: Vec<f32>) -> Self {
        assert!(size % 2 == 1, "kernel size must be odd");
        assert_eq!(data.len(), size * size, "kernel data length");
        for v in data.iter_mut() {
            if !(v.is_finite() && *v > 0.0) {
                *v = 0.0;
            }
        }
        let s: f64 = data.iter().map(|&v| v as f64).sum();
        if s <= 0.0 {
            return Kernel::delta(size);
        }
        for v in data.iter_mut() {
            *v = (*v as f64 / s) as f32;
        }
        Kernel { size, data }
    }

    /// Side length (odd, pixels).
    pub fn size(&self) -> usize {
        self.size
    }
    /// The taps, row-major, `size * size`.
    pub fn data(&self) -> &[f32] {
        &self.data
    }
    /// Tap at (x, y), `0 <= x, y < size`.
    pub fn get(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.size + x]
    }

    /// The centre of mass (x, y) in tap coordinates; `(size / 2, size / 2)` for a centred
    /// kernel.
    pub fn centroid(&self) -> (f64, f64) {
        let (mut sx, mut sy, mut s) = (0.0, 0.0, 0.0);
        for y in 0..self.size {
            for x in 0..self.size {
                let v = self.get(x, y) as f64;
                sx += v * x as f64;
                sy += v * y as f64;
                s += v;
            }
        }
        if s <= 0.0 {
            let c = (self.size / 2) as f64;
            return (c, c);
        }
        (sx / s, sy / s)
    }

    /// The taps' RMS distance from their centroid, in pixels (0 for a single tap).
    pub fn rms_radius(&self) -> f64 {
        let (cx, cy) = self.centroid();
        let (mut s, mut m) = (0.0, 0.0);
        for y in 0..self.size {
            for x in 0..self.size {
                let v = self.get(x, y) as f64;
                s += v;
                m += v * ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2));
            }
        }
        if s <= 0.0 {
            0.0
        } else {
            (m / s).sqrt()
        }
    }

    /// The kernel moved by the integer shift `(dx, dy)` (taps falling off the support are
    /// dropped and the sum renormalised).
    pub fn shifted(&self, dx: isize, dy: isize) -> Kernel {
        let n = self.size as isize;
        let mut out = vec![0.0; self.data.len()];
        for y in 0..n {
            for x in 0..n {
                let (tx, ty) = (x + dx, y + dy);
                if tx >= 0 && ty >= 0 && tx < n && ty < n {
                    out[(ty * n + tx) as usize] = self.data[(y * n + x) as usize];
                }
            }
        }
        Kernel::from_taps(self.size, out)
    }

    /// This kernel resampled to odd `size` with the centre kept, bilinear, scaled in space by
    /// `size / self.size` (used going up the pyramid).
    pub fn resized(&self, size: usize) -> Kernel {
        assert!(size % 2 == 1);
        if size == self.size {
            return self.clone();
        }
        let s = self.size as f64 / size as f64;
        let (c0, c1) = ((self.size / 2) as f64, (size / 2) as f64);
        let mut out = vec![0.0f32; size * size];
        for y in 0..size {
            for x in 0..size {
                let sx = (x as f64 - c1) * s + c0;
                let sy = (y as f64 - c1) * s + c0;
                let (x0, y0) = (sx.floor(), sy.floor());
                let (fx, fy) = (sx - x0, sy - y0);
                let mut v = 0.0;
                for (ox, oy, wt) in [
                    (0, 0, (1.0 - fx) * (1.0 - fy)),
                    (1, 0, fx * (1.0 - fy)),
                    (0, 1, (1.0 - fx) * fy),
                    (1, 1, fx * fy),
                ] {
                    let (xi, yi) = (x0 as isize + ox, y0 as isize + oy);
                    if xi >= 0 && yi >= 0 && (xi as usize) < self.size && (yi as usize) < self.size
                    {
                        v += wt * self.get(xi as usize, yi as usize) as f64;
                    }
                }
                out[y * size + x] = v as f32;
            }
        }
        Kernel::from_taps(size, out)
    }

    /// `Some((dx, dy))` when exactly one tap is non-zero, at offset `(dx, dy)` from the centre
    /// (the kernel is a pure shift, the delta when `(0, 0)`).
    pub fn single_tap(&self) -> Option<(isize, isize)> {
        let mut found = None;
        for (i, &v) in self.data.iter().enumerate() {
            if v != 0.0 {
                if found.is_some() {
                    return None;
                }
                found = Some(i);
            }
        }
        let r = (self.size / 2) as isize;
        found.map(|i| ((i % self.size) as isize - r, (i / self.size) as isize - r))
    }

    /// True for the identity: a single tap, at the centre.
    pub fn is_delta(&self) -> bool {
        self.single_tap() == Some((0, 0))
    }

    /// Root-mean-square difference of the taps against `other` (same size), the measure of
    /// kernel change between iterations.
    pub fn rms_difference(&self, other: &Kernel) -> f64 {
        assert_eq!(self.size, other.size);
        let s: f64 = self
            .data
            .iter()
            .zip(&other.data)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum();
        (s / self.data.len() as f64).sqrt()
    }
}

/// Normalised cross-correlation of two kernels (any odd sizes, centres aligned) after the best
/// integer shift of `b` within `+-max_shift` pixels: `sum a b / sqrt(sum a^2 sum b^2)` over the
/// union of supports (kernels are non-negative; this is the score issue 3 asks for).
pub fn kernel_ncc(a: &Kernel, b: &Kernel, max_shift: isize) -> f64 {
    let n = a.size().max(b.size()) + 2 * max_shift as usize;
    let embed = |k: &Kernel| {
        let mut v = vec![0.0f64; n * n];
        let o = (n - k.size()) / 2;
        for y in 0..k.size() {
            for x in 0..k.size() {
                v[(y + o) * n + x + o] = k.get(x, y) as f64;
            }
        }
        v
    };
    let (ea, eb) = (embed(a), embed(b));
    let na: f64 = ea.iter().map(|v| v * v).sum::<f64>().sqrt();
    let nb: f64 = eb.iter().map(|v| v * v).sum::<f64>().sqrt();
    let mut best = f64::MIN;
    for dy in -max_shift..=max_shift {
        for dx in -max_shift..=max_shift {
            let mut s = 0.0;
            for y in 0..n as isize {
                let ys = y - dy;
                if ys < 0 || ys >= n as isize {
                    continue;
                }
                for x in 0..n as isize {
                    let xs = x - dx;
                    if xs < 0 || xs >= n as isize {
                        continue;
                    }
                    s += ea[(y as usize) * n + x as usize] * eb[(ys as usize) * n + xs as usize];
                }
            }
            best = best.max(s / (na * nb).max(1e-300));
        }
    }
    best
}

/// The paper's kernel update (section 3.3): `inner` Landweber steps
/// `K <- K + beta ( (E* B) / (|E|^2 + lambda^2) - K )` in the Fourier domain on the whole
/// (padded) grid, each followed by cropping to the `size x size` support, setting negatives to
/// zero and normalising the sum. `e_spec` and `b_spec` are spectra on `fft`'s grid.
pub fn landweber_fourier(
    fft: &Fft2,
    e_spec: &[C32],
    b_spec: &[C32],
    init: &Kernel,
    lambda: f64,
    beta: f64,
    inner: usize,
) -> Kernel {
    let l2 = (lambda * lambda) as f32;
    let beta = beta as f32;
    // target = E* B / (|E|^2 + l^2): the Tikhonov solution the Landweber step moves towards
    let target: Vec<C32> = e_spec
        .iter()
        .zip(b_spec)
        .map(|(e, b)| e.conj() * b / (e.norm_sqr() + l2))
        .collect();
    let mut k = init.clone();
    let mut grid = vec![0.0f32; fft.width() * fft.height()];
    for _ in 0..inner {
        let mut ks = fft.kernel_spectrum(k.data(), k.size());
        for (v, t) in ks.iter_mut().zip(&target) {
            *v += (t - *v) * beta;
        }
        fft.inverse(&mut ks, &mut grid);
        k = Kernel::from_taps(
            k.size(),
            crop_support(&grid, fft.width(), fft.height(), k.size()),
        );
    }
    k
}

/// The `size x size` taps around pixel (0, 0) of a circular grid (the inverse of
/// [`Fft2::kernel_spectrum`]'s placement).
pub(crate) fn crop_support(grid: &[f32], w: usize, h: usize, size: usize) -> Vec<f32> {
    let r = (size / 2) as isize;
    let mut out = vec![0.0f32; size * size];
    for ky in 0..size {
        for kx in 0..size {
            let x = (kx as isize - r).rem_euclid(w as isize) as usize;
            let y = (ky as isize - r).rem_euclid(h as isize) as usize;
            out[ky * size + kx] = grid[y * w + x];
        }
    }
    out
}

/// Parameters of [`estimate_gradients`].
#[derive(Clone, Debug)]
pub(crate) struct GradientKernelParams {
    /// Tikhonov weight on the taps relative to the data energy per tap (dimensionless).
    pub gamma: f64,
    /// Conjugate-gradient iterations.
    pub iterations: usize,
    /// Taps below this fraction of the largest are set to zero after the solve.
    pub threshold: f64,
}

/// Weighted gradient-domain kernel estimate on one grid (see the module docs).
///
/// `sharp` holds the two gradient images (x, y) of the sharp estimate and `blurred` those of
/// the observation, all on `fft`'s grid; `mask` is the per-pixel weight of the equations
/// (zero where the observation's gradient is not measured or the sharp estimate is not valid
/// over the kernel's footprint).
pub(crate) fn estimate_gradients(
    fft: &Fft2,
    sharp: [&[f32]; 2],
    blurred: [&[f32]; 2],
    mask: [&[f32]; 2],
    init: &Kernel,
    p: &GradientKernelParams,
) -> KernelEstimate {
    let (w, h) = (fft.width(), fft.height());
    let size = init.size();
    let n = size * size;
    let s_spec: Vec<Vec<C32>> = sharp
        .iter()
        .map(|s| {
            let mut v = fft.new_spectrum();
            fft.forward(s, &mut v);
            v
        })
        .collect();
    // rhs = sum_d crop(corr(S_d, m * B_d))
    let mut acc = fft.new_spectrum();
    let mut tmp = vec![0.0f32; w * h];
    let mut spec = fft.new_spectrum();
    for d in 0..2 {
        for ((t, &b), &m) in tmp.iter_mut().zip(blurred[d]).zip(mask[d]) {
            *t = b * m;
        }
        fft.forward(&tmp, &mut spec);
        multiply(&mut spec, &s_spec[d], true);
        for (a, s) in acc.iter_mut().zip(&spec) {
            *a += s;
        }
    }
    fft.inverse(&mut acc, &mut tmp);
    let rhs: Vec<f64> = crop_support(&tmp, w, h, size)
        .iter()
        .map(|&v| v as f64)
        .collect();
    // data energy per tap: sum_d sum_x m S_d^2
    let energy: f64 = (0..2)
        .map(|d| {
            sharp[d]
                .iter()
                .zip(mask[d])
                .map(|(&s, &m)| (m as f64) * (s as f64).powi(2))
                .sum::<f64>()
        })
        .sum();
    if energy <= 0.0 {
        return KernelEstimate {
            kernel: init.clone(),
            residual: 0.0,
            delta_residual: 0.0,
        };
    }
    let gamma = p.gamma * energy;
    // per direction, the rows where the mask is not zero throughout
    let masked_rows: [Vec<bool>; 2] = [0, 1].map(|d| nonzero_rows(mask[d], w));
    let apply = |k: &[f64]| -> Vec<f64> {
        let kf: Vec<f32> = k.iter().map(|&v| v as f32).collect();
        let ks = fft.kernel_spectrum(&kf, size);
        let mut acc = fft.new_spectrum();
        let mut tmp = vec![0.0f32; w * h];
        let mut spec = fft.new_spectrum();
        for d in 0..2 {
            let sd = &s_spec[d];
            // spec = K S_d, fused into the inverse transform (rows the mask zeroes throughout
            // are not needed: left as they were, finite, and multiplied by 0)
            fft.inverse_rows_from(
                &mut spec,
                |o, band| {
                    let n = band.len();
                    for (s, (&k, &v)) in band.iter_mut().zip(ks[o..o + n].iter().zip(&sd[o..o + n]))
                    {
                        *s = k * v;
                    }
                },
                |y| masked_rows[d][y],
                &mut tmp,
            );
            for (t, &m) in tmp.iter_mut().zip(mask[d]) {
                *t *= m;
            }
            // rows the mask zeroes entirely transform to zero; acc += conj(S_d) times the
            // transform, fused into it
            fft.forward_rows_then(
                &tmp,
                |y| masked_rows[d][y],
                &mut spec,
                &mut acc,
                |o, band, acc| {
                    let n = band.len();
                    for (a, (&s, &v)) in acc.iter_mut().zip(band.iter().zip(&sd[o..o + n])) {
                        *a += s * v.conj();
                    }
                },
            );
        }
        // only the support's rows (around row 0) are read back
        fft.inverse_rows(&mut acc, |y| wrapped_distance(y, h) <= size / 2, &mut tmp);
        crop_support(&tmp, w, h, size)
            .iter()
            .zip(k)
            .map(|(&v, &kv)| v as f64 + gamma * kv)
            .collect()
    };
    // conjugate gradients from the initial kernel
    let mut x: Vec<f64> = init.data().iter().map(|&v| v as f64).collect();
    let ax = apply(&x);
    let mut r: Vec<f64> = rhs.iter().zip(&ax).map(|(b, a)| b - a).collect();
    let mut d = r.clone();
    let mut rr: f64 = r.iter().map(|v| v * v).sum();
    let rr0 = rr.max(1e-300);
    for _ in 0..p.iterations {
        if rr <= 1e-12 * rr0 {
            break;
        }
        let ad = apply(&d);
        let dad: f64 = d.iter().zip(&ad).map(|(a, b)| a * b).sum();
        if dad <= 0.0 {
            break;
        }
        let a = rr / dad;
        for i in 0..n {
            x[i] += a * d[i];
            r[i] -= a * ad[i];
        }
        let rn: f64 = r.iter().map(|v| v * v).sum();
        let b = rn / rr;
        for i in 0..n {
            d[i] = r[i] + b * d[i];
        }
        rr = rn;
    }
    let max = x.iter().cloned().fold(0.0, f64::max);
    let taps: Vec<f32> = x
        .iter()
        .map(|&v| if v > p.threshold * max { v as f32 } else { 0.0 })
        .collect();
    let est = Kernel::from_taps(size, taps);
    // residual of the data term, sum_d sum_x m (k * S_d - B_d)^2, from the quadratic form
    let c: f64 = (0..2)
        .map(|d| {
            blurred[d]
                .iter()
                .zip(mask[d])
                .map(|(&b, &m)| m as f64 * (b as f64).powi(2))
                .sum::<f64>()
        })
        .sum();
    let residual = |k: &Kernel| {
        let kv: Vec<f64> = k.data().iter().map(|&v| v as f64).collect();
        let ak = apply(&kv);
        let kak: f64 = kv.iter().zip(&ak).map(|(a, b)| a * b).sum();
        let kk: f64 = kv.iter().map(|v| v * v).sum();
        let kb: f64 = kv.iter().zip(&rhs).map(|(a, b)| a * b).sum();
        (kak - gamma * kk - 2.0 * kb + c).max(0.0)
    };
    let (r_est, r_delta) = (residual(&est), residual(&Kernel::delta(size)));
    KernelEstimate {
        kernel: est,
        residual: r_est,
        delta_residual: r_delta,
    }
}

/// A kernel estimate with the data residual it leaves and the one the delta leaves (the
/// evidence that the frame is blurred at all).
pub(crate) struct KernelEstimate {
    pub kernel: Kernel,
    pub residual: f64,
    pub delta_residual: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fft::convolve_same;
    use crate::image::Plane;
    use rand::{Rng, SeedableRng};

    /// A blocky random scene (piecewise constant rectangles: strong edges in every direction).
    fn scene(w: usize, h: usize, seed: u64) -> Plane<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut p = Plane::filled(w, h, 0.5f32);
        for _ in 0..60 {
            let (x0, y0) = (rng.gen_range(0..w), rng.gen_range(0..h));
            let (bw, bh) = (rng.gen_range(4..w / 3), rng.gen_range(4..h / 3));
            let v = rng.gen_range(0.0f32..1.0);
            for y in y0..(y0 + bh).min(h) {
                for x in x0..(x0 + bw).min(w) {
                    p.set(x, y, v);
                }
            }
        }
        p
    }

    fn levin(k: usize) -> Kernel {
        let path = format!(
            "{}/../../../shared/data/kernels/levin2009/levin09_kernel{k}.txt",
            env!("CARGO_MANIFEST_DIR")
        );
        let text = std::fs::read_to_string(path).unwrap();
        let rows: Vec<Vec<f32>> = text
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
            .collect();
        let size = rows.len() | 1;
        let mut d = vec![0.0; size * size];
        for (y, r) in rows.iter().enumerate() {
            for (x, &v) in r.iter().enumerate() {
                d[y * size + x] = v;
            }
        }
        Kernel::from_taps(size, d)
    }

    #[test]
    fn gradient_kernel_step_recovers_a_levin_kernel() {
        let (w, h) = (160, 128);
        let sharp = scene(w, h, 11);
        let truth = levin(4).resized(27); // 27 taps, the largest Levin kernel
        let blurred = convolve_same(&sharp, truth.data(), truth.size());
        let size = 31;
        let fft = Fft2::new(w, h);
        let grad = |p: &Plane<f32>| {
            let mut gx = vec![0.0f32; w * h];
            let mut gy = vec![0.0f32; w * h];
            for y in 0..h - 1 {
                for x in 0..w - 1 {
                    gx[y * w + x] = p.get(x + 1, y) - p.get(x, y);
                    gy[y * w + x] = p.get(x, y + 1) - p.get(x, y);
                }
            }
            [gx, gy]
        };
        let (sg, bg) = (grad(&sharp), grad(&blurred));
        // equations only where the kernel footprint lies inside the image (zero padding of
        // the blur makes the border unlike the model)
        let r = size / 2 + 1;
        let mask: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                (x >= r && y >= r && x + r < w && y + r < h) as u8 as f32
            })
            .collect();
        let p = GradientKernelParams {
            gamma: 1e-3,
            iterations: 50,
            threshold: 0.05,
        };
        let k = estimate_gradients(
            &fft,
            [&sg[0], &sg[1]],
            [&bg[0], &bg[1]],
            [&mask, &mask],
            &Kernel::delta(size),
            &p,
        )
        .kernel;
        let ncc = kernel_ncc(&k, &truth, 2);
        // noise-free, exact model: only the Tikhonov term and the thresholding separate the
        // estimate from the truth; 0.9 is the bar issue 3 sets for a recovered kernel
        assert!(ncc > 0.9, "ncc {ncc}");
    }

    #[test]
    fn kernel_invariants() {
        let k = Kernel::from_taps(3, vec![0.0, -1.0, 0.0, 1.0, 2.0, 1.0, 0.0, f32::NAN, 0.0]);
        let s: f32 = k.data().iter().sum();
        assert!((s - 1.0).abs() < 1e-6);
        assert!(k.data().iter().all(|&v| v >= 0.0));
        let (cx, cy) = k.centroid();
        assert!((cx - 1.0).abs() < 1e-9 && (cy - 1.0).abs() < 1e-9);
        let sh = Kernel::delta(5).shifted(1, -2);
        assert_eq!(sh.get(3, 0), 1.0);
        assert!((kernel_ncc(&Kernel::delta(5), &sh, 2) - 1.0).abs() < 1e-12);
        assert!(kernel_ncc(&Kernel::delta(5), &sh, 1) < 0.5);
    }
}
