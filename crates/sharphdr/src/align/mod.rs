//! Alignment (paper 3.1, Ward 2003): median-threshold bitmaps on a pyramid, integer shift plus
//! in-plane rotation searched coarse to fine, refined to sub-pixel; one bilinear warp per frame
//! with a validity mask.

pub mod mtb;
mod pyramid;
pub mod refine;
pub mod rigid;
pub mod verify;

use crate::error::{Error, Result};
use crate::image::{Codes, Image, Plane};
use rayon::prelude::*;

use pyramid::{
    clean, clean_pyramid, clean_pyramid_of, clip_fractions, extend_pyramid, half_level_of_codes,
};
pub use rigid::warp;
pub use verify::{Candidate, Check, Estimate};

/// A rigid motion of a frame against the reference: a scene point at pixel p of the reference
/// appears in the frame at `A (p - c) + c + (dx, dy)`, `c` the image centre,
/// `A = [[cos t, sin t], [-sin t, cos t]]`, `t = theta_deg` (OpenCV's `getRotationMatrix2D`).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Transform {
    /// Shift in pixels, x right.
    pub dx: f64,
    /// Shift in pixels, y down.
    pub dy: f64,
    /// Rotation in degrees.
    pub theta_deg: f64,
}

/// Parameters of [`estimate`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AlignParams {
    /// Largest shift searched, pixels. Default 96, range 0..=1024.
    pub max_shift_px: u32,
    /// Largest rotation searched, degrees. Default 3.5, range 0..=10.
    pub max_rotation_deg: f64,
    /// Refine the integer result to sub-pixel shift and finer angle. Default true.
    pub subpixel: bool,
    /// Bracket alignment ([`crate::pipeline::reconstruct`]): each frame two or more
    /// exposure steps shorter than the reference is aligned to the next longer frame and its
    /// motion chained to the reference's ([`compose`]), instead of aligned to the reference
    /// directly. Default true: a short frame has more in common with its neighbour (one step
    /// of exposure, less blur) than with a reference two or more steps longer and blurred.
    /// Longer frames stay aligned to the reference (their neighbours are more blurred).
    /// Measurements: `docs/tuning.md` (Alignment).
    pub chain_short: bool,
}

impl Default for AlignParams {
    fn default() -> Self {
        AlignParams {
            max_shift_px: 96,
            max_rotation_deg: 3.5,
            subpixel: true,
            chain_short: true,
        }
    }
}

/// The motion of frame `i` against the reference from `pair`, frame `i`'s motion against a
/// frame `j`, and `next`, frame `j`'s motion against the reference: a reference point `p`
/// appears in `j` at `A_n (p - c) + c + d_n` and that point in `i` at
/// `A_p (A_n (p - c) + d_n) + c + d_p`, so the angles add and the shift is `A_p d_n + d_p`
/// (rotations about the same centre `c`, which cancels).
pub fn compose(pair: &Transform, next: &Transform) -> Transform {
    let (s, c) = pair.theta_deg.to_radians().sin_cos();
    Transform {
        dx: c * next.dx + s * next.dy + pair.dx,
        dy: -s * next.dx + c * next.dy + pair.dy,
        theta_deg: pair.theta_deg + next.theta_deg,
    }
}

/// The grey plane alignment works on: green for RGB, the only channel for grey (a copy of
/// [`Image::guide_channel`]).
pub fn to_grey(img: &Image) -> Plane<f32> {
    img.guide_channel().clone()
}

/// Smallest image side accepted by [`estimate`], pixels.
pub const MIN_SIDE: usize = 16;
/// The coarsest bitmap level keeps at least this many pixels on its shorter side.
const COARSE_MIN_SIDE: usize = 48;
/// The refinement's finest level has at most this many pixels (a 2000x1500 frame is refined
/// at half resolution: its accuracy there is still a small fraction of a full pixel).
const REFINE_MAX_PIXELS: usize = 600_000;
/// Smoothing of the finest refinement level, full-resolution pixels: frames with different
/// blur agree best at a scale of a few pixels (`docs/tuning.md`).
const REFINE_SIGMA_FULL: f64 = 3.0;
/// Smoothing of the coarser refinement levels, level pixels.
const REFINE_SIGMA_COARSE: f64 = 1.0;
/// The Gauss-Newton result at the finest refinement level is trusted only when at least this
/// fraction of the level's pixels is usable (unclipped, not near-black) in both frames;
/// otherwise the bitmap search goes on to full resolution instead: on so few pixels the
/// refinement drifts where the bitmaps, which need no mid-tones, do not (`docs/tuning.md`).
const MIN_REFINE_USABLE: f64 = 0.05;

