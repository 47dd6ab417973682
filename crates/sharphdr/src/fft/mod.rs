//! Real 2-D FFTs with plans made once per padded size.
//!
//! [`Fft2`] holds the plans for one `width x height` grid and is reused for every transform
//! of that size (pad first: [`next_fast_len`] gives sizes of the form `2^a 3^b 5^c`).
//!
//! Conventions, written down once:
//! - The forward transform is unnormalised, `X(k) = sum_x x(p) e^{-2 pi i k.p / N}`; the
//!   inverse divides by `width * height`, so `inverse(forward(x)) = x`.
//! - A spectrum holds `height * (width / 2 + 1)` complex values (the other half is the complex
//!   conjugate), stored **column-major**: index `kx * height + ky`. Point-wise products of two
//!   spectra of the same [`Fft2`] do not depend on the layout.
//! - Kernels are placed with their centre at pixel (0, 0), wrapping around ([`Fft2::kernel_spectrum`]),
//!   so multiplying spectra is a circular convolution with no shift.
//!
//! The rows are real FFTs (`realfft`); the half spectrum is transposed in cache-sized tiles so
//! that the columns are contiguous, a band of columns at a time, and each band's columns are
//! complex FFTs (`rustfft`) while the band is still in cache. The inverse transforms the
//! columns in place, then gathers each row's half spectrum from them, eight rows at a time
//! (a cache line of each column), for its real inverse FFT. Rows, bands and columns run in
//! parallel (rayon); every row and column is transformed independently, so the result does
//! not depend on the number of threads.

pub(crate) mod real64;

use crate::image::Plane;
use rayon::prelude::*;
use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::{Fft, FftPlanner};
use std::sync::{Arc, Mutex};

/// `Complex<f32>`, the spectrum element.
pub type C32 = Complex<f32>;

/// The smallest `n' >= n` whose only prime factors are 2, 3 and 5 (`n' >= 1`).
pub fn next_fast_len(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut r = m;
        for p in [2, 3, 5] {
            while r.is_multiple_of(p) {
                r /= p;
            }
        }
        if r == 1 {
            return m;
        }
        m += 1;
    }
}

/// Plans for real 2-D FFTs of one size, reused for every transform of that size.
pub struct Fft2 {
    width: usize,
    height: usize,
    row_fwd: Arc<dyn RealToComplex<f32>>,
    row_inv: Arc<dyn ComplexToReal<f32>>,
    col_fwd: Arc<dyn Fft<f32>>,
    col_inv: Arc<dyn Fft<f32>>,
    /// Spare half-spectrum buffers for the transposes (a fresh 10 MB allocation per transform
    /// costs page faults; its contents never matter, every value is overwritten).
    spare: Mutex<Vec<Vec<C32>>>,
}

impl std::fmt::Debug for Fft2 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Fft2({}x{})", self.width, self.height)
    }
}

/// Side of the square tiles of the transposes (complex values): 32 x 32 x 8 bytes = 8 KiB,
/// so a source and a destination tile stay in L1.
const TILE: usize = 32;

/// Columns per parallel task of the column transforms.
const COLS_PER_TASK: usize = 16;

/// One band of a tiled transpose: `out[dc * rows + r] = src[r * cols + c0 + dc]` for the
/// `out.len() / rows` columns from `c0` of a `rows x cols` row-major `src`; 8 x 8 blocks go
/// through registers (one bounds check per block row).
fn transpose_band(src: &[C32], out: &mut [C32], c0: usize, rows: usize, cols: usize) {
    const B: usize = 8;
    let nc = out.len() / rows;
    let (rb, cb) = (rows / B * B, nc / B * B);
    for r0 in (0..rb).step_by(B) {
        for dc0 in (0..cb).step_by(B) {
            let mut blk = [[C32::new(0.0, 0.0); B]; B];
            for (k, b) in blk.iter_mut().enumerate() {
                let o = (r0 + k) * cols + c0 + dc0;
                b.copy_from_slice(&src[o..o + B]);
            }
            let mut t = [[C32::new(0.0, 0.0); B]; B];
            for (k, b) in blk.iter().enumerate() {
                for (j, &v) in b.iter().enumerate() {
                    t[j][k] = v;
                }
            }
            for (j, tj) in t.iter().enumerate() {
                let o = (dc0 + j) * rows + r0;
                out[o..o + B].copy_from_slice(tj);
            }
        }
    }
    // ragged edges
    for r in 0..rows {
        let from = if r < rb { cb } else { 0 };
        for dc in from..nc {
            out[dc * rows + r] = src[r * cols + c0 + dc];
        }
    }
}

