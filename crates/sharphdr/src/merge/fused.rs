//! The fused 8-bit RGB path of [`merge_warped`](super::merge_warped): each output pixel
//! warped from every compact frame and merged at once, without warped copies of the frames
//! (the AVX2 kernel in [`super::avx2`] does eight pixels at a time with the same operations).

#[cfg(target_arch = "x86_64")]
use super::avx2;
use super::rows::{par_rows, RgbAcc, Tables};
use super::MergeOutput;
use super::LUT;
use crate::align::rigid;

/// The most frames [`merge_fused_rgb8`] takes (its per-pixel state lives in fixed arrays).
pub(super) const FUSED_MAX_FRAMES: usize = 16;

/// One frame of [`merge_fused_rgb8`] at one output row: its interleaved 8-bit RGB codes and,
/// unless it is the identity, the row's warp ([`rigid::RowWarp`]); the output pixels
/// `lo..hi` are the ones inside the frame (every pixel for the identity).
pub(super) struct FusedFrame<'a> {
    pub(super) v: &'a [u8],
    pub(super) warp: Option<rigid::RowWarp>,
    pub(super) lo: usize,
    pub(super) hi: usize,
}

/// [`merge_warped`] of 8-bit RGB frames (2 x 2 or larger, at most [`FUSED_MAX_FRAMES`]):
/// each output pixel samples every frame itself ([`rigid::RowWarp::sample_rgb8`], the
/// kernel of [`rigid::warp_row_u8`]) and merges the samples at once, in registers, with no
/// row buffer in between. The validity of a frame along a row is the span
/// [`rigid::inside_span`] finds (the same set as the per-pixel test). The same values, sums
/// and order as [`merge_row_rgb`] on the warped rows, so the same bits.
pub(super) fn merge_fused_rgb8(
    w: usize,
    h: usize,
    codes: &[&[u8]],
    mats: &[Option<[f64; 6]>],
    t: &Tables,
) -> MergeOutput {
    let n = codes.len();
    let tabs = &t.packed[..n * 3];
    par_rows(3, w, h, |y, orow, trow| {
        let frames: Vec<FusedFrame> = codes
            .iter()
            .zip(mats)
            .map(|(v, m)| match m {
                None => FusedFrame {
                    v: &v[y * w * 3..(y + 1) * w * 3],
                    warp: None,
                    lo: 0,
                    hi: w,
                },
                Some(m) => {
                    let (lo, hi) = rigid::inside_span(w, h, m, y);
                    FusedFrame {
                        v,
                        warp: Some(rigid::RowWarp::new(w, h, m, y)),
                        lo,
                        hi,
                    }
                }
            })
            .collect();
        fused_row_rgb8(w, &frames, tabs, t, orow, trow);
    })
}

/// One output row of [`merge_fused_rgb8`]: the AVX2 kernel where the processor has it
/// ([`avx2::row`], the same bits), else [`fused_pixel`] per pixel.
#[inline(never)]
pub(super) fn fused_row_rgb8(
    w: usize,
    frames: &[FusedFrame],
    tabs: &[[[f32; 4]; LUT]],
    t: &Tables,
    orow: &mut [&mut [f32]],
    trow: &mut [u8],
) {
    let [o0, o1, o2] = orow else {
        unreachable!("three output channels")
    };
    let (o0, o1, o2, trow) = (&mut o0[..w], &mut o1[..w], &mut o2[..w], &mut trow[..w]);
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if avx2::available() {
        done = avx2::row_checked(w, frames, tabs, t, [o0, o1, o2], trow);
    }
    for x in done..w {
        let (o, k) = fused_pixel(x, frames, tabs, t);
        (o0[x], o1[x], o2[x], trow[x]) = (o[0], o[1], o[2], k);
    }
}

/// One output pixel of [`merge_fused_rgb8`]: every frame sampled and merged in registers,
/// the same sums in the same order as [`merge_row_rgb`]. Returns the RGB radiance and the
/// trusted frame.
#[inline(always)]
pub(super) fn fused_pixel(
    x: usize,
    frames: &[FusedFrame],
    tabs: &[[[f32; 4]; LUT]],
    t: &Tables,
) -> ([f32; 3], u8) {
    let n = frames.len();
    let mut zs = [[0.0f32; 3]; FUSED_MAX_FRAMES];
    let mut acc = RgbAcc::new();
    for (i, (f, zi)) in frames.iter().zip(zs.iter_mut()).enumerate() {
        if x < f.lo || x >= f.hi {
            // outside: the warp's value 0 (read only by the no-frame fallback)
            continue;
        }
        let z = match &f.warp {
            Some(rw) => rw.sample_rgb8(f.v, x),
            None => {
                let p = &f.v[3 * x..3 * x + 3];
                [p[0] as f32, p[1] as f32, p[2] as f32]
            }
        };
        *zi = z;
        acc.add(i, z, &tabs[3 * i..3 * i + 3], t);
    }
    acc.finish(n, t, |k, c| zs[k][c])
}