/// Estimates the motion of `moving` against `reference`, both grey code planes in `[0, 255]`
/// of the same size (see [`Transform`] for the convention).
///
/// Coarse to fine: at the coarsest level of a box pyramid, a full search over integer shifts
/// within `max_shift_px` and rotations within `max_rotation_deg` (angle step about one pixel of
/// arc at the image corner) of the XOR cost of median-threshold bitmaps with exclusion bitmaps;
/// at each finer level a search of +-1 pixel and +-2 angle steps around the doubled estimate.
/// Then, when `subpixel`, Gauss-Newton refinement of `(dx, dy, theta)` on histogram-matched,
/// smoothed planes with clipped pixels masked. Errors: planes of different sizes, a side
/// below [`MIN_SIDE`], parameters out of range.
///
/// To align several frames to one reference, prepare it once with [`Reference::new`] and
/// call [`Reference::estimate`] per frame: the result is the same, bit for bit.
pub fn estimate(
    reference: &Plane<f32>,
    moving: &Plane<f32>,
    params: &AlignParams,
) -> Result<Transform> {
    Reference::new(reference, params)?.estimate(moving)
}

/// 1 where a code is usable by the refinement (not clipped), else 0.
fn usable(p: &Plane<f32>) -> Plane<f32> {
    p.map(|v| {
        if v > refine::CLIP_LOW && v < refine::CLIP_HIGH {
            1.0f32
        } else {
            0.0
        }
    })
}

/// A reference plane prepared for [`Reference::estimate`]: its pyramid, clipping fractions and
/// smoothed refinement levels, computed once for all the frames aligned to it.
pub struct Reference {
    params: AlignParams,
    size: (usize, usize),
    levels: usize,
    refine_end: usize,
    refine_start: usize,
    mtb_end: usize,
    /// The cleaned pyramid, levels `0..=levels` (level 0 the full-resolution plane, kept for
    /// the bitmap search below `mtb_end` when a frame's refinement is not trusted, see
    /// [`MIN_REFINE_USABLE`]).
    pyr: Vec<Plane<f32>>,
    clip: (f64, f64),
    /// Per refinement level `l` (index `l - refine_end`): the smoothed reference and its
    /// smoothed usability mask, made on first use ([`Reference::smoothed_levels`]).
    refine_levels: std::sync::OnceLock<Vec<(Plane<f32>, Plane<f32>)>>,
    /// The smoothed usability mask of the finest refinement level (`None` without
    /// refinement), made at once for [`Reference::refine_bound`].
    end_mask: Option<Plane<f32>>,
    /// [`refine::usable_bound`] of the finest refinement level: the largest usable fraction
    /// any frame's refinement can report (0 without refinement).
    refine_bound: f64,
    /// The bitmaps made so far, by level and threshold quantile (the quantile depends on the
    /// pair, and most pairs share one): each a function of its key only, so which frame made
    /// it first does not change any result.
    bitmaps: std::sync::Mutex<Vec<(usize, u64, std::sync::Arc<mtb::Mtb>)>>,
    /// Per level, the histogram of the pyramid's level, made on first use.
    hists: Vec<std::sync::OnceLock<mtb::Histogram>>,
    /// The check of every frame's candidates ([`verify`]) at the finest refinement level,
    /// made on first use.
    scorer: std::sync::OnceLock<verify::Scorer>,
}

/// One level of a moving frame for the bitmap search: its size and its cleaned values along
/// a row, `span(y, x0, out)` writing the values at `(x0 + i, y)` into `out[i]`.
struct MovingLevel<S> {
    w: usize,
    h: usize,
    span: S,
}

/// A level of a cleaned pyramid as a [`MovingLevel`].
fn plane_level(p: &Plane<f32>) -> MovingLevel<impl Fn(usize, usize, &mut [f32]) + Sync + '_> {
    MovingLevel {
        w: p.width(),
        h: p.height(),
        span: mtb::plane_span(p),
    }
}