/// A point-wise pass run on a band of spectrum columns before its column transforms:
/// `(offset of the band in the spectrum, band)`.
type BandPre<'a> = dyn Fn(usize, &mut [C32]) + Sync + 'a;
/// A point-wise pass run on a band of spectrum columns after its column transforms, with the
/// same range of a second spectrum-sized buffer: `(offset, band, other)`.
type BandPost<'a> = dyn Fn(usize, &mut [C32], &mut [C32]) + Sync + 'a;

/// Rows per parallel task of the inverse transform's row pass: they read the column-major
/// spectrum a cache line (8 values of a column) at a time.
const ROWS_PER_TASK: usize = 8;

impl Fft2 {
    /// Plans for a `width x height` grid (both >= 1; use [`next_fast_len`] for speed).
    pub fn new(width: usize, height: usize) -> Self {
        assert!(width >= 1 && height >= 1, "Fft2 size must be positive");
        let mut planner = RealFftPlanner::<f32>::new();
        let mut cplanner = FftPlanner::<f32>::new();
        Fft2 {
            width,
            height,
            row_fwd: planner.plan_fft_forward(width),
            row_inv: planner.plan_fft_inverse(width),
            col_fwd: cplanner.plan_fft_forward(height),
            col_inv: cplanner.plan_fft_inverse(height),
            spare: Mutex::new(Vec::new()),
        }
    }
    /// Grid width (pixels).
    pub fn width(&self) -> usize {
        self.width
    }
    /// Grid height (pixels).
    pub fn height(&self) -> usize {
        self.height
    }
    /// Number of complex values in a spectrum: `height * (width / 2 + 1)`.
    pub fn spectrum_len(&self) -> usize {
        self.height * (self.width / 2 + 1)
    }
    /// A zero spectrum of the right length.
    pub fn new_spectrum(&self) -> Vec<C32> {
        vec![C32::new(0.0, 0.0); self.spectrum_len()]
    }

    fn take_buffer(&self) -> Vec<C32> {
        let spare = self.spare.lock().ok().and_then(|mut v| v.pop());
        spare.unwrap_or_else(|| self.new_spectrum())
    }
    fn give_buffer(&self, b: Vec<C32>) {
        if let Ok(mut v) = self.spare.lock() {
            if v.len() < 4 {
                v.push(b);
            }
        }
    }

    /// Forward transform of `input` (`width * height` values, row-major) into `out`
    /// (`spectrum_len()` values, column-major).
    pub fn forward(&self, input: &[f32], out: &mut [C32]) {
        self.forward_rows(input, |_| true, out)
    }

    /// [`Fft2::forward`] of an input that is zero outside the rows where `nonzero(y)` holds:
    /// the other rows' transforms (zero) are not computed. The same values as `forward`
    /// (at most the sign of a zero differs).
    pub fn forward_rows(
        &self,
        input: &[f32],
        nonzero: impl Fn(usize) -> bool + Sync,
        out: &mut [C32],
    ) {
        self.forward_impl(input, nonzero, out, None);
    }

