//! EXIF orientation: turning a frame's stored pixels upright, as viewers show them.
//!
//! The EXIF Orientation tag (TIFF 0x0112) says how the stored rows are to be turned for
//! display; phones store portrait photographs as landscape rows with orientation 6 (turn 90
//! degrees clockwise). The frames are turned upright right after decoding
//! ([`crate::io::decode_compact`]), so that every stage, the result, the preview and the
//! kernels are in the geometry the photographer saw.
//!
//! The eight values (the upright image's pixel `(x, y)` is the stored pixel at):
//!
//! | value | meaning | stored pixel |
//! |---|---|---|
//! | 1 | upright | `(x, y)` |
//! | 2 | mirrored left-right | `(W-1-x, y)` |
//! | 3 | turned 180 degrees | `(W-1-x, H-1-y)` |
//! | 4 | mirrored top-bottom | `(x, H-1-y)` |
//! | 5 | transposed | `(y, x)` |
//! | 6 | turn 90 degrees clockwise | `(y, H-1-x)` |
//! | 7 | transversed | `(W-1-y, H-1-x)` |
//! | 8 | turn 90 degrees counter-clockwise | `(W-1-y, x)` |
//!
//! (`W`, `H`: the stored width and height.) Values outside 1 to 8 are ignored, as viewers do.
use crate::image::{CodeData, Codes};
use rayon::prelude::*;

/// Whether `o` is an EXIF orientation (1 to 8).
pub fn is_valid(o: u16) -> bool {
    (1..=8).contains(&o)
}

/// Whether orientation `o` swaps width and height (5 to 8).
pub fn swaps_sides(o: u16) -> bool {
    (5..=8).contains(&o)
}

/// The orientation that undoes `o`: storing an upright image turned by `inverse(o)` and
/// tagged `o` shows it upright. 6 and 8 are each other's inverse, the others their own.
pub fn inverse(o: u16) -> u16 {
    match o {
        6 => 8,
        8 => 6,
        o => o,
    }
}

/// Codes turned upright by EXIF orientation `o` (1 or an invalid value: returned as they
/// are). Flips and the half turn (2 to 4) work in place; the quarter turns and transposes
/// (5 to 8) need one new buffer of the frame's size, the old one dropped on return.
pub fn orient_codes(codes: Codes, o: u16) -> Codes {
    if !is_valid(o) || o == 1 {
        return codes;
    }
    let (w, h, nc) = (codes.width(), codes.height(), codes.n_channels());
    let (ow, oh) = if swaps_sides(o) { (h, w) } else { (w, h) };
    let data = match codes.into_data() {
        CodeData::U8(v) => CodeData::U8(orient_samples(v, w, h, nc, o)),
        CodeData::U16(v) => CodeData::U16(orient_samples(v, w, h, nc, o)),
    };
    Codes::new(ow, oh, nc, data)
}

/// Interleaved samples (`nc` per pixel, `w` x `h` stored) turned upright by `o` (1 to 8).
pub fn orient_samples<T: Copy + Send + Sync + Default>(
    mut v: Vec<T>,
    w: usize,
    h: usize,
    nc: usize,
    o: u16,
) -> Vec<T> {
    assert_eq!(v.len(), w * h * nc, "sample count");
    let row = w * nc;
    let reverse_pixels = |s: &mut [T]| {
        s.reverse();
        for px in s.chunks_exact_mut(nc) {
            px.reverse();
        }
    };
    match o {
        2 => {
            v.par_chunks_mut(row.max(1)).for_each(reverse_pixels);
            v
        }
        3 => {
            // the whole buffer reversed by pixels: rows swapped pairwise end to end, each
            // pair reversed, the middle row (odd heights) on its own
            let (top, rest) = v.split_at_mut(h / 2 * row);
            let (mid, bottom) = rest.split_at_mut((h % 2) * row);
            top.par_chunks_mut(row.max(1))
                .zip(bottom.par_chunks_mut(row.max(1)).rev())
                .for_each(|(a, b)| {
                    a.swap_with_slice(b);
                    reverse_pixels(a);
                    reverse_pixels(b);
                });
            reverse_pixels(mid);
            v
        }
        4 => {
            let (top, rest) = v.split_at_mut(h / 2 * row);
            let bottom = &mut rest[(h % 2) * row..];
            top.par_chunks_mut(row.max(1))
                .zip(bottom.par_chunks_mut(row.max(1)).rev())
                .for_each(|(a, b)| a.swap_with_slice(b));
            v
        }
        5..=8 => transpose_like(&v, w, h, nc, o),
        _ => v,
    }
}