impl Reference {
    /// Prepares `reference` (grey codes in `[0, 255]`); errors as [`estimate`].
    pub fn new(reference: &Plane<f32>, params: &AlignParams) -> Result<Reference> {
        Reference::from_plane(reference.clone(), params)
    }

    /// [`Reference::new`] of a plane it may keep (cleaned in place as the pyramid's full
    /// level: no copy).
    pub fn from_plane(reference: Plane<f32>, params: &AlignParams) -> Result<Reference> {
        let (w, h) = (reference.width(), reference.height());
        if w < MIN_SIDE || h < MIN_SIDE {
            return Err(Error::Numerical(format!(
                "image {w}x{h} too small to align (expected at least {MIN_SIDE}x{MIN_SIDE})"
            )));
        }
        if params.max_shift_px > 1024 {
            return Err(Error::InvalidParameter(format!(
                "invalid max_shift_px {} (expected 0..=1024)",
                params.max_shift_px
            )));
        }
        if !(0.0..=10.0).contains(&params.max_rotation_deg) {
            return Err(Error::InvalidParameter(format!(
                "invalid max_rotation_deg {} (expected 0..=10)",
                params.max_rotation_deg
            )));
        }
        let mut levels = 0;
        while (w.min(h) >> (levels + 1)) >= COARSE_MIN_SIDE && levels < 8 {
            levels += 1;
        }
        let mut refine_end = 0;
        while (w >> refine_end) * (h >> refine_end) > REFINE_MAX_PIXELS && refine_end < levels {
            refine_end += 1;
        }
        // the bitmaps go down to the refinement's finest level, the refinement then starts one
        // level above it (a start within a pixel or two of the optimum)
        let refine_start = (refine_end + 1).min(levels);
        let mtb_end = if params.subpixel { refine_end } else { 0 };
        let pyr = clean_pyramid_of(reference, levels);
        // (the same fractions as of the raw plane: they count cleaned values)
        let clip = clip_fractions(&pyr[0]);
        // the finest refinement level's smoothed mask now (for the bound), the rest on first
        // use (a frame whose refinement can run)
        let end_mask = params.subpixel.then(|| {
            refine::gaussian(
                &usable(&pyr[refine_end]),
                refine_sigma(refine_end, refine_end),
            )
        });
        let refine_bound = end_mask.as_ref().map_or(0.0, |m| {
            refine::usable_bound(m, refine_stride(&pyr[refine_end]))
        });
        Ok(Reference {
            refine_bound,
            params: params.clone(),
            size: (w, h),
            levels,
            refine_end,
            refine_start,
            mtb_end,
            pyr,
            clip,
            end_mask,
            refine_levels: std::sync::OnceLock::new(),
            bitmaps: std::sync::Mutex::new(Vec::new()),
            hists: (0..=levels).map(|_| std::sync::OnceLock::new()).collect(),
            scorer: std::sync::OnceLock::new(),
        })
    }

    /// The motion of `moving` (same size as the reference) against the reference; see
    /// [`estimate`].
    pub fn estimate(&self, moving: &Plane<f32>) -> Result<Transform> {
        Ok(self.estimate_checked(moving)?.transform)
    }

    /// [`Reference::estimate`] with the check that chose the motion among its candidates
    /// ([`verify`]).
    pub fn estimate_checked(&self, moving: &Plane<f32>) -> Result<Estimate> {
        self.check_size(moving.width(), moving.height())?;
        let mov_pyr = clean_pyramid(moving, self.levels, self.mtb_end == 0);
        let (w, h) = self.size;
        self.estimate_from(mov_pyr, clip_fractions(moving), &move || MovingLevel {
            w,
            h,
            span: move |y: usize, x0: usize, out: &mut [f32]| {
                for (o, &v) in out.iter_mut().zip(&moving.row(y)[x0..]) {
                    *o = clean(v);
                }
            },
        })
    }

