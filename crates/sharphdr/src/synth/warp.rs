//! Image operations of the simulation on f64 planes: the rigid warp (Catmull-Rom bicubic,
//! reflect-101 borders) and the area-averaging downscale.

use crate::align::Transform;
use crate::fft::real64::reflect101;
use crate::image::{Image, Plane};
use rayon::prelude::*;

/// Catmull-Rom weights for fractional offset t in [0, 1).
#[inline]
fn cubic_weights(t: f64) -> [f64; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    [
        0.5 * (-t3 + 2.0 * t2 - t),
        0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
        0.5 * (-3.0 * t3 + 4.0 * t2 + t),
        0.5 * (t3 - t2),
    ]
}

/// Renders what a frame moved by `tr` sees of `src` (w x h, row-major): output pixel q takes
/// `src` at `A^T (q - c - d) + c` (Catmull-Rom bicubic, reflect-101 borders).
pub(crate) fn warp_plane(src: &[f64], w: usize, h: usize, tr: &Transform) -> Vec<f64> {
    let t = tr.theta_deg.to_radians();
    let (s, co) = t.sin_cos();
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let mut out = vec![0.0; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            let qx = x as f64 - cx - tr.dx;
            let qy = y as f64 - cy - tr.dy;
            // A^T = [[cos, -sin], [sin, cos]]
            let px = co * qx - s * qy + cx;
            let py = s * qx + co * qy + cy;
            let (fx, fy) = (px.floor(), py.floor());
            let wx = cubic_weights(px - fx);
            let wy = cubic_weights(py - fy);
            let (ix, iy) = (fx as i64, fy as i64);
            let mut acc = 0.0;
            for (j, wyj) in wy.iter().enumerate() {
                let yy = reflect101(iy - 1 + j as i64, h);
                let r = &src[yy * w..(yy + 1) * w];
                let mut racc = 0.0;
                for (i, wxi) in wx.iter().enumerate() {
                    racc += wxi * r[reflect101(ix - 1 + i as i64, w)];
                }
                acc += wyj * racc;
            }
            *o = acc;
        }
    });
    out
}

/// Area-averaging downscale (OpenCV `INTER_AREA` for shrinking): each output pixel is the
/// mean of the input over its footprint, fractional pixels weighted by coverage.
pub fn resize_area(img: &Image, nw: usize, nh: usize) -> Image {
    let (w, h) = (img.width(), img.height());
    let weights = |n_in: usize, n_out: usize| -> Vec<Vec<(usize, f64)>> {
        let s = n_in as f64 / n_out as f64;
        (0..n_out)
            .map(|o| {
                let (a, b) = (o as f64 * s, (o as f64 + 1.0) * s);
                let mut v = Vec::new();
                let mut i = a.floor() as usize;
                while (i as f64) < b && i < n_in {
                    let cov = (b.min(i as f64 + 1.0) - a.max(i as f64)).max(0.0);
                    if cov > 0.0 {
                        v.push((i, cov / s));
                    }
                    i += 1;
                }
                v
            })
            .collect()
    };
    let wx = weights(w, nw);
    let wy = weights(h, nh);
    let channels = img
        .channels
        .iter()
        .map(|p| {
            let mut tmp = vec![0.0f64; nw * h];
            tmp.par_chunks_mut(nw).enumerate().for_each(|(y, row)| {
                let r = p.row(y);
                for (x, o) in row.iter_mut().enumerate() {
                    *o = wx[x].iter().map(|&(i, c)| r[i] as f64 * c).sum();
                }
            });
            let mut out = vec![0.0f32; nw * nh];
            out.par_chunks_mut(nw).enumerate().for_each(|(y, row)| {
                for (x, o) in row.iter_mut().enumerate() {
                    *o = wy[y].iter().map(|&(j, c)| tmp[j * nw + x] * c).sum::<f64>() as f32;
                }
            });
            Plane::from_vec(nw, nh, out)
        })
        .collect();
    Image::from_planes(channels)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Image;

    #[test]
    fn resize_area_keeps_the_mean() {
        let p = Plane::from_fn(10, 6, |x, y| (x * 3 + y) as f32);
        let img = Image::from_planes(vec![p.clone(), p.clone(), p]);
        let r = resize_area(&img, 5, 3);
        // 2x2 blocks average exactly
        assert!((r.channels[0].get(0, 0) - (0.0 + 3.0 + 1.0 + 4.0) / 4.0).abs() < 1e-6);
        let m0: f64 = img.channels[0]
            .data()
            .iter()
            .map(|&v| v as f64)
            .sum::<f64>()
            / 60.0;
        let m1: f64 = r.channels[0].data().iter().map(|&v| v as f64).sum::<f64>() / 15.0;
        assert!((m0 - m1).abs() < 1e-5);
    }
}
