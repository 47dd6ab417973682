//! The crop [`Method::Default`](super::Method::Default)'s loop runs on: the window with the
//! most strong, well-exposed edges, and its observations on an FFT grid.

use super::guard::plane_low_frequency_change;
use super::observe::{observations, Observations, Window};
use super::prior::{prior_terms, MEASURED_PRECISION};
use super::{DeblurInput, DeblurParams};
use crate::fft::Fft2;
use crate::image::Plane;
use crate::response::weights::taper_high;

/// The top-left corner of the `cw x ch` window of the image with the most strong, well-exposed
/// edges: per 8x8 block, the sum of `|grad log E0|` (clamped) over pixels measured by every
/// frame.
pub(super) fn choose_crop(
    input: &DeblurInput,
    tables: &[[f32; 256]],
    cw: usize,
    ch: usize,
) -> (usize, usize) {
    let (w, h) = (input.initial.width(), input.initial.height());
    if cw >= w && ch >= h {
        return (0, 0);
    }
    let g = input.initial.guide_channel();
    let gc = if input.initial.n_channels() >= 3 {
        1
    } else {
        0
    };
    let bs = 8;
    let (bw, bh) = (w / bs, h / bs);
    let mut score = vec![0.0f64; bw * bh];
    for by in 0..bh {
        for bx in 0..bw {
            let mut s = 0.0;
            for y in by * bs..(by * bs + bs).min(h - 1) {
                for x in bx * bs..(bx * bs + bs).min(w - 1) {
                    let ok = input.frames.iter().enumerate().all(|(i, f)| {
                        let z = f.channels[gc].get(x, y).round().clamp(0.0, 255.0) as usize;
                        input.valid[i].get(x, y) > 0
                            && tables[gc][z] > 0.0
                            && taper_high(f.channels[gc].get(x, y) as f64) > 0.5
                    });
                    if !ok {
                        continue;
                    }
                    let l = |x: usize, y: usize| g.get(x, y).max(1e-12).ln();
                    let d = (l(x + 1, y) - l(x, y)).abs() + (l(x, y + 1) - l(x, y)).abs();
                    s += d.min(1.0) as f64;
                }
            }
            score[by * bw + bx] = s;
        }
    }
    let (nbx, nby) = ((cw / bs).min(bw).max(1), (ch / bs).min(bh).max(1));
    // integral image over blocks
    let mut ii = vec![0.0f64; (bw + 1) * (bh + 1)];
    for y in 0..bh {
        for x in 0..bw {
            ii[(y + 1) * (bw + 1) + x + 1] =
                score[y * bw + x] + ii[y * (bw + 1) + x + 1] + ii[(y + 1) * (bw + 1) + x]
                    - ii[y * (bw + 1) + x];
        }
    }
    let mut best = (f64::MIN, 0, 0);
    for y in 0..=(bh - nby) {
        for x in 0..=(bw - nbx) {
            let s = ii[(y + nby) * (bw + 1) + x + nbx]
                - ii[y * (bw + 1) + x + nbx]
                - ii[(y + nby) * (bw + 1) + x]
                + ii[y * (bw + 1) + x];
            if s > best.0 {
                best = (s, x, y);
            }
        }
    }
    let x = (best.1 * bs).min(w.saturating_sub(cw));
    let y = (best.2 * bs).min(h.saturating_sub(ch));
    (x, y)
}

/// The crop the loop runs on: where it lies in the image, its FFT grid, the guide channel's
/// observations and the latent system's terms there.
pub(super) struct Crop {
    /// Top-left corner of the crop in image pixels.
    pub(super) x: usize,
    pub(super) y: usize,
    /// Size of the crop in image pixels ([`DeblurParams::crop_size`] clamped to the image).
    pub(super) w: usize,
    pub(super) h: usize,
    /// The FFT grid around the crop (a margin of a kernel size and two pixels on each side).
    pub(super) win: Window,
    pub(super) fft: Fft2,
    /// The guide channel's observations on the grid.
    pub(super) obs: Observations,
    /// 1 where a grid pixel lies inside the image (where the crop's equations are valid for
    /// kernel estimation), 0 in the padding.
    pub(super) inside: Vec<f32>,
    /// The prior's gradient weights and the pull towards the merge ([`prior_terms`]).
    pub(super) omega: [Vec<f32>; 2],
    pub(super) mu: Vec<f32>,
    /// The merge on the grid (edges repeated), in units of `scale`: the start of every
    /// latent solve and the target of the pull.
    pub(super) fill: Vec<f32>,
    /// The guide channel and its radiance unit ([`super::observe::percentile99`]).
    pub(super) channel: usize,
    pub(super) scale: f32,
}

impl Crop {
    /// Chooses the crop ([`choose_crop`]) and builds its grid, the observations of channel
    /// `gc` in units of `scale`, and the prior's terms (with [`MEASURED_PRECISION`]).
    pub(super) fn new(
        input: &DeblurInput,
        params: &DeblurParams,
        tables: &[[f32; 256]],
        gc: usize,
        scale: f32,
    ) -> Crop {
        let (w, h) = (input.initial.width(), input.initial.height());
        let r = params.kernel_size / 2;
        let cw = params.crop_size.min(w);
        let ch = params.crop_size.min(h);
        let (cx, cy) = choose_crop(input, tables, cw, ch);
        let win = Window::around(cx, cy, cw, ch, 2 * r + 2);
        let (obs, _) = observations(input, tables, gc, scale, &win, None, None);
        let inside = win.gather(w, h, 0.0, |_, _| 1.0);
        let fft = Fft2::new(win.gw, win.gh);
        let (omega, mu) = prior_terms(&obs, win.gw, win.gh, r, MEASURED_PRECISION);
        let fill = win.gather_clamped(w, h, |x, y| input.initial.channels[gc].get(x, y) / scale);
        Crop {
            x: cx,
            y: cy,
            w: cw,
            h: ch,
            win,
            fft,
            obs,
            inside,
            omega,
            mu,
            fill,
            channel: gc,
            scale,
        }
    }

    /// [`plane_low_frequency_change`] of the grid radiance `e` (in units of `scale`) against
    /// the merge, on the crop's image pixels.
    pub(super) fn low_frequency_change(&self, input: &DeblurInput, e: &[f32]) -> f64 {
        let (cx, cy, gw) = (self.x, self.y, self.win.gw);
        let (x0, y0) = (cx as isize - self.win.x0, cy as isize - self.win.y0);
        let m = &input.initial.channels[self.channel];
        let a = Plane::from_fn(self.w, self.h, |x, y| m.get(cx + x, cy + y));
        let b = Plane::from_fn(self.w, self.h, |x, y| {
            e[(y0 as usize + y) * gw + x0 as usize + x] * self.scale
        });
        plane_low_frequency_change(&a, &b)
    }
}
