//! The AVX2 kernel of the fused 8-bit RGB warp + merge ([`super::fused::merge_fused_rgb8`]): eight
//! output pixels at a time, the same operations as [`super::fused::fused_pixel`] lane by lane, so
//! the same bits.
//!
//! Why `unsafe` (the crate's only use): the warp's bilinear reads and the per-code table
//! lookups are gathers, which the scalar code does one element at a time. With
//! `_mm256_i32gather_*` (raw-pointer intrinsics) and one dispatch into a
//! `#[target_feature(enable = "avx2")]` function after the run-time check, the merge of the
//! five-frame 2000x1500 case takes 2.0x less time single-threaded (stagebench-style min of 12
//! runs, same machine, alternating: 390 -> 194 ms), its stage in the end-to-end run 418 -> 233
//! ms (2 threads, loaded machine); see the commit messages. Every gather reads inside its
//! slice: the sample positions are clamped into the frame before the offsets are formed (as in
//! [`crate::align::rigid::RowWarp`]), table indices are clamped codes `0..=255`, and
//! [`row_checked`] checks the sizes the 32-bit offsets need.
//!
//! Bit-identity with the scalar path: only IEEE operations that round the same (mul, add,
//! sub, div, conversions; no FMA contraction happens in Rust without `mul_add`); min/max
//! written with the operand order that matches `clamp` and `max` on these non-negative,
//! non-NaN values; lanes outside a frame get weight 0, which adds `+0` to the non-negative
//! sums (as skipping them does); the no-weight fallback (a zero denominator) reads the same
//! frame, chosen lane by lane as [`super::rows::fallback`] does, through the scalar
//! [`super::lookup`]. The tests compare the paths bit for bit.
#![allow(unsafe_code)]

use super::{FusedFrame, Tables, LUT};
use std::arch::x86_64::*;

/// Whether this processor has AVX2 (checked once, then cached by std).
#[inline]
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx2")
}

/// The AVX2 kernel over the first `8 * (w / 8)` pixels of one output row; returns how many
/// pixels it filled (0 when a frame is too large for 32-bit offsets: the caller does the
/// rest with [`fused_pixel`]). Call only where [`available`] is true.
pub(super) fn row_checked(
    w: usize,
    frames: &[FusedFrame],
    tabs: &[[[f32; 4]; LUT]],
    t: &Tables,
    o: [&mut [f32]; 3],
    trow: &mut [u8],
) -> usize {
    assert!(available(), "AVX2 kernel called without AVX2");
    let fits = frames.iter().all(|f| f.v.len() < i32::MAX as usize / 2)
        && tabs.len() >= 3 * frames.len()
        && o.iter().all(|r| r.len() >= w)
        && trow.len() >= w;
    if !fits {
        return 0;
    }
    // SAFETY: AVX2 is available (asserted above); row's memory accesses are checked there.
    unsafe { row(w, frames, tabs, t, o, trow) }
}

/// Per frame and row: the warp's constants broadcast.
struct Lanes {
    m0: __m256d,
    m3: __m256d,
    bx: __m256d,
    by: __m256d,
    wmax: __m256d,
    hmax: __m256d,
    /// `w - 2`, `h - 2`
    wm2: __m128i,
    hm2: __m128i,
    /// `w` (for the offsets), `3 w` (the row below)
    w: __m256i,
    w3: __m256i,
    lo: __m256i,
    hi: __m256i,
    /// the frame's width
    fw: usize,
}

