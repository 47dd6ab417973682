//! The weighted observations the solves work on: the FFT grid around an image window
//! ([`Window`]), the per-code data weights, and each frame's `B_i` and `W_i` on a window.

use super::DeblurInput;
use crate::fft::next_fast_len;
use crate::image::Plane;
use crate::response::weights::{noise_weight, taper_high, taper_low, NoiseModel};
use crate::response::ResponseCurve;
use rayon::prelude::*;

/// A rectangular window of the image embedded with a margin in an FFT grid.
#[derive(Clone, Copy, Debug)]
pub(super) struct Window {
    /// Top-left of the grid in image coordinates (may be negative).
    pub(super) x0: isize,
    pub(super) y0: isize,
    /// Grid size.
    pub(super) gw: usize,
    pub(super) gh: usize,
}

impl Window {
    /// The window covering image rect `(x, y, w, h)` plus `margin` on each side, grown to a
    /// fast FFT size.
    pub(super) fn around(x: usize, y: usize, w: usize, h: usize, margin: usize) -> Window {
        let gw = next_fast_len(w + 2 * margin);
        let gh = next_fast_len(h + 2 * margin);
        Window {
            x0: x as isize - ((gw - w) / 2) as isize,
            y0: y as isize - ((gh - h) / 2) as isize,
            gw,
            gh,
        }
    }
    /// Copies `f(x, y)` for image pixels inside the grid, `outside` elsewhere.
    pub(super) fn gather(
        &self,
        iw: usize,
        ih: usize,
        outside: f32,
        f: impl Fn(usize, usize) -> f32,
    ) -> Vec<f32> {
        let mut v = vec![outside; self.gw * self.gh];
        self.for_each_inside(iw, ih, |i, x, y| v[i] = f(x, y));
        v
    }
    /// Calls `f(grid index, x, y)` for every grid pixel inside the `iw x ih` image.
    pub(super) fn for_each_inside(
        &self,
        iw: usize,
        ih: usize,
        mut f: impl FnMut(usize, usize, usize),
    ) {
        for gy in 0..self.gh {
            let y = self.y0 + gy as isize;
            if y < 0 || y >= ih as isize {
                continue;
            }
            for gx in 0..self.gw {
                let x = self.x0 + gx as isize;
                if x < 0 || x >= iw as isize {
                    continue;
                }
                f(gy * self.gw + gx, x as usize, y as usize);
            }
        }
    }
    /// Like [`Window::gather`] but replicating the nearest image pixel outside.
    pub(super) fn gather_clamped(
        &self,
        iw: usize,
        ih: usize,
        f: impl Fn(usize, usize) -> f32,
    ) -> Vec<f32> {
        let mut v = vec![0.0; self.gw * self.gh];
        for gy in 0..self.gh {
            let y = (self.y0 + gy as isize).clamp(0, ih as isize - 1) as usize;
            for gx in 0..self.gw {
                let x = (self.x0 + gx as isize).clamp(0, iw as isize - 1) as usize;
                v[gy * self.gw + gx] = f(x, y);
            }
        }
        v
    }
}

/// Per channel, per code: the data weight of a code before the exposure factor.
pub(super) fn weight_tables(curve: &ResponseCurve, noise: &NoiseModel) -> Vec<[f32; 256]> {
    curve
        .g
        .iter()
        .map(|g| {
            let mut t = [0.0f32; 256];
            let w255 = noise_weight(g, 128, noise);
            for (z, v) in t.iter_mut().enumerate() {
                *v = (taper_low(z as f64) * noise_weight(g, z, noise) / w255) as f32;
            }
            t
        })
        .collect()
}

/// Observations of one channel on a window: `B_i / scale` and normalised weights.
pub(super) struct Observations {
    pub(super) b: Vec<Vec<f32>>,
    pub(super) w: Vec<Vec<f32>>,
}