    fn forward_impl(
        &self,
        input: &[f32],
        nonzero: impl Fn(usize) -> bool + Sync,
        out: &mut [C32],
        extra: Option<(&mut [C32], &BandPost<'_>)>,
    ) {
        let (w, h) = (self.width, self.height);
        let wc = w / 2 + 1;
        assert_eq!(input.len(), w * h, "Fft2::forward input length");
        assert_eq!(out.len(), h * wc, "Fft2::forward output length");
        // rows: real -> half spectrum, row-major temp
        let mut temp = self.take_buffer();
        temp.par_chunks_mut(wc).enumerate().for_each_init(
            || (vec![0.0f32; w], self.row_fwd.make_scratch_vec()),
            |(buf, scratch), (y, row)| {
                if !nonzero(y) {
                    row.fill(C32::new(0.0, 0.0));
                    return;
                }
                buf.copy_from_slice(&input[y * w..(y + 1) * w]);
                self.row_fwd
                    .process_with_scratch(buf, row, scratch)
                    .expect("row fft sizes");
            },
        );
        // the columns, a band at a time: transposed into `out` (column-major) and
        // transformed while the band is in cache (then handed to `post` with the same range
        // of `extra`)
        let plan = &self.col_fwd;
        let columns = |scratch: &mut Vec<C32>, band: usize, cols: &mut [C32]| {
            transpose_band(&temp, cols, band * TILE, h, wc);
            if h > 1 {
                plan.process_with_scratch(cols, scratch);
            }
        };
        let scratch = || vec![C32::new(0.0, 0.0); plan.get_inplace_scratch_len()];
        match extra {
            None => out
                .par_chunks_mut(TILE * h)
                .enumerate()
                .for_each_init(scratch, |sc, (band, cols)| columns(sc, band, cols)),
            Some((extra, post)) => {
                assert_eq!(
                    extra.len(),
                    out.len(),
                    "Fft2::forward_rows_then extra length"
                );
                out.par_chunks_mut(TILE * h)
                    .zip(extra.par_chunks_mut(TILE * h))
                    .enumerate()
                    .for_each_init(scratch, |sc, (band, (cols, ex))| {
                        columns(sc, band, cols);
                        post(band * TILE * h, cols, ex);
                    })
            }
        }
        self.give_buffer(temp);
    }

    /// [`Fft2::forward_rows`], then `post(offset, band, extra_band)` on each band of the
    /// spectrum (a run of whole columns, `offset` the spectrum index of its first value) and
    /// the same range of `extra` (a spectrum-sized buffer), while the band is in cache: a
    /// point-wise product or accumulation fused into the transform. The same values as the
    /// transform followed by the same point-wise pass.
    pub fn forward_rows_then(
        &self,
        input: &[f32],
        nonzero: impl Fn(usize) -> bool + Sync,
        out: &mut [C32],
        extra: &mut [C32],
        post: impl Fn(usize, &mut [C32], &mut [C32]) + Sync,
    ) {
        self.forward_impl(input, nonzero, out, Some((extra, &post)));
    }

    /// Inverse transform of `spec` (destroyed) into `out` (`width * height`, row-major),
    /// divided by `width * height`.
    pub fn inverse(&self, spec: &mut [C32], out: &mut [f32]) {
        self.inverse_rows(spec, |_| true, out)
    }

    /// [`Fft2::inverse`] computing only the output rows where `wanted(y)` holds (the others
    /// are left as they were): the same values there, bit for bit.
    pub fn inverse_rows(
        &self,
        spec: &mut [C32],
        wanted: impl Fn(usize) -> bool + Sync,
        out: &mut [f32],
    ) {
        self.inverse_impl(spec, None, wanted, out)
    }

    /// [`Fft2::inverse_rows`] of the spectrum that `pre(offset, band)` writes into each band
    /// of `spec` (a run of whole columns, `offset` the spectrum index of its first value)
    /// just before the band's column transforms, while it is in cache: a point-wise product
    /// fused into the transform. The same values as that pass followed by the transform.
    pub fn inverse_rows_from(
        &self,
        spec: &mut [C32],
        pre: impl Fn(usize, &mut [C32]) + Sync,
        wanted: impl Fn(usize) -> bool + Sync,
        out: &mut [f32],
    ) {
        self.inverse_impl(spec, Some(&pre), wanted, out)
    }

    fn inverse_impl(
        &self,
        spec: &mut [C32],
        pre: Option<&BandPre<'_>>,
        wanted: impl Fn(usize) -> bool + Sync,
        out: &mut [f32],
    ) {
        let (w, h) = (self.width, self.height);
        let wc = w / 2 + 1;
        assert_eq!(spec.len(), h * wc, "Fft2::inverse input length");
        assert_eq!(out.len(), w * h, "Fft2::inverse output length");
        self.columns(spec, true, pre);
        let spec = &*spec;
        let norm = 1.0 / (w as f32 * h as f32);
        // rows, ROWS_PER_TASK at a time: each row's half spectrum gathered from the
        // column-major spectrum (no transposed copy of it), then a real inverse FFT
        out.par_chunks_mut(w * ROWS_PER_TASK)
            .enumerate()
            .for_each_init(
                || {
                    (
                        vec![C32::new(0.0, 0.0); wc * ROWS_PER_TASK],
                        self.row_inv.make_scratch_vec(),
                    )
                },
                |(bufs, scratch), (block, rows)| {
                    let y0 = block * ROWS_PER_TASK;
                    let n = rows.len() / w;
                    if !(y0..y0 + n).any(&wanted) {
                        return;
                    }
                    for kx in 0..wc {
                        let col = &spec[kx * h + y0..kx * h + y0 + n];
                        for (j, &v) in col.iter().enumerate() {
                            bufs[j * wc + kx] = v;
                        }
                    }
                    for (j, (row, buf)) in rows.chunks_mut(w).zip(bufs.chunks_mut(wc)).enumerate() {
                        if !wanted(y0 + j) {
                            continue;
                        }
                        // a Hermitian spectrum has real DC (and Nyquist) terms; drop rounding
                        // residue
                        buf[0].im = 0.0;
                        if w % 2 == 0 {
                            buf[wc - 1].im = 0.0;
                        }
                        self.row_inv
                            .process_with_scratch(buf, row, scratch)
                            .expect("row ifft sizes");
                        for v in row.iter_mut() {
                            *v *= norm;
                        }
                    }
                },
            );
    }

    /// Complex FFT of every column (length `height`, contiguous in the column-major
    /// spectrum) in place, forward or unnormalised backward.
    /// `pre(offset, chunk)`, where given, runs on each chunk of columns first.
    fn columns(&self, spec: &mut [C32], inverse: bool, pre: Option<&BandPre<'_>>) {
        let h = self.height;
        let plan = if inverse {
            &self.col_inv
        } else {
            &self.col_fwd
        };
        spec.par_chunks_mut(h * COLS_PER_TASK)
            .enumerate()
            .for_each_init(
                || vec![C32::new(0.0, 0.0); plan.get_inplace_scratch_len()],
                |scratch, (i, cols)| {
                    if let Some(pre) = pre {
                        pre(i * h * COLS_PER_TASK, cols);
                    }
                    if h > 1 {
                        plan.process_with_scratch(cols, scratch);
                    }
                },
            );
    }

    /// The spectrum of a `ksize x ksize` kernel (row-major, odd `ksize`, `ksize <= width` and
    /// `<= height`) placed with its centre at pixel (0, 0), wrapping around.
    pub fn kernel_spectrum(&self, kernel: &[f32], ksize: usize) -> Vec<C32> {
        let (w, h) = (self.width, self.height);
        assert_eq!(kernel.len(), ksize * ksize, "kernel length");
        assert!(ksize <= w && ksize <= h, "kernel larger than the FFT grid");
        let r = (ksize / 2) as isize;
        let mut buf = vec![0.0f32; w * h];
        for ky in 0..ksize {
            for kx in 0..ksize {
                let x = (kx as isize - r).rem_euclid(w as isize) as usize;
                let y = (ky as isize - r).rem_euclid(h as isize) as usize;
                buf[y * w + x] += kernel[ky * ksize + kx];
            }
        }
        let mut out = self.new_spectrum();
        // only the kernel's rows (wrapped around row 0) are non-zero
        self.forward_rows(&buf, |y| wrapped_distance(y, h) <= r as usize, &mut out);
        out
    }

    /// Circular convolution of `input` (row-major, grid size) with the spectrum `kspec`
    /// (conjugated first when `correlate`, giving the adjoint), into `out`.
    pub fn convolve_with(&self, input: &[f32], kspec: &[C32], correlate: bool, out: &mut [f32]) {
        let mut s = self.new_spectrum();
        self.forward(input, &mut s);
        multiply(&mut s, kspec, correlate);
        self.inverse(&mut s, out);
    }
}

/// Per row of a row-major grid `width` wide, whether any value is non-zero (the rows that
/// [`Fft2::forward_rows`] of it, or of a product with it, must transform).
pub fn nonzero_rows(v: &[f32], width: usize) -> Vec<bool> {
    v.chunks(width.max(1))
        .map(|r| r.iter().any(|&x| x != 0.0))
        .collect()
}

/// The circular distance of row (or column) `y` from 0 on a grid of `n`.
pub fn wrapped_distance(y: usize, n: usize) -> usize {
    y.min(n - y)
}

/// `a *= b` (or `a *= conj(b)` when `conj_b`), element-wise.
pub fn multiply(a: &mut [C32], b: &[C32], conj_b: bool) {
    assert_eq!(a.len(), b.len());
    a.par_chunks_mut(4096)
        .zip(b.par_chunks(4096))
        .for_each(|(a, b)| {
            for (x, y) in a.iter_mut().zip(b) {
                *x *= if conj_b { y.conj() } else { *y };
            }
        });
}

/// Linear ("same" size, zero outside) convolution of `img` with a `ksize x ksize` kernel
/// (odd `ksize`, row-major), by FFT on a zero-padded fast-size grid:
/// `out(x, y) = sum_{u,v} k(u, v) img(x - u + r, y - v + r)`, `r = ksize / 2`.
pub fn convolve_same(img: &Plane<f32>, kernel: &[f32], ksize: usize) -> Plane<f32> {
    let c = SameConvolver::new(img.width(), img.height(), kernel, ksize);
    Plane::from_vec(img.width(), img.height(), c.apply(img.data()))
}

/// [`convolve_same`] with one kernel for many `w x h` images: the plan and the kernel's
/// spectrum made once.
pub struct SameConvolver {
    fft: Fft2,
    spec: Vec<C32>,
    w: usize,
    h: usize,
}

impl SameConvolver {
    /// For `w x h` images and a `ksize x ksize` kernel (odd `ksize`, row-major).
    pub fn new(w: usize, h: usize, kernel: &[f32], ksize: usize) -> Self {
        let r = ksize / 2;
        let pw = next_fast_len(w + 2 * r).max(ksize);
        let ph = next_fast_len(h + 2 * r).max(ksize);
        let fft = Fft2::new(pw, ph);
        let spec = fft.kernel_spectrum(kernel, ksize);
        SameConvolver { fft, spec, w, h }
    }

