//! Weighted, noise-aware merge of aligned frames into radiance, with no holes.
//!
//! Per pixel and channel `E = sum_i w_i X(Z_i) / t_i / sum_i w_i`, `X = exp(g)`, with
//! - `w_i = t_i^2 / var(x_i)` ([`Weighting::Noise`], the default): the inverse variance of frame
//!   i's estimate under a Poisson-Gaussian sensor model plus 8-bit quantisation through the
//!   slope of g ([`weights::noise_weight`]); for shot-limited pixels this grows like `t_i`, so
//!   longer exposures weigh more where they are not clipped;
//! - times the low-end taper of the channel's own code and the high-end taper of the largest
//!   code over the pixel's channels ([`weights::taper_low`], [`weights::taper_high`]): a frame
//!   clipped in any channel drops out of every channel together, so highlights keep their hue,
//!   and the smooth tapers leave no seams where a frame drops out;
//! - zero where the frame's validity mask is 0.
//!
//! No holes: a channel whose weights are all zero takes the shortest valid frame's value when
//! the pixel is clipped high in every valid frame (it is at least that bright), otherwise the
//! longest valid frame's value (black in every frame: at most that bright).
//!
//! Fractional (16-bit) codes interpolate the per-code tables linearly. Rows run in parallel
//! (rayon); every pixel is computed independently, so the output does not depend on the
//! thread count.
use crate::align::{rigid, Transform};
use crate::error::Result;
use crate::image::{CodeData, Codes, Image, Plane};
use crate::response::ResponseCurve;

#[cfg(target_arch = "x86_64")]
mod avx2;
mod fused;
mod rows;

use fused::{merge_fused_rgb8, FusedFrame, FUSED_MAX_FRAMES};
use rows::{lookup, run_rows, Tables};
#[cfg(test)]
use rows::{lookup2, lookup_hi, lookup_packed};

/// The merged radiance and, per pixel, the index of the frame it trusted most.
#[derive(Clone, Debug)]
pub struct MergeOutput {
    /// Linear scene-referred radiance `exp(g(Z)) / exposure`, same channels as the frames.
    pub radiance: Image,
    /// Per pixel, the index of the frame with the largest weight in the guide (green or grey)
    /// channel; where every weight is zero, the frame the value was taken from.
    pub trusted: Plane<u8>,
}

/// The per-frame weight family of [`merge_with`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Weighting {
    /// Debevec & Malik's hat times the exposure time, `hat(z) * t_i` (with the same tapers).
    HatTimesExposure,
    /// Inverse variance under a Poisson-Gaussian model ([`NoiseModel::default`]).
    #[default]
    Noise,
}

/// Merges aligned frames (codes in `[0, 255]`, short to long exposure) with validity masks
/// (1 = inside the frame) and relative exposures into radiance, with the default
/// [`Weighting::Noise`]. See the module doc.
pub fn merge(
    frames: &[Image],
    valid: &[Plane<u8>],
    exposures: &[f64],
    curve: &ResponseCurve,
) -> Result<MergeOutput> {
    merge_with(frames, valid, exposures, curve, Weighting::default())
}

/// Table resolution: entries per code (fractional codes interpolate between entries).
const LUT: usize = 256;

/// [`merge`] with a chosen [`Weighting`].
pub fn merge_with(
    frames: &[Image],
    valid: &[Plane<u8>],
    exposures: &[f64],
    curve: &ResponseCurve,
    weighting: Weighting,
) -> Result<MergeOutput> {
    crate::bracket::check_inputs(frames, valid, exposures)?;
    let n = frames.len();
    let nc = frames[0].n_channels();
    let tables = Tables::new(curve, exposures, weighting, nc)?;
    let (w, h) = (frames[0].width(), frames[0].height());
    run_rows(
        n,
        nc,
        w,
        h,
        || (),
        |_, y, merge_row| {
            let zrows: Vec<&[f32]> = frames
                .iter()
                .flat_map(|f| f.channels.iter().map(move |p| p.row(y)))
                .collect();
            let vrows: Vec<&[u8]> = valid.iter().map(|v| v.row(y)).collect();
            merge_row(&zrows, &vrows);
        },
        &tables,
    )
}

