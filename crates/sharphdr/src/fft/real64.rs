//! The f64 variant: linear convolution of f64 planes with reflect-101 borders through real
//! FFTs of sizes `2^a 3^b 5^c`, as scipy's `fftconvolve(..., "same")` on a reflect-padded
//! image (the simulation's blur, [`crate::synth`]). Kept in f64 apart from [`Fft2`](super::Fft2)
//! (f32) so that simulated brackets keep their bits.

use crate::image::Plane;
use rayon::prelude::*;
use realfft::num_complex::Complex;
use realfft::RealFftPlanner;

/// Reflect-101 index (`abcd|cba`), for any integer.
#[inline]
pub(crate) fn reflect101(i: i64, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let n = n as i64;
    let period = 2 * (n - 1);
    let mut j = i.rem_euclid(period);
    if j >= n {
        j = period - j;
    }
    j as usize
}

/// The smallest size >= n whose prime factors are 2, 3 and 5.
#[allow(clippy::manual_is_multiple_of)] // is_multiple_of needs Rust 1.87; the MSRV is 1.80
fn smooth_size(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut r = m;
        for p in [2, 3, 5] {
            while r % p == 0 {
                r /= p;
            }
        }
        if r == 1 {
            return m;
        }
        m += 1;
    }
}

/// A complex FFT of length n made of two real FFTs (realfft exposes no complex FFT):
/// `fft(a + i b) = fft(a) + i fft(b)`, each half spectrum extended by Hermitian symmetry;
/// the unnormalised inverse is `conj(fft(conj(.)))`.
struct ColumnFft {
    n: usize,
    r2c: std::sync::Arc<dyn realfft::RealToComplex<f64>>,
}

impl ColumnFft {
    fn new(planner: &mut RealFftPlanner<f64>, n: usize) -> Self {
        ColumnFft {
            n,
            r2c: planner.plan_fft_forward(n),
        }
    }

    fn forward(&self, data: &mut [Complex<f64>]) {
        let n = self.n;
        let mut re: Vec<f64> = data.iter().map(|c| c.re).collect();
        let mut im: Vec<f64> = data.iter().map(|c| c.im).collect();
        let mut a = vec![Complex::new(0.0, 0.0); n / 2 + 1];
        let mut b = a.clone();
        self.r2c.process(&mut re, &mut a).expect("fft sizes");
        self.r2c.process(&mut im, &mut b).expect("fft sizes");
        for (v, d) in data.iter_mut().enumerate() {
            let (av, bv) = if v <= n / 2 {
                (a[v], b[v])
            } else {
                (a[n - v].conj(), b[n - v].conj())
            };
            *d = Complex::new(av.re - bv.im, av.im + bv.re);
        }
    }

    fn inverse(&self, data: &mut [Complex<f64>]) {
        for d in data.iter_mut() {
            *d = d.conj();
        }
        self.forward(data);
        for d in data.iter_mut() {
            *d = d.conj();
        }
    }
}