#[target_feature(enable = "avx2")]
fn row(
    w: usize,
    frames: &[FusedFrame],
    tabs: &[[[f32; 4]; LUT]],
    t: &Tables,
    o: [&mut [f32]; 3],
    trow: &mut [u8],
) -> usize {
    let n = frames.len();
    let [o0, o1, o2] = o;
    let lanes: Vec<Lanes> = frames
        .iter()
        .map(|f| {
            let (m0, m3, bx, by, wmax, hmax, fw, fh) = match &f.warp {
                Some(r) => (r.m0, r.m3, r.bx, r.by, r.wmax, r.hmax, r.w, r.h),
                None => (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2, 2),
            };
            Lanes {
                m0: _mm256_set1_pd(m0),
                m3: _mm256_set1_pd(m3),
                bx: _mm256_set1_pd(bx),
                by: _mm256_set1_pd(by),
                wmax: _mm256_set1_pd(wmax),
                hmax: _mm256_set1_pd(hmax),
                wm2: _mm_set1_epi32(fw as i32 - 2),
                hm2: _mm_set1_epi32(fh as i32 - 2),
                w: _mm256_set1_epi32(fw as i32),
                w3: _mm256_set1_epi32(3 * fw as i32),
                lo: _mm256_set1_epi32(f.lo.min(i32::MAX as usize) as i32),
                hi: _mm256_set1_epi32(f.hi.min(i32::MAX as usize) as i32),
                fw,
            }
        })
        .collect();
    let zero = _mm256_setzero_ps();
    let c255 = _mm256_set1_ps(255.0);
    let lane_ix = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let hi_t = t.hi_packed.as_ptr() as *const f32;
    let (hi_flat, one) = (_mm256_set1_ps(t.hi_flat), _mm256_set1_ps(1.0));
    let blocks = w / 8;
    for b in 0..blocks {
        let x0 = b * 8;
        let xs = _mm256_add_epi32(_mm256_set1_epi32(x0 as i32), lane_ix);
        let mut num = [zero; 3];
        let mut den = [zero; 3];
        let mut bw = zero;
        let mut bi = _mm256_set1_epi32(255);
        // the no-weight fallback's state (as fused_pixel): first and last valid frame, any
        // valid frame unclipped, and every frame's samples (0 outside it)
        let none = _mm256_set1_epi32(255);
        let (mut first, mut last, mut anyu) = (none, _mm256_setzero_si256(), zero);
        let mut zall = [[[0.0f32; 8]; 3]; super::FUSED_MAX_FRAMES];
        for (i, (f, l)) in frames.iter().zip(&lanes).enumerate() {
            // inside: lo <= x < hi
            let valid =
                _mm256_andnot_si256(_mm256_cmpgt_epi32(l.lo, xs), _mm256_cmpgt_epi32(l.hi, xs));
            if _mm256_movemask_epi8(valid) == 0 {
                continue;
            }
            let z = match &f.warp {
                Some(_) => sample(f.v, l, x0),
                None if 3 * x0 + 28 <= f.v.len() => {
                    // SAFETY: the 28 bytes from 3 x0 lie inside v (checked above)
                    let d = unsafe { load_run(f.v, 3 * x0) };
                    [unpack(d, 0), unpack(d, 1), unpack(d, 2)]
                }
                None => {
                    let p = &f.v[3 * x0..3 * x0 + 24];
                    let ch = |c: usize| {
                        _mm256_cvtepi32_ps(_mm256_setr_epi32(
                            p[c] as i32,
                            p[3 + c] as i32,
                            p[6 + c] as i32,
                            p[9 + c] as i32,
                            p[12 + c] as i32,
                            p[15 + c] as i32,
                            p[18 + c] as i32,
                            p[21 + c] as i32,
                        ))
                    };
                    [ch(0), ch(1), ch(2)]
                }
            };
            let iv = _mm256_set1_epi32(i as i32);
            let is_first = _mm256_and_si256(valid, _mm256_cmpeq_epi32(first, none));
            first = _mm256_blendv_epi8(first, iv, is_first);
            last = _mm256_blendv_epi8(last, iv, valid);
            for (zc, out) in z.iter().zip(zall[i].iter_mut()) {
                let zv = _mm256_and_ps(*zc, _mm256_castsi256_ps(valid));
                // SAFETY: out is 8 f32
                unsafe { _mm256_storeu_ps(out.as_mut_ptr(), zv) };
            }
            let m = _mm256_max_ps(_mm256_max_ps(_mm256_max_ps(zero, z[0]), z[1]), z[2]);
            // below hi_flat the table is [1, 0]: 1 + 0 fr = 1 exactly, without the gathers
            let s = if _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(m, hi_flat)) == 0xff {
                one
            } else {
                lookup2(hi_t, m, zero, c255)
            };
            // weight 0 outside the frame (skipped by the scalar path: +0 to the sums)
            let s = _mm256_and_ps(s, _mm256_castsi256_ps(valid));
            // the lanes that weigh (the scalar path skips s == 0: their products are masked
            // to +0, which leaves the non-negative sums as they are even for an infinite
            // table entry)
            let sm = _mm256_cmp_ps::<_CMP_GT_OQ>(s, zero);
            anyu = _mm256_or_ps(anyu, sm);
            if _mm256_movemask_ps(sm) == 0 {
                continue;
            }
            let tab = tabs[3 * i..3 * i + 3].as_ptr() as *const f32;
            for (c, zc) in z.iter().enumerate() {
                // SAFETY: tab points at three tables of LUT x 4 f32 (length checked in
                // row_checked); lookup4 reads entries 0..LUT of table c
                let (lw, lx) = lookup4(unsafe { tab.add(c * LUT * 4) }, *zc, zero, c255);
                let wt = _mm256_and_ps(_mm256_mul_ps(lw, s), sm);
                num[c] = _mm256_add_ps(num[c], _mm256_and_ps(_mm256_mul_ps(lx, s), sm));
                den[c] = _mm256_add_ps(den[c], wt);
                if c == 1 {
                    let gt = _mm256_cmp_ps::<_CMP_GT_OQ>(wt, bw);
                    bw = _mm256_blendv_ps(bw, wt, gt);
                    bi = _mm256_blendv_epi8(bi, iv, _mm256_castps_si256(gt));
                }
            }
        }
        let out: [__m256; 3] = std::array::from_fn(|c| _mm256_div_ps(num[c], den[c]));
        let oks: [i32; 3] =
            std::array::from_fn(|c| _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(den[c], zero)));
        if oks == [0xff; 3] {
            // every lane weighs in every channel (the common case): bi is set everywhere
            for (oc, v) in [&mut *o0, &mut *o1, &mut *o2].into_iter().zip(out) {
                let dst = &mut oc[x0..x0 + 8];
                // SAFETY: dst is 8 f32
                unsafe { _mm256_storeu_ps(dst.as_mut_ptr(), v) };
            }
            let mut bis = [0i32; 8];
            // SAFETY: bis is 8 i32
            unsafe { _mm256_storeu_si256(bis.as_mut_ptr() as *mut __m256i, bi) };
            for (d, b) in trow[x0..x0 + 8].iter_mut().zip(bis) {
                *d = b as u8;
            }
            continue;
        }
        let mut vals = [[0.0f32; 8]; 3];
        for (v, oc) in vals.iter_mut().zip(out) {
            // SAFETY: v is 8 f32
            unsafe { _mm256_storeu_ps(v.as_mut_ptr(), oc) };
        }
        // fallback(first, last, any_unclipped, n)
        let k = _mm256_blendv_epi8(first, last, _mm256_castps_si256(anyu));
        let k = _mm256_blendv_epi8(
            k,
            _mm256_set1_epi32((n / 2) as i32),
            _mm256_cmpeq_epi32(first, none),
        );
        let (mut ks, mut bis) = ([0i32; 8], [0i32; 8]);
        // SAFETY: ks and bis are 8 i32
        unsafe {
            _mm256_storeu_si256(ks.as_mut_ptr() as *mut __m256i, k);
            _mm256_storeu_si256(bis.as_mut_ptr() as *mut __m256i, bi);
        }
        for (c, (oc, v)) in [&mut *o0, &mut *o1, &mut *o2]
            .into_iter()
            .zip(&vals)
            .enumerate()
        {
            for j in 0..8 {
                oc[x0 + j] = if oks[c] & (1 << j) != 0 {
                    v[j]
                } else {
                    let k = ks[j] as usize;
                    super::lookup(&t.xs[c], zall[k][c][j]) * t.inv_t[k]
                };
            }
        }
        for j in 0..8 {
            trow[x0 + j] = if bis[j] == 255 {
                ks[j] as u8
            } else {
                bis[j] as u8
            };
        }
    }
    blocks * 8
}