    /// [`Reference::estimate`] of a frame's compact codes (its guide channel): the same
    /// result, bit for bit, without the frame's full-size `f32` guide plane where the bitmaps
    /// stop above full resolution (the default, sub-pixel refinement): the half-resolution
    /// level and the clipping fractions come from the codes in one pass, and a full-resolution
    /// bitmap search samples the codes.
    pub fn estimate_codes(&self, moving: &Codes) -> Result<Transform> {
        Ok(self.estimate_codes_checked(moving)?.transform)
    }

    /// [`Reference::estimate_codes`] with the check that chose the motion ([`verify`]).
    pub fn estimate_codes_checked(&self, moving: &Codes) -> Result<Estimate> {
        self.check_size(moving.width(), moving.height())?;
        if self.mtb_end == 0 {
            return self.estimate_checked(&moving.guide());
        }
        let (l1, clip) = half_level_of_codes(moving);
        let v = extend_pyramid(vec![Plane::new(0, 0), l1], self.levels);
        let (w, h) = self.size;
        let g = moving.guide_index();
        // the full-resolution level reads the codes (no clean needed: codes are in [0, 255])
        self.estimate_from(v, clip, &move || MovingLevel {
            w,
            h,
            span: move |y: usize, x0: usize, out: &mut [f32]| moving.span_into(g, y, x0, out),
        })
    }

    fn check_size(&self, mw: usize, mh: usize) -> Result<()> {
        let (w, h) = self.size;
        if mw != w || mh != h {
            return Err(Error::Bracket(format!(
                "cannot align a {mw}x{mh} frame to a {w}x{h} reference (expected equal sizes)"
            )));
        }
        Ok(())
    }

    /// Per refinement level `l` (index `l - refine_end`): the smoothed reference and its
    /// smoothed usability mask (the same for every frame; made once).
    fn smoothed_levels(&self) -> &[(Plane<f32>, Plane<f32>)] {
        self.refine_levels.get_or_init(|| {
            (self.refine_end..=self.refine_start)
                .map(|l| {
                    let sigma = refine_sigma(l, self.refine_end);
                    let mask = match &self.end_mask {
                        Some(m) if l == self.refine_end => m.clone(),
                        _ => refine::gaussian(&usable(&self.pyr[l]), sigma),
                    };
                    (refine::gaussian(&self.pyr[l], sigma), mask)
                })
                .collect()
        })
    }

    /// The reference's bitmaps at level `l` thresholded at its `q`-quantile, made once.
    fn reference_bitmaps(&self, l: usize, q: f64) -> std::sync::Arc<mtb::Mtb> {
        let key = (l, q.to_bits());
        let find = |v: &Vec<(usize, u64, std::sync::Arc<mtb::Mtb>)>| {
            v.iter()
                .find(|e| (e.0, e.1) == key)
                .map(|e| std::sync::Arc::clone(&e.2))
        };
        if let Some(m) = find(&self.bitmaps.lock().expect("bitmap cache")) {
            return m;
        }
        // made outside the lock (another frame may make the same one meanwhile: the same bits)
        let hist = self.hists[l].get_or_init(|| mtb::Histogram::of(self.pyr[l].data()));
        let m = std::sync::Arc::new(mtb::Mtb::with_threshold(&self.pyr[l], hist.quantile(q)));
        let mut cache = self.bitmaps.lock().expect("bitmap cache");
        if let Some(e) = find(&cache) {
            return e;
        }
        cache.push((key.0, key.1, std::sync::Arc::clone(&m)));
        m
    }