    /// The convolution of the row-major `w x h` image `v`.
    pub fn apply(&self, v: &[f32]) -> Vec<f32> {
        let (w, pw) = (self.w, self.fft.width());
        let mut buf = vec![0.0f32; pw * self.fft.height()];
        for y in 0..self.h {
            buf[y * pw..y * pw + w].copy_from_slice(&v[y * w..(y + 1) * w]);
        }
        let mut out = vec![0.0f32; buf.len()];
        self.fft.convolve_with(&buf, &self.spec, false, &mut out);
        let mut res = vec![0.0f32; w * self.h];
        for y in 0..self.h {
            res[y * w..(y + 1) * w].copy_from_slice(&out[y * pw..y * pw + w]);
        }
        res
    }
}

/// The same convolution as [`convolve_same`], computed directly (O(w h k^2); for tests).
pub fn convolve_naive(img: &Plane<f32>, kernel: &[f32], ksize: usize) -> Plane<f32> {
    let (w, h) = (img.width() as isize, img.height() as isize);
    let r = (ksize / 2) as isize;
    Plane::from_fn(img.width(), img.height(), |x, y| {
        let mut s = 0.0f64;
        for v in 0..ksize as isize {
            for u in 0..ksize as isize {
                let (sx, sy) = (x as isize - (u - r), y as isize - (v - r));
                if sx >= 0 && sy >= 0 && sx < w && sy < h {
                    s += kernel[(v * ksize as isize + u) as usize] as f64
                        * img.get(sx as usize, sy as usize) as f64;
                }
            }
        }
        s as f32
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The row-restricted transforms give the full transforms' values: the forward one of an
    /// input that is zero outside the given rows (up to the sign of zeros), the inverse one on
    /// the rows asked for (bit for bit), on even and odd grids, with the kernels' wrapped rows.
    #[test]
    fn row_restricted_transforms_match_the_full_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (w, h, r) in [
            (48usize, 40usize, 3usize),
            (45, 27, 7),
            (16, 15, 7),
            (30, 9, 4),
        ] {
            let fft = Fft2::new(w, h);
            let near = |y: usize| wrapped_distance(y, h) <= r;
            let input: Vec<f32> = (0..w * h)
                .map(|i| {
                    if near(i / w) {
                        rng.gen_range(-1.0..1.0)
                    } else {
                        0.0
                    }
                })
                .collect();
            let (mut a, mut b) = (fft.new_spectrum(), fft.new_spectrum());
            fft.forward(&input, &mut a);
            fft.forward_rows(&input, near, &mut b);
            assert!(a.iter().zip(&b).all(|(x, y)| x == y), "{w}x{h} forward");
            let mut spec: Vec<C32> = a.clone();
            let mut spec2 = spec.clone();
            let mut full = vec![0.0f32; w * h];
            let mut part = vec![7.0f32; w * h];
            fft.inverse(&mut spec, &mut full);
            fft.inverse_rows(&mut spec2, near, &mut part);
            for y in 0..h {
                for x in 0..w {
                    let (f, p) = (full[y * w + x], part[y * w + x]);
                    if near(y) {
                        assert_eq!(f.to_bits(), p.to_bits(), "{w}x{h} inverse at {x},{y}");
                    } else {
                        assert_eq!(p, 7.0, "{w}x{h}: row {y} was not to be written");
                    }
                }
            }
        }
    }

    /// The fused point-wise passes give the values of the pass and the transform run apart:
    /// `inverse_rows_from` of `pre` = `pre` over the whole spectrum, then `inverse`;
    /// `forward_rows_then` of `post` = `forward`, then `post` over the whole spectrum.
    #[test]
    fn fused_passes_match_the_separate_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for (w, h) in [(48usize, 40usize), (45, 27), (30, 9)] {
            let fft = Fft2::new(w, h);
            let mut spec_of = |_: ()| -> Vec<C32> {
                let x: Vec<f32> = (0..w * h).map(|_| rng.gen_range(-1.0..1.0)).collect();
                let mut s = fft.new_spectrum();
                fft.forward(&x, &mut s);
                s
            };
            let (a, b) = (spec_of(()), spec_of(()));
            // inverse of a * b
            let mut ab: Vec<C32> = a.iter().zip(&b).map(|(x, y)| x * y).collect();
            let mut want = vec![0.0f32; w * h];
            fft.inverse(&mut ab, &mut want);
            let mut scratch = fft.new_spectrum();
            let mut got = vec![0.0f32; w * h];
            fft.inverse_rows_from(
                &mut scratch,
                |o, band| {
                    for (j, s) in band.iter_mut().enumerate() {
                        *s = a[o + j] * b[o + j];
                    }
                },
                |_| true,
                &mut got,
            );
            assert!(
                want.iter()
                    .zip(&got)
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "{w}x{h} inverse_rows_from"
            );
            // acc + forward(x) * conj(b)
            let x: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 11) as f32 - 5.0).collect();
            let mut fx = fft.new_spectrum();
            fft.forward(&x, &mut fx);
            let want: Vec<C32> = a
                .iter()
                .zip(fx.iter().zip(&b))
                .map(|(&c, (&s, &k))| c + s * k.conj())
                .collect();
            let mut acc = a.clone();
            let mut out = fft.new_spectrum();
            fft.forward_rows_then(
                &x,
                |_| true,
                &mut out,
                &mut acc,
                |o, band, acc| {
                    for (j, (c, &s)) in acc.iter_mut().zip(band.iter()).enumerate() {
                        *c += s * b[o + j].conj();
                    }
                },
            );
            assert_eq!(out, fx, "{w}x{h} forward_rows_then transform");
            assert_eq!(acc, want, "{w}x{h} forward_rows_then pass");
        }
    }

    #[test]
    fn fast_len() {
        assert_eq!(next_fast_len(0), 1);
        assert_eq!(next_fast_len(7), 8);
        assert_eq!(next_fast_len(11), 12);
        assert_eq!(next_fast_len(31), 32);
        assert_eq!(next_fast_len(97), 100);
        assert_eq!(next_fast_len(1025), 1080);
    }

    #[test]
    fn roundtrip_and_parseval_odd_even_sizes() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for &(w, h) in &[(8, 6), (15, 9), (1, 5), (12, 1), (30, 45)] {
            let x: Vec<f32> = (0..w * h).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let fft = Fft2::new(w, h);
            let mut s = fft.new_spectrum();
            fft.forward(&x, &mut s);
            // DC term equals the sum
            let sum: f32 = x.iter().sum();
            assert!((s[0].re - sum).abs() < 1e-3 && s[0].im.abs() < 1e-3);
            let mut y = vec![0.0; w * h];
            fft.inverse(&mut s, &mut y);
            let err = x
                .iter()
                .zip(&y)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            // f32 FFT of <= 1350 values: rounding ~1e-6 relative, 1e-4 leaves a wide margin
            assert!(err < 1e-4, "{w}x{h}: roundtrip error {err}");
        }
    }

    #[test]
    fn fft_convolution_matches_naive() {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        for &(w, h, k) in &[(37, 23, 5), (64, 50, 9), (20, 31, 15)] {
            let img = Plane::from_fn(w, h, |_, _| rng.gen_range(0.0f32..1.0));
            let mut kern: Vec<f32> = (0..k * k).map(|_| rng.gen_range(0.0f32..1.0)).collect();
            // an asymmetric kernel catches flips and off-by-one shifts
            kern[0] += 5.0;
            let s: f32 = kern.iter().sum();
            kern.iter_mut().for_each(|v| *v /= s);
            let a = convolve_same(&img, &kern, k);
            let b = convolve_naive(&img, &kern, k);
            let err = a
                .data()
                .iter()
                .zip(b.data())
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max);
            // values are O(1); f32 FFT rounding is ~1e-6, 1e-4 is generous but catches any
            // misplacement (which gives O(0.1) errors)
            assert!(err < 1e-4, "{w}x{h} k{k}: max error {err}");
        }
    }

    #[test]
    fn correlation_is_the_adjoint() {
        // <K x, y> = <x, K^T y> for the circular operators
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (w, h, k) = (24, 18, 7);
        let fft = Fft2::new(w, h);
        let kern: Vec<f32> = (0..k * k).map(|_| rng.gen_range(0.0f32..1.0)).collect();
        let ks = fft.kernel_spectrum(&kern, k);
        let x: Vec<f32> = (0..w * h).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let y: Vec<f32> = (0..w * h).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut kx = vec![0.0; w * h];
        let mut kty = vec![0.0; w * h];
        fft.convolve_with(&x, &ks, false, &mut kx);
        fft.convolve_with(&y, &ks, true, &mut kty);
        let a: f64 = kx.iter().zip(&y).map(|(a, b)| (a * b) as f64).sum();
        let b: f64 = x.iter().zip(&kty).map(|(a, b)| (a * b) as f64).sum();
        assert!((a - b).abs() < 1e-3 * a.abs().max(1.0), "{a} vs {b}");
    }
}