/// The bilinear samples of the three channels at output pixels `x0..x0 + 8` of a warped
/// frame (as `RowWarp::sample`, lane by lane; positions clamped into the frame, so every
/// read is inside `v`).
#[inline]
#[target_feature(enable = "avx2")]
fn sample(v: &[u8], l: &Lanes, x0: usize) -> [__m256; 3] {
    let zero_d = _mm256_setzero_pd();
    let xa = _mm256_setr_pd(x0 as f64, (x0 + 1) as f64, (x0 + 2) as f64, (x0 + 3) as f64);
    let xb = _mm256_setr_pd(
        (x0 + 4) as f64,
        (x0 + 5) as f64,
        (x0 + 6) as f64,
        (x0 + 7) as f64,
    );
    // clamp(0, max): max(0, s) then min(max, .) (the operand order of f64::clamp on non-NaN)
    let pos = |m: __m256d, b: __m256d, mx: __m256d, xf: __m256d| {
        _mm256_min_pd(
            mx,
            _mm256_max_pd(zero_d, _mm256_add_pd(_mm256_mul_pd(m, xf), b)),
        )
    };
    let (sxa, sxb) = (pos(l.m0, l.bx, l.wmax, xa), pos(l.m0, l.bx, l.wmax, xb));
    let (sya, syb) = (pos(l.m3, l.by, l.hmax, xa), pos(l.m3, l.by, l.hmax, xb));
    // truncation (floor: non-negative), at most w - 2 / h - 2; the fraction in f64, then f32
    let (x0a, x0b) = (
        _mm_min_epi32(_mm256_cvttpd_epi32(sxa), l.wm2),
        _mm_min_epi32(_mm256_cvttpd_epi32(sxb), l.wm2),
    );
    let (y0a, y0b) = (
        _mm_min_epi32(_mm256_cvttpd_epi32(sya), l.hm2),
        _mm_min_epi32(_mm256_cvttpd_epi32(syb), l.hm2),
    );
    let frac = |s: __m256d, i: __m128i| _mm256_cvtpd_ps(_mm256_sub_pd(s, _mm256_cvtepi32_pd(i)));
    let fx = _mm256_set_m128(frac(sxb, x0b), frac(sxa, x0a));
    let fy = _mm256_set_m128(frac(syb, y0b), frac(sya, y0a));
    let ix = _mm256_set_m128i(x0b, x0a);
    let iy = _mm256_set_m128i(y0b, y0a);
    // byte offset of the top-left neighbour: (y0 w + x0) 3
    let p = _mm256_add_epi32(_mm256_mullo_epi32(iy, l.w), ix);
    let i0 = _mm256_add_epi32(p, _mm256_add_epi32(p, p));
    let i1 = _mm256_add_epi32(i0, l.w3);
    // the common case at small angles: the eight lanes read one pair of source rows at
    // consecutive columns, so their neighbours are two runs of 27 bytes, loaded whole and
    // spread into lanes (the same integers as the gathers below, at a fraction of the cost)
    let (cx, cy) = (_mm_cvtsi128_si32(x0a), _mm_cvtsi128_si32(y0a));
    let run = _mm256_add_epi32(
        _mm256_set1_epi32(cx),
        _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
    );
    let same = _mm256_and_si256(
        _mm256_cmpeq_epi32(ix, run),
        _mm256_cmpeq_epi32(iy, _mm256_set1_epi32(cy)),
    );
    // (cx, cy >= 0: truncations of clamped non-negative positions)
    let c0 = (cy as usize * l.fw + cx as usize) * 3;
    let c1 = c0 + 3 * l.fw;
    let [a, b, cc, e] = if _mm256_movemask_epi8(same) == -1 && c1 + 28 <= v.len() {
        // SAFETY: the 28 bytes from c0 and from c1 lie inside v (c0 < c1, checked above)
        let (r0, r1) = unsafe { (load_run(v, c0), load_run(v, c1)) };
        let left = |d: __m256i| std::array::from_fn(|c| unpack(d, c));
        let right = |d: __m256i| std::array::from_fn(|c| unpack(d, c + 3));
        [left(r0), right(r0), left(r1), right(r1)]
    } else {
        gathered(v, i0, i1)
    };
    std::array::from_fn(|c| {
        let t = _mm256_add_ps(a[c], _mm256_mul_ps(_mm256_sub_ps(b[c], a[c]), fx));
        let u = _mm256_add_ps(cc[c], _mm256_mul_ps(_mm256_sub_ps(e[c], cc[c]), fx));
        _mm256_add_ps(t, _mm256_mul_ps(_mm256_sub_ps(u, t), fy))
    })
}

