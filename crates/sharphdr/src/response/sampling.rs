//! Choosing sample pixels: flat, unclipped, valid in every frame, spread over the codes.
//!
//! The paper (3.5) takes samples from the regions of the mid-exposed reference frame that are
//! not on edges, so that residual misalignment (~0.5 px) and different blur between frames do
//! not corrupt the response fit. Here: the reference channel is blurred slightly (Gaussian,
//! sigma 1 px), its gradient magnitude computed (central differences), and within each band of
//! reference codes only the flattest quarter of pixels are candidates. Candidates must be
//! valid in every aligned frame and unclipped in the reference (codes 1..=254 in that
//! channel). The bands (16 codes each) get equal shares of the samples, so that the dark and
//! bright ends are as well sampled as the mid tones; a share a band cannot fill goes to the
//! others. The choice within a band is random with a seeded ChaCha generator: deterministic.

use crate::image::{Image, Plane};
use rand::SeedableRng;

/// Width of a stratification band in codes.
const BAND: usize = 16;
/// Fraction of the pixels of a band (the flattest) that are candidates.
const FLAT_FRACTION: f64 = 0.25;

/// Blurs a plane with a separable Gaussian of sigma 1 px (radius 3), clamped borders.
fn blur1(p: &Plane<f32>) -> Plane<f32> {
    let k: Vec<f32> = {
        let raw: Vec<f32> = (-3i32..=3).map(|d| (-(d * d) as f32 / 2.0).exp()).collect();
        let s: f32 = raw.iter().sum();
        raw.into_iter().map(|v| v / s).collect()
    };
    let (w, h) = (p.width(), p.height());
    let mut tmp = Plane::<f32>::new(w, h);
    for y in 0..h {
        let src = p.row(y);
        let dst = tmp.row_mut(y);
        for (x, d) in dst.iter_mut().enumerate() {
            let mut acc = 0.0;
            for (j, kv) in k.iter().enumerate() {
                let xx = (x as isize + j as isize - 3).clamp(0, w as isize - 1) as usize;
                acc += kv * src[xx];
            }
            *d = acc;
        }
    }
    let mut out = Plane::<f32>::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (j, kv) in k.iter().enumerate() {
                let yy = (y as isize + j as isize - 3).clamp(0, h as isize - 1) as usize;
                acc += kv * tmp.get(x, yy);
            }
            out.set(x, y, acc);
        }
    }
    out
}

/// Squared gradient magnitude by central differences (one-sided at the borders).
fn grad2(p: &Plane<f32>) -> Plane<f32> {
    let (w, h) = (p.width(), p.height());
    Plane::from_fn(w, h, |x, y| {
        let (x0, x1) = (x.saturating_sub(1), (x + 1).min(w - 1));
        let (y0, y1) = (y.saturating_sub(1), (y + 1).min(h - 1));
        let gx = (p.get(x1, y) - p.get(x0, y)) / (x1 - x0).max(1) as f32;
        let gy = (p.get(x, y1) - p.get(x, y0)) / (y1 - y0).max(1) as f32;
        gx * gx + gy * gy
    })
}

/// Squared gradient magnitude of the slightly blurred guide channel (green, or the only
/// channel) of the reference frame: the flatness map shared by every channel's selection.
pub fn flatness(reference: &Image) -> Plane<f32> {
    grad2(&blur1(reference.guide_channel()))
}