/// Builds the weighted observations of channel `c` on `win`. Weights: zero outside the image,
/// at invalid pixels and at clipped codes (the high taper uses the largest code over the
/// channels); elsewhere the noise model's inverse variance times `exposure^2`. They are
/// normalised so that the mean over the window's image pixels of `sum_i W_i` is 1 (`wnorm`
/// returns the factor so that other windows can share it when given). Written into
/// `reuse`'s vectors where given (an earlier channel's observations on the same window): the
/// same values, without fresh pages for every channel of the full-resolution solve (a page
/// fault per 4 KiB of ten image-sized grids).
pub(super) fn observations(
    input: &DeblurInput,
    tables: &[[f32; 256]],
    c: usize,
    scale: f32,
    win: &Window,
    wnorm: Option<f64>,
    reuse: Option<Observations>,
) -> (Observations, f64) {
    let (iw, ih) = (input.initial.width(), input.initial.height());
    let n = input.frames.len();
    let len = win.gw * win.gh;
    let (mut b, mut w) = match reuse {
        Some(o) if o.b.len() == n => (o.b, o.w),
        _ => (vec![Vec::new(); n], vec![Vec::new(); n]),
    };
    // frames in parallel (each gather is independent; the same values for any thread count)
    b.par_iter_mut()
        .zip(w.par_iter_mut())
        .enumerate()
        .for_each(|(i, (bi, wi))| {
            let f = &input.frames[i];
            let e = input.exposures[i];
            let ch = &f.channels[c];
            let e2 = (e * e) as f32;
            let es = e as f32 * scale;
            // both grids in one pass over the window's rows (slices: no per-pixel bounds
            // checks or closure calls); the same values as gathering them one by one
            for v in [&mut *bi, &mut *wi] {
                v.clear();
                v.resize(len, 0.0);
            }
            let x0 = win.x0.max(0) as usize;
            let x1 = ((win.x0 + win.gw as isize).min(iw as isize)).max(0) as usize;
            if x1 <= x0 {
                return;
            }
            let gx0 = (x0 as isize - win.x0) as usize;
            let valid = input.valid[i].data();
            for gy in 0..win.gh {
                let y = win.y0 + gy as isize;
                if y < 0 || y >= ih as isize {
                    continue;
                }
                let y = y as usize;
                let row = gy * win.gw + gx0..gy * win.gw + gx0 + (x1 - x0);
                let src = y * iw + x0..y * iw + x1;
                let codes = &ch.data()[src.clone()];
                for (o, &z) in bi[row.clone()].iter_mut().zip(codes) {
                    *o = input.curve.exposure(c, z) / es;
                }
                let planes: Vec<&[f32]> =
                    f.channels.iter().map(|p| &p.data()[src.clone()]).collect();
                for (k, (o, (&z, &ok))) in wi[row]
                    .iter_mut()
                    .zip(codes.iter().zip(&valid[src.clone()]))
                    .enumerate()
                {
                    if ok == 0 {
                        continue;
                    }
                    let zmax = planes.iter().map(|p| p[k]).fold(0.0f32, f32::max);
                    let zi = z.round().clamp(0.0, 255.0) as usize;
                    *o = tables[c][zi] * taper_high(zmax as f64) as f32 * e2;
                }
            }
        });
    let norm = wnorm.unwrap_or_else(|| {
        let mut s = 0.0f64;
        let mut cnt = 0usize;
        win.for_each_inside(iw, ih, |i, _, _| {
            cnt += 1;
            for wi in &w {
                s += wi[i] as f64;
            }
        });
        if s > 0.0 {
            cnt as f64 / s
        } else {
            1.0
        }
    });
    w.par_iter_mut().for_each(|wi| {
        for v in wi.iter_mut() {
            *v = (*v as f64 * norm) as f32;
        }
    });
    (Observations { b, w }, norm)
}

/// The 99th percentile of the positive finite values (the radiance unit of the solves).
pub(super) fn percentile99(p: &Plane<f32>) -> f32 {
    let mut v: Vec<f32> = p
        .data()
        .iter()
        .cloned()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    if v.is_empty() {
        return 1.0;
    }
    let k = ((v.len() - 1) as f64 * 0.99) as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    x.max(1e-20)
}