    /// The search and refinement from the moving frame's pyramid (as [`clean_pyramid`]; level
    /// 0 may be empty), clipping fractions and (called only where the refinement is not
    /// trusted) its full-resolution level.
    fn estimate_from<S: Fn(usize, usize, &mut [f32]) + Sync>(
        &self,
        mut mov_pyr: Vec<Plane<f32>>,
        cm: (f64, f64),
        moving_full: &dyn Fn() -> MovingLevel<S>,
    ) -> Result<Estimate> {
        let params = &self.params;
        let (levels, refine_start) = (self.levels, self.refine_start);
        let scorer = self
            .scorer
            .get_or_init(|| verify::Scorer::new(&self.pyr[self.refine_end], self.refine_end));
        let choose = |level: &Plane<f32>, c: &[(Candidate, Transform)]| scorer.choose(level, c);

        // ---- bitmap search, coarse to fine ----
        let quantile = mtb::pair_quantile_of(self.clip, cm);
        let mut t = Transform::default();
        for l in (self.mtb_end..=levels).rev() {
            t = self.bitmap_level(l, &plane_level(&mov_pyr[l]), t, quantile, 2);
        }
        if !params.subpixel {
            return Ok(choose(&mov_pyr[scorer.level()], &[(Candidate::Bitmap, t)]));
        }

        // ---- Gauss-Newton refinement, coarse to fine ----
        let coarse_t = t;
        let mut refined = None;
        let mut trusted = false;
        // (a reference too dim or clipped to leave MIN_REFINE_USABLE usable at the finest
        // level would fail the test below whatever the frame: not run)
        if self.refine_bound >= MIN_REFINE_USABLE {
            if let Some(r) = self.refine_from(&mov_pyr, t) {
                t = r.0;
                refined = Some(r.0);
                trusted = r.1 >= MIN_REFINE_USABLE;
            }
        }
        // a refinement that wandered far from the bitmap result is not trusted
        let coarse_px = (1u64 << refine_start) as f64;
        if (t.dx - coarse_t.dx).abs() > 3.0 * coarse_px
            || (t.dy - coarse_t.dy).abs() > 3.0 * coarse_px
            || (t.theta_deg - coarse_t.theta_deg).abs() > 1.0
            || t.theta_deg.abs() > params.max_rotation_deg + 0.5
        {
            trusted = false;
        }
        // the refinement's result is a candidate when it is trusted; the bitmaps' always
        // (the refinement's first: the check takes the first measurably better than none)
        let mut cands = Vec::new();
        if let (Some(r), true) = (refined, trusted) {
            cands.push((Candidate::Refined, r));
        }
        cands.push((Candidate::Bitmap, coarse_t));
        if trusted || self.mtb_end == 0 {
            // (with `mtb_end` 0 the bitmaps above were at full resolution already)
            return Ok(choose(&mov_pyr[scorer.level()], &cands));
        }
        // too few usable pixels (a dim or mostly clipped pair): the bitmaps, which need no
        // mid-tones, go on to full resolution from their own estimate
        let mut t = coarse_t;
        // the angle is settled above full resolution (half-resolution steps are 0.05 degree
        // on a 2000x1500 frame): at full resolution only the shift is searched, which spares
        // four full-size rotations per frame; above it +-1 step suffices, the coarser level's
        // estimate being within half of its (double) step
        for l in (1..self.mtb_end).rev() {
            t = self.bitmap_level(l, &plane_level(&mov_pyr[l]), t, quantile, 1);
        }
        let score_level = std::mem::replace(&mut mov_pyr[scorer.level()], Plane::new(0, 0));
        drop(mov_pyr);
        let t = self.bitmap_level(0, &moving_full(), t, quantile, 0);
        Ok(choose(&score_level, &[(Candidate::Bitmap, t)]))
    }