/// Warps and merges in one pass, strip by strip (one output row per task): the frames stay
/// compact ([`Codes`], unwarped) and each output row reads the warped samples it needs
/// through [`crate::align::rigid`]'s bilinear kernel, so no warped frame and no validity mask
/// is ever held in full. `transforms[i]` is frame i's motion against the reference (the
/// identity for the reference). The result is bit for bit that of
/// `merge(&warped, &masks, ...)` on the frames warped by [`crate::align::rigid::warp_codes`].
/// Memory: the output ([`MergeOutput`]) plus, per worker thread, one row of every frame.
pub fn merge_warped(
    codes: &[Codes],
    transforms: &[Transform],
    exposures: &[f64],
    curve: &ResponseCurve,
) -> Result<MergeOutput> {
    merge_warped_with(codes, transforms, exposures, curve, Weighting::default())
}

/// [`merge_warped`] with a chosen [`Weighting`].
pub fn merge_warped_with(
    codes: &[Codes],
    transforms: &[Transform],
    exposures: &[f64],
    curve: &ResponseCurve,
    weighting: Weighting,
) -> Result<MergeOutput> {
    crate::bracket::check_compact_inputs(codes, transforms, exposures)?;
    let n = codes.len();
    let (w, h, nc) = (codes[0].width(), codes[0].height(), codes[0].n_channels());
    let tables = Tables::new(curve, exposures, weighting, nc)?;
    let mats: Vec<Option<[f64; 6]>> = transforms
        .iter()
        .map(|t| (!rigid::is_identity(t)).then(|| rigid::matrix(t, w, h)))
        .collect();
    let u8s: Vec<&[u8]> = codes
        .iter()
        .filter_map(|c| match c.data() {
            CodeData::U8(v) => Some(&v[..]),
            CodeData::U16(_) => None,
        })
        .collect();
    if nc == 3 && u8s.len() == n && n <= FUSED_MAX_FRAMES && w >= 2 && h >= 2 {
        return Ok(merge_fused_rgb8(w, h, &u8s, &mats, &tables));
    }
    run_rows(
        n,
        nc,
        w,
        h,
        // per thread: the warped rows (frame-major, then channel) and masks of one output row
        || (vec![0.0f32; n * nc * w], vec![0u8; n * w]),
        |(zbuf, vbuf), y, merge_row| {
            for (i, f) in codes.iter().enumerate() {
                let zs = &mut zbuf[i * nc * w..(i + 1) * nc * w];
                let vs = &mut vbuf[i * w..(i + 1) * w];
                match &mats[i] {
                    None => {
                        for (c, z) in zs.chunks_mut(w).enumerate() {
                            f.row_into(c, y, z);
                        }
                        vs.fill(1);
                    }
                    Some(m) => {
                        let mut outs: Vec<&mut [f32]> = zs.chunks_mut(w).collect();
                        match f.data() {
                            CodeData::U8(v) if nc == 3 => {
                                let mut it = outs.into_iter();
                                let o = std::array::from_fn(|_| it.next().expect("3 rows"));
                                rigid::warp_row_u8::<3>(w, h, m, y, v, o, vs)
                            }
                            CodeData::U8(v) if nc == 1 => {
                                let mut it = outs.into_iter();
                                let o = std::array::from_fn(|_| it.next().expect("1 row"));
                                rigid::warp_row_u8::<1>(w, h, m, y, v, o, vs)
                            }
                            CodeData::U8(v) => rigid::warp_row(
                                w,
                                h,
                                m,
                                y,
                                1,
                                &|c, k| v[k * nc + c] as f32,
                                &mut outs,
                                vs,
                            ),
                            CodeData::U16(v) => rigid::warp_row(
                                w,
                                h,
                                m,
                                y,
                                1,
                                &|c, k| v[k * nc + c] as f32 / 257.0,
                                &mut outs,
                                vs,
                            ),
                        }
                    }
                }
            }
            let zrows: Vec<&[f32]> = zbuf.chunks(w).collect();
            let vrows: Vec<&[u8]> = vbuf.chunks(w).collect();
            merge_row(&zrows, &vrows);
        },
        &tables,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::align::rigid::{warp_codes, warp_sampled};
    use rand::{Rng, SeedableRng};

    /// Random codes over the whole range (0 and 255 included, so that clipped pixels, the
    /// fallbacks and the tapers are all exercised), odd sizes.
    fn random_codes(w: usize, h: usize, nc: usize, bits: u8, seed: u64) -> Codes {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let data = if bits == 8 {
            CodeData::U8((0..w * h * nc).map(|_| rng.gen::<u8>()).collect())
        } else {
            CodeData::U16((0..w * h * nc).map(|_| rng.gen::<u16>()).collect())
        };
        Codes::new(w, h, nc, data)
    }

    /// 8-bit codes that are mostly clipped (255) or black (0), channel by channel: with four
    /// such frames about two pixels in three have no weight in some channel, so the merge's
    /// no-weight fallback (the shortest or longest frame's value) is exercised everywhere.
    fn extreme_codes(w: usize, h: usize, nc: usize, seed: u64) -> Codes {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let data = (0..w * h * nc)
            .map(|_| match rng.gen_range(0..20) {
                0..=8 => 255u8,
                9..=17 => 0,
                _ => rng.gen(),
            })
            .collect();
        Codes::new(w, h, nc, CodeData::U8(data))
    }

    fn gamma_curve(nc: usize) -> ResponseCurve {
        let mut t = [0.0; 256];
        for (z, v) in t.iter_mut().enumerate() {
            *v = 2.2 * ((z as f64).max(0.5) / 128.0).ln();
        }
        ResponseCurve { g: vec![t; nc] }
    }

    fn bits_of(img: &Image) -> Vec<u32> {
        img.channels
            .iter()
            .flat_map(|p| p.data().iter().map(|v| v.to_bits()))
            .collect()
    }

    /// The fused warp + merge is the plain merge of the warped frames, bit for bit (the
    /// pipeline picks either path by frame size; results must not depend on it), for 8-bit
    /// RGB and 16-bit grey, with shifts, rotations and the identity; and it does not depend on
    /// the thread count.
    /// The fused 8-bit kernel at the small angles of hand-held brackets (most blocks of
    /// eight pixels on one source row pair, some straddling a row change), on a row width
    /// that leaves a partial last block, with frames below the high taper throughout and
    /// frames over the whole code range: the same bits as merging the warped frames.
    #[test]
    fn fused_merge_matches_at_small_angles() {
        let ts = [
            Transform {
                dx: 1.3,
                dy: -0.6,
                theta_deg: 0.05,
            },
            Transform {
                dx: -2.0,
                dy: 1.0,
                theta_deg: -0.3,
            },
            Transform::default(),
            Transform {
                dx: 0.5,
                dy: 2.25,
                theta_deg: 1.1,
            },
        ];
        let exposures = [0.25, 1.0, 4.0, 16.0];
        // two frames below the high taper throughout (the kernel skips its lookup there),
        // two over the whole code range
        let codes: Vec<Codes> = (0..4)
            .map(|i| {
                let c = random_codes(203, 29, 3, 8, 70 + i as u64);
                match (c.data(), i % 2) {
                    (CodeData::U8(v), 0) => Codes::new(
                        203,
                        29,
                        3,
                        CodeData::U8(v.iter().map(|&z| z % 200).collect()),
                    ),
                    _ => c,
                }
            })
            .collect();
        let curve = gamma_curve(3);
        let (frames, valid): (Vec<Image>, Vec<Plane<u8>>) =
            codes.iter().zip(&ts).map(|(c, t)| warp_codes(c, t)).unzip();
        let plain = merge(&frames, &valid, &exposures, &curve).unwrap();
        let fused = merge_warped(&codes, &ts, &exposures, &curve).unwrap();
        assert_eq!(bits_of(&plain.radiance), bits_of(&fused.radiance));
        assert_eq!(plain.trusted, fused.trusted);
    }

    #[test]
    fn merge_warped_is_merge_of_warped_frames_bit_for_bit() {
        let ts = [
            Transform {
                dx: 3.25,
                dy: -1.5,
                theta_deg: 0.8,
            },
            Transform::default(),
            Transform {
                dx: -7.0,
                dy: 2.0,
                theta_deg: 0.0,
            },
            Transform {
                dx: 0.4,
                dy: 0.7,
                theta_deg: -2.5,
            },
        ];
        let exposures = [0.25, 1.0, 4.0, 16.0];
        for (nc, bits, extreme) in [(3, 8, false), (1, 16, false), (3, 8, true)] {
            let codes: Vec<Codes> = (0..4)
                .map(|i| {
                    let seed = i as u64 + 10 * bits as u64;
                    if extreme {
                        extreme_codes(61, 47, nc, seed)
                    } else {
                        random_codes(61, 47, nc, bits, seed)
                    }
                })
                .collect();
            let curve = gamma_curve(nc);
            let (frames, valid): (Vec<Image>, Vec<Plane<u8>>) =
                codes.iter().zip(&ts).map(|(c, t)| warp_codes(c, t)).unzip();
            // some pixels come from outside the frame: the masks matter
            assert!(valid[0].data().contains(&0) && valid[3].data().contains(&0));
            let plain = merge(&frames, &valid, &exposures, &curve).unwrap();
            let fused = merge_warped(&codes, &ts, &exposures, &curve).unwrap();
            assert_eq!(
                bits_of(&plain.radiance),
                bits_of(&fused.radiance),
                "{nc} {bits}"
            );
            assert_eq!(plain.trusted, fused.trusted);
            let hat = Weighting::HatTimesExposure;
            let a = merge_with(&frames, &valid, &exposures, &curve, hat).unwrap();
            let b = merge_warped_with(&codes, &ts, &exposures, &curve, hat).unwrap();
            assert_eq!(bits_of(&a.radiance), bits_of(&b.radiance));
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let again = pool.install(|| merge_warped(&codes, &ts, &exposures, &curve).unwrap());
                assert_eq!(bits_of(&again.radiance), bits_of(&fused.radiance));
            }
        }
    }

    /// The response recovered from compact frames and their motions is the one recovered
    /// from the warped frames, bit for bit (8-bit RGB and 16-bit grey, the reference at the
    /// identity), and does not depend on the thread count.
    #[test]
    fn recover_warped_is_recover_of_warped_frames_bit_for_bit() {
        let (w, h) = (97, 71);
        let ts = [
            Transform {
                dx: 3.25,
                dy: -1.5,
                theta_deg: 0.8,
            },
            Transform {
                dx: -7.0,
                dy: 2.0,
                theta_deg: 0.0,
            },
            Transform::default(),
            Transform {
                dx: 0.4,
                dy: 0.7,
                theta_deg: -2.5,
            },
        ];
        let exposures = [0.25, 0.5, 1.0, 2.0];
        for (nc, bits) in [(3, 8), (1, 16)] {
            let codes: Vec<Codes> = exposures
                .iter()
                .map(|&t| {
                    let mut v = Vec::with_capacity(w * h * nc);
                    for y in 0..h {
                        for x in 0..w {
                            for c in 0..nc {
                                let e = (0.02 + (x as f64 / w as f64).powi(2) * 1.5)
                                    * (1.0 + 0.3 * ((y / 9) % 3) as f64)
                                    * (1.0 - 0.1 * c as f64)
                                    * t;
                                v.push((e.min(1.0).powf(1.0 / 2.2) * 65535.0).round());
                            }
                        }
                    }
                    let data = if bits == 8 {
                        CodeData::U8(v.iter().map(|&s| (s / 257.0).round() as u8).collect())
                    } else {
                        CodeData::U16(v.iter().map(|&s| s as u16).collect())
                    };
                    Codes::new(w, h, nc, data)
                })
                .collect();
            let (frames, valid): (Vec<Image>, Vec<Plane<u8>>) =
                codes.iter().zip(&ts).map(|(c, t)| warp_codes(c, t)).unzip();
            let p = crate::response::ResponseParams {
                samples: 300,
                ..Default::default()
            };
            let a = crate::response::recover(&frames, &valid, &exposures, 2, &p).unwrap();
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let b = pool.install(|| {
                    crate::response::recover_warped(&codes, &ts, &exposures, 2, &p).unwrap()
                });
                for (ga, gb) in a.g.iter().zip(&b.g) {
                    let ba: Vec<u64> = ga.iter().map(|v| v.to_bits()).collect();
                    let bb: Vec<u64> = gb.iter().map(|v| v.to_bits()).collect();
                    assert_eq!(ba, bb, "{nc} {bits} {threads}");
                }
            }
            assert!(crate::response::recover_warped(&codes, &ts[..2], &exposures, 2, &p).is_err());
            assert!(crate::response::recover_warped(&codes, &ts, &exposures, 9, &p).is_err());
        }
    }

    /// The packed lookups are the plain ones, bit for bit, over fractional and integer
    /// codes, the ends and beyond.
    #[test]
    fn packed_lookups_match() {
        let curve = gamma_curve(3);
        let t = Tables::new(&curve, &[0.25, 1.0, 4.0], Weighting::Noise, 3).unwrap();
        let mut zs = vec![-1.0f32, 0.0, 254.99998, 255.0, 255.5, 300.0];
        let mut s = 7u32;
        for k in 0..256 {
            zs.push(k as f32);
            zs.push(k as f32 + 0.5);
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            zs.push(k as f32 + (s >> 8) as f32 / (1u32 << 24) as f32);
        }
        // the AVX2 kernel's shortcut: exactly 1 below hi_flat (232: the taper's full range)
        assert_eq!(t.hi_flat, 232.0);
        for &z in &zs {
            let h = lookup(&t.hi, z).to_bits();
            assert_eq!(lookup_hi(&t.hi_packed, z).to_bits(), h, "{z}");
            if z < t.hi_flat {
                assert_eq!(h, 1.0f32.to_bits(), "{z}");
            }
            for i in 0..3 {
                for c in 0..3 {
                    let (a, b) = lookup2(&t.wl[i][c], &t.wxl[i][c], z);
                    let (pa, pb) = lookup_packed(&t.packed[i * 3 + c], z);
                    assert_eq!(
                        (a.to_bits(), b.to_bits()),
                        (pa.to_bits(), pb.to_bits()),
                        "{z}"
                    );
                }
            }
        }
    }

    /// The subsample the response is recovered from holds exactly the warped frame's values
    /// and validity at every `step`-th pixel.
    #[test]
    fn sampled_warp_is_a_subsample_of_the_warp() {
        let codes = random_codes(50, 37, 3, 8, 3);
        for t in [
            Transform::default(),
            Transform {
                dx: 5.5,
                dy: -3.0,
                theta_deg: 1.2,
            },
        ] {
            let (full, fm) = warp_codes(&codes, &t);
            let (sub, sm) = warp_sampled(&codes, &t, 3);
            assert_eq!((sub.width(), sub.height()), (17, 13));
            for y in 0..13 {
                for x in 0..17 {
                    assert_eq!(sm.get(x, y), fm.get(3 * x, 3 * y));
                    for c in 0..3 {
                        assert_eq!(
                            sub.channels[c].get(x, y).to_bits(),
                            full.channels[c].get(3 * x, 3 * y).to_bits()
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn merge_warped_refuses_inconsistent_inputs() {
        let a = random_codes(20, 20, 3, 8, 1);
        let b = random_codes(21, 20, 3, 8, 2);
        let c = gamma_curve(3);
        let t = [Transform::default(); 2];
        let m = merge_warped(&[a.clone(), b], &t, &[1.0, 2.0], &c)
            .unwrap_err()
            .to_string();
        assert!(m.contains("frame 1 is 21x20"), "{m}");
        assert!(merge_warped(&[a.clone(), a.clone()], &t[..1], &[1.0, 2.0], &c).is_err());
        assert!(merge_warped(&[a.clone(), a.clone()], &t, &[1.0, 0.0], &c).is_err());
        assert!(merge_warped(&[a.clone(), a], &t, &[1.0, 2.0], &gamma_curve(1)).is_err());
    }

    /// The response subsample: every pixel up to 4 MP (the 2000x1500 speed case keeps the
    /// full-frame path), then the smallest step that fits.
    #[test]
    fn response_step_by_size() {
        use crate::pipeline::{response_step, RESPONSE_MAX_PIXELS};
        assert_eq!(response_step(2000, 1500), 1);
        assert_eq!(response_step(3000, 2000), 2);
        assert_eq!(response_step(6000, 4000), 3);
        for (w, h) in [(2001, 2000), (6000, 4000), (12000, 9000), (7, 100_000_000)] {
            let s = response_step(w, h);
            assert!(w.div_ceil(s) * h.div_ceil(s) <= RESPONSE_MAX_PIXELS);
            assert!(s == 1 || w.div_ceil(s - 1) * h.div_ceil(s - 1) > RESPONSE_MAX_PIXELS);
        }
    }
}
