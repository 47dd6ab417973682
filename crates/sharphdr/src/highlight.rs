//! Highlight floor after the merge: where the frames that dominate a pixel near their clip,
//! no pixel ends darker than the shortest frame says.
//!
//! Against the shortest frame (its codes resampled into the reference geometry, linearised
//! by the curve: `exp(g(Z)) / t_0`), only where it measures (its largest code at least
//! [`FLOOR_CODE_LO`], none clipped): where the merge's mean over the channels is more than
//! [`FLOOR_STOPS`] below the shortest frame's and the longest frame that the merged value
//! leaves unclipped would record it at [`FLOOR_SHOULDER_LO`]..[`FLOOR_SHOULDER_FULL`] or
//! above, and the reference frame itself reads that bright, the result is blended towards the
//! shortest frame's value, fully at [`FLOOR_STOPS`] + 0.5 stops. A longer frame near its
//! clip, blurred by shake or on a JPEG's shoulder, reads too dark there: the black or coloured
//! specks at lamps. Elsewhere a brighter shortest frame is a thing that moved, left to the
//! merge (and its deghosting).
//!
//! Rows in parallel, every pixel independent: deterministic whatever the thread count.

use crate::image::Image;
use crate::response::ResponseCurve;

/// Below this shortest-frame code (largest channel) the floor does not act: too dark to be
/// trusted over the longer frames.
pub const FLOOR_CODE_LO: f32 = 32.0;
/// The floor rule's shortest-frame code (largest channel) of full effect.
pub const FLOOR_CODE_FULL: f32 = 64.0;
/// How far (stops) the merge may fall below the shortest frame before the floor acts.
pub const FLOOR_STOPS: f32 = 0.25;
/// Predicted code of the longest unclipped frame (and the reference's own largest code)
/// where the floor starts.
pub const FLOOR_SHOULDER_LO: f32 = 160.0;
/// Predicted code of the longest unclipped frame (and the reference's own largest code)
/// where the floor is complete.
pub const FLOOR_SHOULDER_FULL: f32 = 190.0;

fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The code (0..=255, integer resolution) at which channel `c` of `curve` records the
/// natural-log exposure `v`: the largest z with `g(z) <= v` (0 below the curve).
fn code_of(curve: &ResponseCurve, c: usize, v: f64) -> f32 {
    let g = &curve.g[c];
    g.partition_point(|&x| x <= v).saturating_sub(1) as f32
}

/// Applies the floor of the module doc to `radiance` (the merge or the deblurred result,
/// reference geometry), with `code(f, c, idx)` frame f's code of channel `c` at pixel index
/// `idx` in the reference geometry (`None` outside that frame), `exposures` the frames'
/// relative exposures (short to long), `reference` the reference frame's index and `curve`
/// the response. Pixels outside the shortest frame are left as they are.
pub fn reconstruct(
    radiance: &mut Image,
    code: &(dyn Fn(usize, usize, usize) -> Option<f32> + Sync),
    exposures: &[f64],
    reference: usize,
    curve: &ResponseCurve,
) {
    use rayon::prelude::*;
    let nc = radiance.n_channels();
    let w = radiance.width();
    let h = radiance.height();
    if w == 0 || h == 0 || exposures.len() < 2 || curve.n_channels() != nc {
        return;
    }
    let ln_t: Vec<f64> = exposures.iter().map(|t| t.ln()).collect();
    // every plane split into rows; a row of every channel handled together, in place
    let mut rows: Vec<Vec<&mut [f32]>> = (0..h).map(|_| Vec::with_capacity(nc)).collect();
    for ch in radiance.channels.iter_mut() {
        for (set, row) in rows.iter_mut().zip(ch.data_mut().chunks_mut(w)) {
            set.push(row);
        }
    }
    rows.par_iter_mut().enumerate().for_each(|(y, set)| {
        for x in 0..w {
            let mut m = [0.0f32; 3];
            for (v, row) in m.iter_mut().zip(set.iter()) {
                *v = row[x];
            }
            let r = pixel(m, y * w + x, nc, code, &ln_t, reference, curve);
            for (row, v) in set.iter_mut().zip(r) {
                row[x] = v;
            }
        }
    });
}