    /// One level of the bitmap search: the full search at the coarsest level, else +-1 pixel
    /// and +-`angle_steps` angle steps around `t` (full-resolution units in and out). Each
    /// rotation of the moving level is thresholded at the pair's quantile of its values inside
    /// the frame, the reference at its own.
    fn bitmap_level<S: Fn(usize, usize, &mut [f32]) + Sync>(
        &self,
        l: usize,
        mov: &MovingLevel<S>,
        t: Transform,
        quantile: f64,
        angle_steps: i64,
    ) -> Transform {
        let params = &self.params;
        let levels = self.levels;
        let rm = self.reference_bitmaps(l, quantile);
        let (rw, rh) = (rm.width, rm.height);
        let radius = 0.5 * ((rw.pow(2) + rh.pow(2)) as f64).sqrt();
        let step = (1.0 / radius.max(1.0)).to_degrees();
        let scale = (1u64 << l) as f64;
        let (angles, shifts): (Vec<f64>, Vec<(i64, i64)>) = if l == levels {
            let n = (params.max_rotation_deg / step).ceil() as i64;
            let angles = (-n..=n)
                .map(|k| (k as f64 * step).clamp(-params.max_rotation_deg, params.max_rotation_deg))
                .collect();
            let r = (params.max_shift_px as f64 / scale).ceil() as i64 + 1;
            let r = r.min(rw.max(rh) as i64 / 2);
            let shifts = (-r..=r)
                .flat_map(|y| (-r..=r).map(move |x| (x, y)))
                .collect();
            (angles, shifts)
        } else {
            let angles = (-angle_steps..=angle_steps)
                .map(|k| {
                    (t.theta_deg + k as f64 * step)
                        .clamp(-params.max_rotation_deg, params.max_rotation_deg)
                })
                .collect();
            let shifts = (-1..=1)
                .flat_map(|y| (-1..=1).map(move |x| (x, y)))
                .collect();
            (angles, shifts)
        };
        let min_overlap = (rm.width as u64 * rm.height as u64 / 20).max(16);
        // for each angle: the moving level rotated, then the best shift s' of it; the
        // motion's shift is d = A s' (see mtb::rotate_nearest)
        let centre_d = (t.dx / scale, t.dy / scale);
        let results: Vec<(f64, f64, f64, f64)> = angles
            .par_iter()
            .map(|&th| {
                let mm = mtb::Mtb::rotated_quantile(mov.w, mov.h, th, quantile, &mov.span);
                let (s, c) = th.to_radians().sin_cos();
                // s' = A^T d
                let bx = (c * centre_d.0 - s * centre_d.1).round() as i64;
                let by = (s * centre_d.0 + c * centre_d.1).round() as i64;
                let mut best = (f64::INFINITY, 0.0, 0.0);
                for &(ox, oy) in &shifts {
                    let (sx, sy) = (bx + ox, by + oy);
                    let (d, n) = mtb::xor_cost(&rm, &mm, sx, sy);
                    // too little overlap: not a candidate
                    let cost = if n < min_overlap {
                        f64::INFINITY
                    } else {
                        d as f64 / n as f64
                    };
                    if cost < best.0 {
                        best = (cost, sx as f64, sy as f64);
                    }
                }
                let (sx, sy) = (best.1, best.2);
                (best.0, c * sx + s * sy, -s * sx + c * sy, th)
            })
            .collect();
        let mut best = (f64::INFINITY, centre_d.0, centre_d.1, t.theta_deg);
        for r in results {
            if r.0 < best.0 {
                best = r;
            }
        }
        Transform {
            dx: best.1 * scale,
            dy: best.2 * scale,
            theta_deg: best.3,
        }
    }

    /// The Gauss-Newton refinement from the bitmap estimate `t`, coarse to fine; the result
    /// and the usable fraction at the finest level, `None` when that level's system failed.
    fn refine_from(&self, mov_pyr: &[Plane<f32>], t: Transform) -> Option<(Transform, f64)> {
        let (w, h) = self.size;
        let (refine_end, refine_start) = (self.refine_end, self.refine_start);
        let ref_pyr = &self.pyr;
        let mut t = t;
        // histograms over the overlap only (at the bitmap estimate): a large motion brings new
        // content into the frame, and matching the whole frames would bias the table
        let lut = {
            let s = (1u64 << refine_end) as f64;
            let tl = Transform {
                dx: t.dx / s,
                dy: t.dy / s,
                theta_deg: t.theta_deg,
            };
            let warped = rigid::warp_plane_nan(&mov_pyr[refine_end], &tl);
            let rp = &ref_pyr[refine_end];
            let ref_overlap = Plane::from_vec(
                rp.width(),
                rp.height(),
                rp.data()
                    .iter()
                    .zip(warped.data())
                    .map(|(&r, &m)| if m.is_finite() { r } else { f32::NAN })
                    .collect(),
            );
            refine::histogram_lut(&ref_overlap, &warped)
        };
        let mut last = None;
        for l in (refine_end..=refine_start).rev() {
            let scale = (1u64 << l) as f64;
            let sigma = refine_sigma(l, refine_end);
            let (r_smooth, rv_smooth) = &self.smoothed_levels()[l - refine_end];
            let level = refine::Level::from_smoothed_reference(
                r_smooth.clone(),
                rv_smooth.clone(),
                &refine::apply_lut(&mov_pyr[l], &lut),
                &usable(&mov_pyr[l]),
                scale,
                (w, h),
                sigma,
            );
            last = level.refine(t, 15, refine_stride(&ref_pyr[l]));
            if let Some(r) = last {
                t = r.0;
            }
        }
        last
    }
}