/// Bytes `o..o + 12` and `o + 12..o + 28` of `v` in the low and high halves of a vector: the
/// interleaved RGB codes of four pixels (and one more) in each half.
///
/// # Safety
/// `o + 28 <= v.len()`; AVX2 available.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn load_run(v: &[u8], o: usize) -> __m256i {
    debug_assert!(o + 28 <= v.len());
    // SAFETY: the caller's bound: both 16-byte loads end at or before o + 28
    unsafe {
        let p = v.as_ptr().add(o);
        _mm256_set_m128i(
            _mm_loadu_si128(p.add(12) as *const __m128i),
            _mm_loadu_si128(p as *const __m128i),
        )
    }
}

/// Channel `k % 3` of the four pixels of each half of a [`load_run`] vector (the pixel after
/// each for `k >= 3`: byte `3 j + k` of a half into lane `j`), as f32.
#[inline]
#[target_feature(enable = "avx2")]
fn unpack(d: __m256i, k: usize) -> __m256 {
    let z = -1i8; // pshufb: a set high bit writes 0
    let b = |j: usize| (3 * j + k) as i8;
    #[rustfmt::skip]
    let m = _mm256_setr_epi8(
        b(0), z, z, z, b(1), z, z, z, b(2), z, z, z, b(3), z, z, z,
        b(0), z, z, z, b(1), z, z, z, b(2), z, z, z, b(3), z, z, z,
    );
    _mm256_cvtepi32_ps(_mm256_shuffle_epi8(d, m))
}