/// One pixel of [`reconstruct`]: the merged value `m` (the first `nc` entries) held to the
/// floor.
fn pixel(
    m: [f32; 3],
    idx: usize,
    nc: usize,
    code: &(dyn Fn(usize, usize, usize) -> Option<f32> + Sync),
    ln_t: &[f64],
    reference: usize,
    curve: &ResponseCurve,
) -> [f32; 3] {
    // the reference frame's largest code: bright there too, or this is a thing that moved
    // (read first: the reference is not warped, and most pixels end here)
    let mut zref = 0.0f32;
    for c in 0..nc {
        zref = zref.max(code(reference, c, idx).unwrap_or(255.0));
    }
    if zref <= FLOOR_SHOULDER_LO {
        return m;
    }
    // the shortest frame's largest code at the pixel and its linear value
    let mut z = [0.0f32; 3];
    for (c, v) in z.iter_mut().enumerate().take(nc) {
        let Some(code) = code(0, c, idx) else {
            return m;
        };
        *v = code;
    }
    let zmax = z[..nc].iter().fold(0.0f32, |a, &b| a.max(b));
    if !(FLOOR_CODE_LO..252.0).contains(&zmax) {
        return m;
    }
    let t0 = ln_t[0].exp();
    let mut s = [0.0f32; 3];
    for c in 0..nc {
        s[c] = (curve.exposure(c, z[c]) as f64 / t0) as f32;
    }
    let mean = |v: &[f32; 3]| v[..nc].iter().sum::<f32>() / nc as f32;
    let (ym, ys) = (mean(&m), mean(&s));
    if ys <= 0.0 {
        return m;
    }
    // how far (stops) the merge is below the shortest frame
    let below = -(ym.max(1e-30) / ys).log2();
    if below <= FLOOR_STOPS {
        return m;
    }
    // frame f's predicted largest code under the value v
    let pred = |v: &[f32; 3], f: usize| {
        (0..nc)
            .map(|c| code_of(curve, c, (v[c].max(1e-30) as f64).ln() + ln_t[f]))
            .fold(0.0f32, f32::max)
    };
    // the longest frame that the merged value does not clip, its predicted largest code
    let mut best = 0.0f32;
    for f in (1..ln_t.len()).rev() {
        let p = pred(&m, f);
        if p < 252.0 {
            best = p;
            break;
        }
    }
    let mut r = m;
    // only where the frames the merge follows are near their shoulder (elsewhere a brighter
    // shortest frame is a thing that moved, the deghosting's business)
    let a = smoothstep(FLOOR_STOPS, FLOOR_STOPS + 0.5, below)
        * smoothstep(FLOOR_CODE_LO, FLOOR_CODE_FULL, zmax)
        * smoothstep(FLOOR_SHOULDER_LO, FLOOR_SHOULDER_FULL, best)
        * smoothstep(FLOOR_SHOULDER_LO, FLOOR_SHOULDER_FULL, zref);
    if a > 0.0 {
        for c in 0..nc {
            r[c] = r[c] * (1.0 - a) + s[c] * a;
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Plane;

    fn one(v: [f32; 3]) -> Image {
        Image::from_planes(v.iter().map(|&x| Plane::filled(1, 1, x)).collect())
    }

    /// A merge darker than the shortest frame by two stops where the long frame (the
    /// reference) is on its shoulder is lifted to it; the same where the long frame would
    /// record the merge at mid-grey, or where the reference reads mid-grey itself (a thing
    /// that moved), is left alone, as is one that agrees and one whose shortest frame is dark.
    #[test]
    fn the_floor_lifts_a_hole_to_the_shortest_frame() {
        let curve = ResponseCurve::linear(3);
        let code = 160.0f32;
        // linear curve: exp(g) = code / 128, t0 = 1
        let s = (code / 128.0) as f64;
        // frame 0 at code 160, the long frame (the reference) near its clip
        let frames = |zref: f32| move |f: usize, _c: usize, _i: usize| Some([code, zref][f]);
        let bright = frames(250.0);
        // the long frame (t = 5) records the merged s / 4 at code 200: its shoulder
        let ex = [1.0, 5.0];
        let mut hole = one([(s / 4.0) as f32; 3]);
        reconstruct(&mut hole, &bright, &ex, 1, &curve);
        for c in 0..3 {
            assert!((hole.channels[c].data()[0] as f64 - s).abs() < 1e-5);
        }
        // the reference itself at code 100 there: left alone
        let mut moved = one([(s / 4.0) as f32; 3]);
        reconstruct(&mut moved, &frames(100.0), &ex, 1, &curve);
        assert_eq!(moved.channels[0].data()[0], (s / 4.0) as f32);
        // t = 2.5: the long frame would record the merge at code 100
        let mut mid = one([(s / 4.0) as f32; 3]);
        reconstruct(&mut mid, &bright, &[1.0, 2.5], 1, &curve);
        assert_eq!(mid.channels[0].data()[0], (s / 4.0) as f32);
        let mut ok = one([s as f32; 3]);
        reconstruct(&mut ok, &bright, &ex, 1, &curve);
        assert_eq!(ok.channels[0].data()[0], s as f32);
        let dark = |_f: usize, _c: usize, _i: usize| Some(10.0f32);
        let mut d = one([0.001; 3]);
        reconstruct(&mut d, &dark, &ex, 1, &curve);
        assert_eq!(d.channels[1].data()[0], 0.001);
    }
}