/// The refinement samples a quarter of the pixels on large levels (accuracy is limited by the
/// blur).
fn refine_stride(level: &Plane<f32>) -> usize {
    if level.len() > 250_000 {
        2
    } else {
        1
    }
}

/// Smoothing of refinement level `l` (level pixels).
fn refine_sigma(l: usize, refine_end: usize) -> f64 {
    if l == refine_end {
        (REFINE_SIGMA_FULL / (1u64 << l) as f64).max(0.5)
    } else {
        REFINE_SIGMA_COARSE
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::CodeData;
    use pyramid::half_level_of_rows;

    /// `compose` maps every point as the two motions applied in turn (through
    /// `rigid::matrix`), and the identity is neutral on either side.
    #[test]
    fn compose_is_the_motions_in_turn() {
        let (w, h) = (640usize, 480usize);
        let map = |t: &Transform, (x, y): (f64, f64)| {
            let m = rigid::matrix(t, w, h);
            (m[0] * x + m[1] * y + m[2], m[3] * x + m[4] * y + m[5])
        };
        let a = Transform {
            dx: 3.25,
            dy: -7.5,
            theta_deg: 1.3,
        };
        let b = Transform {
            dx: -12.0,
            dy: 4.75,
            theta_deg: -2.7,
        };
        let ab = compose(&a, &b);
        for p in [(0.0, 0.0), (639.0, 479.0), (100.5, 300.25), (-20.0, 500.0)] {
            let (x1, y1) = map(&ab, p);
            let (x2, y2) = map(&a, map(&b, p));
            assert!((x1 - x2).abs() < 1e-9 && (y1 - y2).abs() < 1e-9, "{p:?}");
        }
        let id = Transform::default();
        assert_eq!(compose(&a, &id), a);
        let e = compose(&id, &b);
        assert!((e.dx - b.dx).abs() < 1e-12 && (e.dy - b.dy).abs() < 1e-12);
        assert_eq!(e.theta_deg, b.theta_deg);
    }

    /// The 8-bit path of the half level (read from the bytes) gives the rows path's values
    /// and clip fractions bit for bit: grey and RGB, odd and even sizes, codes over the whole
    /// range (the counts at 0..=2 and 253..=255 included).
    #[test]
    fn half_level_of_u8_is_the_rows_path() {
        let mut s = 12345u32;
        for (w, h, nc) in [(7usize, 5usize, 1usize), (8, 6, 3), (33, 17, 3), (2, 3, 1)] {
            let v: Vec<u8> = (0..w * h * nc)
                .map(|_| {
                    s = s.wrapping_mul(1664525).wrapping_add(1013904223);
                    (s >> 24) as u8
                })
                .collect();
            let c = Codes::new(w, h, nc, CodeData::U8(v));
            let (a, fa) = half_level_of_codes(&c);
            let (b, fb) = half_level_of_rows(&c);
            assert_eq!((a.width(), a.height()), (b.width(), b.height()));
            let bits = |p: &Plane<f32>| p.data().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "{w}x{h}x{nc}");
            assert_eq!(fa, fb, "{w}x{h}x{nc}");
            if w * h >= 100 {
                assert!(fa.0 > 0.0 && fa.1 > 0.0, "the counts are exercised");
            }
        }
    }

    /// A dim, hard-edged pair (codes 0 or 255 but for thin edges: too few mid-tones for the
    /// Gauss-Newton refinement) is aligned by the bitmaps at full resolution: an odd shift,
    /// which the half-resolution bitmaps can only round to +-1 px, comes out exact.
    #[test]
    fn dim_pairs_fall_back_to_full_resolution_bitmaps() {
        let (w, h) = (1200usize, 900usize);
        // value noise: a pseudo-random value per 24-pixel cell, bilinear between cells (no
        // period for the search to alias on), then a steep curve
        let cell = |i: i64, j: i64| {
            let mut z = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
            z ^= z >> 29;
            z = z.wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z ^= z >> 32;
            (z % 1000) as f64 / 1000.0 - 0.5
        };
        let scene = |x: f64, y: f64| {
            let (u, v) = (x / 24.0, y / 24.0);
            let (i, j) = (u.floor() as i64, v.floor() as i64);
            let (fu, fv) = (u - i as f64, v - j as f64);
            let n = cell(i, j) * (1.0 - fu) * (1.0 - fv)
                + cell(i + 1, j) * fu * (1.0 - fv)
                + cell(i, j + 1) * (1.0 - fu) * fv
                + cell(i + 1, j + 1) * fu * fv;
            (255.0 * (0.5 + 20.0 * n)).clamp(0.0, 255.0) as f32
        };
        let (dx, dy) = (7.0, -5.0);
        let mk = |ox: f64, oy: f64| {
            Plane::from_vec(
                w,
                h,
                (0..w * h)
                    .map(|i| scene((i % w) as f64 + ox, (i / w) as f64 + oy))
                    .collect(),
            )
        };
        let (r, m) = (mk(0.0, 0.0), mk(-dx, -dy));
        let mid = r.data().iter().filter(|&&v| v > 3.0 && v < 252.0).count();
        assert!(
            mid * 10 < w * h,
            "the scene must be mostly clipped ({mid} mid-tones)"
        );
        let t = estimate(&r, &m, &AlignParams::default()).unwrap();
        assert!(
            (t.dx - dx).abs() <= 0.5 && (t.dy - dy).abs() <= 0.5 && t.theta_deg.abs() <= 0.05,
            "{t:?}"
        );
        // the same fallback from compact codes (8-bit and 16-bit grey): the full-resolution
        // level sampled from the codes, its histogram counted by code, the same estimate
        let prepared = Reference::new(&r, &AlignParams::default()).unwrap();
        let bits = |t: Transform| (t.dx.to_bits(), t.dy.to_bits(), t.theta_deg.to_bits());
        let c8 = Codes::new(
            w,
            h,
            1,
            CodeData::U8(m.data().iter().map(|&v| v as u8).collect()),
        );
        let c16 = Codes::new(
            w,
            h,
            1,
            CodeData::U16(m.data().iter().map(|&v| v as u16 * 257).collect()),
        );
        for c in [c8, c16] {
            assert_eq!(bits(prepared.estimate_codes(&c).unwrap()), bits(t));
        }
    }

    /// The estimate from compact codes is the estimate from their guide plane, bit for bit
    /// (8-bit RGB and 16-bit grey, odd sizes), the half level and clipping fractions too.
    #[test]
    fn estimate_codes_matches_estimate_of_the_guide() {
        let (w, h) = (203, 151);
        let scene = |x: f64, y: f64| {
            let v = 128.0 + 90.0 * ((x * 0.11).sin() * (y * 0.07).cos()) + 60.0 * (x / 203.0);
            v.clamp(0.0, 255.0)
        };
        let mk = |dx: f64, dy: f64, nc: usize, bits: u8| {
            let mut v = Vec::new();
            for y in 0..h {
                for x in 0..w {
                    let s = scene(x as f64 + dx, y as f64 + dy);
                    for _ in 0..nc {
                        v.push(s);
                    }
                }
            }
            let data = if bits == 8 {
                CodeData::U8(v.iter().map(|&s| s.round() as u8).collect())
            } else {
                CodeData::U16(v.iter().map(|&s| (s * 257.0).round() as u16).collect())
            };
            Codes::new(w, h, nc, data)
        };
        for (nc, bits) in [(3, 8), (1, 16)] {
            let r = mk(0.0, 0.0, nc, bits);
            let m = mk(3.3, -2.1, nc, bits);
            let (l1, clip) = half_level_of_codes(&m);
            let pyr = clean_pyramid(&m.guide(), 1, false);
            assert_eq!(l1, pyr[1]);
            assert_eq!(clip, clip_fractions(&m.guide()));
            let p = AlignParams::default();
            let prepared = Reference::new(&r.guide(), &p).unwrap();
            let a = prepared.estimate(&m.guide()).unwrap();
            let b = prepared.estimate_codes(&m).unwrap();
            assert_eq!(
                (a.dx.to_bits(), a.dy.to_bits(), a.theta_deg.to_bits()),
                (b.dx.to_bits(), b.dy.to_bits(), b.theta_deg.to_bits())
            );
        }
    }
}