/// Rows of the upright image written per job: the stored pixels of a band are read a short
/// contiguous run per stored row, so the source stays in cache.
const BAND: usize = 32;

/// Orientations 5 to 8 (the upright image is `h` wide, `w` high): output pixel `(x, y)`
/// reads the stored pixel at `(sx, sy)`, with `sx` running along `y` and `sy` along `x`.
fn transpose_like<T: Copy + Send + Sync + Default>(
    src: &[T],
    w: usize,
    h: usize,
    nc: usize,
    o: u16,
) -> Vec<T> {
    let (ow, oh) = (h, w);
    // sx(y) and sy(x) for output (x, y)
    let (sx_rev, sy_rev) = match o {
        5 => (false, false), // (y, x)
        6 => (false, true),  // (y, H-1-x)
        7 => (true, true),   // (W-1-y, H-1-x)
        _ => (true, false),  // 8: (W-1-y, x)
    };
    let mut out = vec![T::default(); ow * oh * nc];
    out.par_chunks_mut((ow * BAND * nc).max(1))
        .enumerate()
        .for_each(|(band, dst)| {
            let y0 = band * BAND;
            let rows = dst.len() / (ow * nc);
            for x in 0..ow {
                let sy = if sy_rev { h - 1 - x } else { x };
                let src_row = &src[sy * w * nc..(sy + 1) * w * nc];
                for dy in 0..rows {
                    let y = y0 + dy;
                    let sx = if sx_rev { w - 1 - y } else { y };
                    let d = (dy * ow + x) * nc;
                    dst[d..d + nc].copy_from_slice(&src_row[sx * nc..sx * nc + nc]);
                }
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stored pixel that upright pixel (x, y) shows, from the module's table.
    fn table(o: u16, x: usize, y: usize, w: usize, h: usize) -> (usize, usize) {
        match o {
            1 => (x, y),
            2 => (w - 1 - x, y),
            3 => (w - 1 - x, h - 1 - y),
            4 => (x, h - 1 - y),
            5 => (y, x),
            6 => (y, h - 1 - x),
            7 => (w - 1 - y, h - 1 - x),
            8 => (w - 1 - y, x),
            _ => unreachable!(),
        }
    }

    /// Every orientation, on odd and even sizes, grey and RGB, 8 and 16 bit, against the
    /// table pixel by pixel; and `inverse` undoes each.
    #[test]
    fn all_eight_against_the_table() {
        for (w, h) in [(7, 5), (6, 4), (70, 33), (1, 3)] {
            for nc in [1, 3] {
                let stored: Vec<u16> = (0..w * h * nc).map(|i| i as u16).collect();
                for o in 1..=8u16 {
                    let up = orient_samples(stored.clone(), w, h, nc, o);
                    let (ow, oh) = if swaps_sides(o) { (h, w) } else { (w, h) };
                    for y in 0..oh {
                        for x in 0..ow {
                            let (sx, sy) = table(o, x, y, w, h);
                            for c in 0..nc {
                                assert_eq!(
                                    up[(y * ow + x) * nc + c],
                                    stored[(sy * w + sx) * nc + c],
                                    "o {o} {w}x{h}x{nc} at ({x}, {y})"
                                );
                            }
                        }
                    }
                    // the upright image turned by the inverse is the stored one again
                    assert_eq!(orient_samples(up, ow, oh, nc, inverse(o)), stored);
                }
                let codes = Codes::new(
                    w,
                    h,
                    nc,
                    CodeData::U8(stored.iter().map(|&v| v as u8).collect()),
                );
                let turned = orient_codes(codes.clone(), 6);
                assert_eq!((turned.width(), turned.height()), (h, w));
                assert_eq!(orient_codes(turned, 8), codes);
                assert_eq!(orient_codes(codes.clone(), 0), codes);
                assert_eq!(orient_codes(codes.clone(), 9), codes);
            }
        }
    }
}