/// The four neighbours' codes of [`sample`] by gathers at byte offsets `i0` (top-left) and
/// `i1` (bottom-left): `[top-left, top-right, bottom-left, bottom-right]`, each per channel.
#[inline]
#[target_feature(enable = "avx2")]
fn gathered(v: &[u8], i0: __m256i, i1: __m256i) -> [[__m256; 3]; 4] {
    let two = _mm256_set1_epi32(2);
    let base = v.as_ptr() as *const i32;
    // SAFETY: x0 <= w - 2 and y0 <= h - 2, so the bytes i0..i0 + 6 and i1..i1 + 6 (the two
    // neighbour pairs) lie inside v (w h 3 bytes; row_checked: offsets fit in i32); each
    // gather reads 4 bytes at i0, i0 + 2, i1, i1 + 2
    let (d0, d1, d2, d3) = unsafe {
        (
            _mm256_i32gather_epi32::<1>(base, i0),
            _mm256_i32gather_epi32::<1>(base, _mm256_add_epi32(i0, two)),
            _mm256_i32gather_epi32::<1>(base, i1),
            _mm256_i32gather_epi32::<1>(base, _mm256_add_epi32(i1, two)),
        )
    };
    debug_assert!(v.len() >= 6);
    let byte = _mm256_set1_epi32(0xff);
    let f = |x: __m256i| _mm256_cvtepi32_ps(x);
    // d0 = [r0 g0 b0 r1], d1 = [b0 r1 g1 b1] (little endian)
    let left = |d: __m256i| {
        [
            f(_mm256_and_si256(d, byte)),
            f(_mm256_and_si256(_mm256_srli_epi32::<8>(d), byte)),
            f(_mm256_and_si256(_mm256_srli_epi32::<16>(d), byte)),
        ]
    };
    let right = |da: __m256i, db: __m256i| {
        [
            f(_mm256_srli_epi32::<24>(da)),
            f(_mm256_and_si256(_mm256_srli_epi32::<16>(db), byte)),
            f(_mm256_srli_epi32::<24>(db)),
        ]
    };
    [left(d0), right(d0, d1), left(d2), right(d2, d3)]
}