/// Picks up to `n` sample pixel indices (`y * width + x`) for channel `channel`: flat in the
/// reference frame (`flat` from [`flatness`]), valid in every frame, unclipped in the
/// reference, spread over the codes of that channel. On large frames only a regular grid of
/// about 400 000 candidate pixels is considered (more only cost time). The result is sorted and
/// deterministic for a given `seed`. Returns fewer than `n` when there are not enough
/// candidates (possibly none).
pub fn select(
    frames: &[Image],
    valid: &[Plane<u8>],
    reference: usize,
    flat: &Plane<f32>,
    channel: usize,
    n: usize,
    seed: u64,
) -> Vec<usize> {
    let refp = &frames[reference].channels[channel];
    let (w, h) = (refp.width(), refp.height());
    let g2 = flat;
    let stride = (((w * h) as f64 / 400_000.0).sqrt().floor() as usize).max(1);
    let nb = 256usize.div_ceil(BAND);
    let mut bands: Vec<Vec<(f32, usize)>> = vec![Vec::new(); nb];
    // one pixel in from the border: the gradient there is one-sided
    for y in (1..h.saturating_sub(1)).step_by(stride) {
        for x in (1..w.saturating_sub(1)).step_by(stride) {
            let idx = y * w + x;
            let z = refp.data()[idx].round();
            if !(1.0..=254.0).contains(&z) {
                continue;
            }
            if valid.iter().any(|v| v.data()[idx] == 0) {
                continue;
            }
            bands[z as usize / BAND].push((g2.data()[idx], idx));
        }
    }
    // the flattest fraction of each band
    for b in bands.iter_mut() {
        let keep = ((b.len() as f64 * FLAT_FRACTION).ceil() as usize).min(b.len());
        if keep > 0 && keep < b.len() {
            // a total order (gradient, then index): the kept set does not depend on the input
            // order; then by index, so that the sampling below is reproducible
            b.select_nth_unstable_by(keep - 1, |a, c| a.0.total_cmp(&c.0).then(a.1.cmp(&c.1)));
            b.truncate(keep);
            b.sort_unstable_by_key(|p| p.1);
        }
    }
    // equal shares, leftovers redistributed to bands with spare candidates
    let mut quota = vec![0usize; nb];
    let mut left = n;
    loop {
        let open: Vec<usize> = (0..nb).filter(|&i| quota[i] < bands[i].len()).collect();
        if left == 0 || open.is_empty() {
            break;
        }
        let share = (left / open.len()).max(1);
        for &i in &open {
            let add = share.min(bands[i].len() - quota[i]).min(left);
            quota[i] += add;
            left -= add;
            if left == 0 {
                break;
            }
        }
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
        seed ^ (channel as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
    );
    let mut out = Vec::with_capacity(n);
    for (b, &q) in bands.iter().zip(&quota) {
        if q == 0 {
            continue;
        }
        for k in rand::seq::index::sample(&mut rng, b.len(), q).into_iter() {
            out.push(b[k].1);
        }
    }
    out.sort_unstable();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_avoid_edges_invalid_pixels_and_clipping_and_are_deterministic() {
        // left half a ramp of codes over rows (gradient 1 code/px), right half unclipped
        // pseudo-random texture (codes 27..227: gradients of tens of codes/px after the blur)
        let (w, h) = (64, 256);
        let p = Plane::from_fn(w, h, |x, y| {
            if x < 32 {
                y as f32
            } else {
                let k = (x as u32).wrapping_mul(73_856_093) ^ (y as u32).wrapping_mul(19_349_663);
                let k = k.wrapping_mul(0x9E37_79B1) >> 24;
                27.0 + (k as f32) * 200.0 / 255.0
            }
        });
        let frames = vec![Image::from_planes(vec![p])];
        let mut v = Plane::filled(w, h, 1u8);
        for y in 0..h {
            v.set(5, y, 0);
        }
        let fl = flatness(&frames[0]);
        let s = select(&frames, &[v], 0, &fl, 0, 200, 7);
        assert!(!s.is_empty() && s.len() <= 200);
        let mut on_texture = 0;
        for &i in &s {
            let (x, y) = (i % w, i / w);
            // the blur (radius 3) mixes the texture into x >= 29
            if x >= 29 {
                on_texture += 1;
            }
            assert!(x != 5, "sample on an invalid pixel");
            assert!((1..=254).contains(&y));
        }
        // a blurred random texture has a near-zero gradient at a few per cent of its pixels
        // (saddles and extrema), so a handful may qualify; a selection blind to flatness would
        // put about half of the samples there
        assert!(
            on_texture * 20 <= s.len(),
            "{on_texture} of {} samples on texture",
            s.len()
        );
        let v = Plane::filled(w, h, 1u8);
        assert_eq!(
            select(&frames, std::slice::from_ref(&v), 0, &fl, 0, 200, 7),
            select(&frames, std::slice::from_ref(&v), 0, &fl, 0, 200, 7)
        );
        // spread: every band of the ramp is represented
        let s = select(&frames, &[v], 0, &fl, 0, 320, 1);
        for b in 0..16 {
            let lo = (b * 16).max(1);
            let hi = (b * 16 + 15).min(254);
            assert!(
                s.iter().any(|&i| (lo..=hi).contains(&(i / w))),
                "band {b} empty"
            );
        }
    }
}