/// Convolution of several w x h planes with one kernel (true convolution, origin at element
/// `((kh - 1) / 2, (kw - 1) / 2)`, reflect-101 borders, like scipy's `fftconvolve(..., "same")`
/// on a reflect-padded image), via 2-D real FFTs.
pub(crate) fn convolve_planes(
    planes: &[Vec<f64>],
    w: usize,
    h: usize,
    k: &Plane<f64>,
) -> Vec<Vec<f64>> {
    let (kw, kh) = (k.width(), k.height());
    let (ox, oy) = ((kw - 1) / 2, (kh - 1) / 2);
    // margins must cover the kernel's reach on both sides
    let mx = ox.max(kw - 1 - ox);
    let my = oy.max(kh - 1 - oy);
    let pw = smooth_size(w + 2 * mx);
    let ph = smooth_size(h + 2 * my);
    let nc = pw / 2 + 1;
    let mut planner = RealFftPlanner::<f64>::new();
    let r2c = planner.plan_fft_forward(pw);
    let c2r = planner.plan_fft_inverse(pw);
    let col_fft = ColumnFft::new(&mut planner, ph);

    // forward 2-D transform of a padded real field given by `get(x, y)` over pw x ph;
    // result stored column-major: spectrum[u * ph + v]
    let forward = |get: &(dyn Fn(usize, usize) -> f64 + Sync)| -> Vec<Complex<f64>> {
        let mut rows = vec![Complex::new(0.0, 0.0); ph * nc];
        rows.par_chunks_mut(nc).enumerate().for_each(|(y, out)| {
            let mut inp: Vec<f64> = (0..pw).map(|x| get(x, y)).collect();
            r2c.process(&mut inp, out).expect("fft sizes");
        });
        let mut cols = vec![Complex::new(0.0, 0.0); nc * ph];
        cols.par_chunks_mut(ph).enumerate().for_each(|(u, col)| {
            for (v, c) in col.iter_mut().enumerate() {
                *c = rows[v * nc + u];
            }
            col_fft.forward(col);
        });
        cols
    };

    let kspec = forward(&|x: usize, y: usize| {
        // element (i, j) of the kernel sits at offset (i - ox, j - oy), wrapped
        let i = (x + ox) % pw;
        let j = (y + oy) % ph;
        if i < kw && j < kh {
            k.get(i, j)
        } else {
            0.0
        }
    });
    let norm = 1.0 / (pw * ph) as f64;
    planes
        .iter()
        .map(|src| {
            let get = |x: usize, y: usize| {
                let sx = reflect101(x as i64 - mx as i64, w);
                let sy = reflect101(y as i64 - my as i64, h);
                src[sy * w + sx]
            };
            let mut spec = forward(&get);
            spec.par_chunks_mut(ph).enumerate().for_each(|(u, col)| {
                for (v, c) in col.iter_mut().enumerate() {
                    *c *= kspec[u * ph + v];
                }
                col_fft.inverse(col);
            });
            let mut out = vec![0.0; w * h];
            out.par_chunks_mut(w).enumerate().for_each(|(y, orow)| {
                let py = y + my;
                let mut row: Vec<Complex<f64>> = (0..nc).map(|u| spec[u * ph + py]).collect();
                // the inverse real FFT needs exactly real DC (and Nyquist for even sizes)
                row[0].im = 0.0;
                if pw & 1 == 0 {
                    row[nc - 1].im = 0.0;
                }
                let mut res = vec![0.0; pw];
                c2r.process(&mut row, &mut res).expect("fft sizes");
                for (x, o) in orow.iter_mut().enumerate() {
                    *o = res[x + mx] * norm;
                }
            });
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Plane;

    #[test]
    fn reflect101_indices() {
        let v: Vec<usize> = (-3..8).map(|i| reflect101(i, 4)).collect();
        assert_eq!(v, vec![3, 2, 1, 0, 1, 2, 3, 2, 1, 0, 1]);
    }

    #[test]
    fn fft_convolution_matches_direct() {
        let (w, h) = (23, 17);
        let src: Vec<f64> = (0..w * h).map(|i| ((i * 37) % 11) as f64).collect();
        let k = Plane::from_fn(4, 5, |x, y| (1 + x + 2 * y) as f64);
        let got = &convolve_planes(std::slice::from_ref(&src), w, h, &k)[0];
        let (ox, oy) = (1i64, 2i64);
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for j in 0..5 {
                    for i in 0..4 {
                        let sx = reflect101(x as i64 + ox - i as i64, w);
                        let sy = reflect101(y as i64 + oy - j as i64, h);
                        acc += k.get(i, j) * src[sy * w + sx];
                    }
                }
                // FFT round-off on values of order 1e3: 1e-9 is generous
                assert!((got[y * w + x] - acc).abs() < 1e-9, "{x},{y}");
            }
        }
    }
}