/// `lookup_hi` lane by lane: `e[0] + e[1] f` of the table of `(value, difference)` pairs at
/// the clamped code's integer part.
#[inline]
#[target_feature(enable = "avx2")]
fn lookup2(tab: *const f32, z: __m256, zero: __m256, c255: __m256) -> __m256 {
    let z = _mm256_min_ps(c255, _mm256_max_ps(zero, z));
    let i = _mm256_cvttps_epi32(z);
    let fr = _mm256_sub_ps(z, _mm256_cvtepi32_ps(i));
    let k = _mm256_add_epi32(i, i);
    // SAFETY: 0 <= i <= 255 (clamped), tab holds LUT pairs
    let (e0, e1) = unsafe {
        (
            _mm256_i32gather_ps::<4>(tab, k),
            _mm256_i32gather_ps::<4>(tab.add(1), k),
        )
    };
    _mm256_add_ps(e0, _mm256_mul_ps(e1, fr))
}

/// `lookup_packed` lane by lane: the weight and numerator of a packed table (LUT entries of
/// 4 f32) at the clamped code.
#[inline]
#[target_feature(enable = "avx2")]
fn lookup4(tab: *const f32, z: __m256, zero: __m256, c255: __m256) -> (__m256, __m256) {
    let z = _mm256_min_ps(c255, _mm256_max_ps(zero, z));
    let i = _mm256_cvttps_epi32(z);
    let fr = _mm256_sub_ps(z, _mm256_cvtepi32_ps(i));
    // eight 16-byte entries loaded whole and transposed (cheaper than four gathers)
    let mut ix = [0i32; 8];
    // SAFETY: ix is 8 i32
    unsafe { _mm256_storeu_si256(ix.as_mut_ptr() as *mut __m256i, i) };
    // SAFETY: 0 <= ix[j] <= 255 (clamped codes), tab holds LUT entries of 4 f32
    let r = |j: usize| unsafe { _mm_loadu_ps(tab.add(ix[j] as usize * 4)) };
    let (v0, v1) = (_mm256_set_m128(r(4), r(0)), _mm256_set_m128(r(5), r(1)));
    let (v2, v3) = (_mm256_set_m128(r(6), r(2)), _mm256_set_m128(r(7), r(3)));
    let (t0, t1) = (_mm256_unpacklo_ps(v0, v1), _mm256_unpackhi_ps(v0, v1));
    let (t2, t3) = (_mm256_unpacklo_ps(v2, v3), _mm256_unpackhi_ps(v2, v3));
    let e0 = _mm256_shuffle_ps::<0b01_00_01_00>(t0, t2);
    let e1 = _mm256_shuffle_ps::<0b11_10_11_10>(t0, t2);
    let e2 = _mm256_shuffle_ps::<0b01_00_01_00>(t1, t3);
    let e3 = _mm256_shuffle_ps::<0b11_10_11_10>(t1, t3);
    (
        _mm256_add_ps(e0, _mm256_mul_ps(e1, fr)),
        _mm256_add_ps(e2, _mm256_mul_ps(e3, fr)),
    )
}
