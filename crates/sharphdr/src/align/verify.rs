//! The alignment's check: every candidate motion of a frame (the identity, the bitmap
//! search's, the refinement's) is scored on one exposure-invariant cost, and a motion that is
//! not measurably better than no motion is not applied.
//!
//! The cost is the correlation of gradients of log codes (smoothed) between the reference and
//! the warped frame, over the pixels well exposed in both and away from constant fills (the
//! bands an earlier registration leaves at the borders), on one pyramid level of at most
//! [`super::REFINE_MAX_PIXELS`] pixels. The gradients of `log(code)` do not change with the
//! exposure where the response is close to a power law, and the correlation does not depend
//! on the frames' contrast. Every candidate is scored on the same pixels (those valid under all
//! of them), the frame's gradients sampled at the nearest pixel (no interpolation, which would
//! smooth the frame's noise and favour any sub-pixel motion). The frame moves when some
//! candidate's gain over the identity is at least `MIN_Z` standard errors (a jackknife over
//! `TILE`-pixel tiles); it then takes the first candidate, in the estimator's order of
//! preference, that scores above the identity. Where under `MIN_TILES` tiles
//! measure the gain, the estimator's candidate stands, reported as unverified.

use super::{refine, rigid, Transform};
use crate::image::Plane;
use rayon::prelude::*;

/// Codes (of the scored level: box averages) below this are noise, not structure.
const WELL_LOW: f32 = 8.0;
/// Codes above this are on the shoulder or clipped.
const WELL_HIGH: f32 = 247.0;
/// Smoothing of the log codes before their gradients, full-resolution pixels (at least one
/// level pixel): frames of different blur agree at a scale of a few pixels (the refinement's
/// `REFINE_SIGMA_FULL`).
const SIGMA_FULL: f64 = 3.0;
/// Side of the tiles the gain's standard error is measured over, level pixels (about five
/// smoothing lengths at full resolution: neighbouring tiles nearly independent).
const TILE: usize = 16;
/// A tile enters the statistic (and the count of agreeing tiles) with at least this many
/// common pixels.
const MIN_TILE_PIXELS: usize = 8;
/// The fewest tiles that make a statistic.
pub const MIN_TILES: usize = 4;
/// A candidate replaces the identity when its gain is this many standard errors above zero
/// (about one chance in forty under no gain, for a candidate that moves some pixel to
/// another one: a sub-pixel candidate samples the identity's pixels and gains nothing).
pub const MIN_Z: f64 = 2.0;
/// A fill holds a constant window of this many pixels each way.
const FILL_RUN: usize = 5;
/// A frame is aligned with confidence when its applied motion scores at least this many
/// robust standard deviations above unrelated motions ([`Check::null_z`]) (or [`SURE_SCORE`]):
/// between what frames of another scene reach at the search's best false match and what true
/// motions reach (the figures: `docs/tuning.md`).
pub const MIN_NULL_Z: f64 = 4.0;
/// A motion scoring at least this is aligned whatever its unrelated motions score (a periodic
/// scene scores high at many shifts); an unrelated frame scores near zero.
pub const SURE_SCORE: f64 = 0.5;
/// The unrelated motions: the applied one shifted by this many smoothing lengths, and twice
/// as far, in eight directions (far beyond the correlation length of smoothed gradients), but
/// at most an eighth of the level's shorter side, and twice that (the shifted frames still
/// overlap the reference).
const NULL_RADIUS_SIGMAS: f64 = 16.0;
/// The unrelated motions are scored on every `NULL_STRIDE`-th pixel of every `NULL_STRIDE`-th
/// row (the statistic is a sum; a quarter of the pixels keeps its cost near one candidate's).
const NULL_STRIDE: usize = 2;
/// The least robust deviation of the unrelated motions' scores: a floor for a frame whose
/// unrelated scores happen to coincide.
const NULL_MIN_SD: f64 = 0.01;

/// Which estimate a frame's motion is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Candidate {
    /// No motion.
    Identity,
    /// The bitmap search's (integer shifts and angle steps, coarse to fine).
    Bitmap,
    /// The Gauss-Newton refinement's (sub-pixel).
    Refined,
}

impl Candidate {
    /// The name the report uses.
    pub fn name(self) -> &'static str {
        match self {
            Candidate::Identity => "identity",
            Candidate::Bitmap => "bitmap",
            Candidate::Refined => "refined",
        }
    }
}

/// How a frame's motion was chosen among its candidates.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Check {
    /// The candidate applied.
    pub candidate: Candidate,
    /// Its gradient correlation with the reference, in `[-1, 1]` (1: the same structure).
    pub score: f64,
    /// The identity's gradient correlation on the same pixels.
    pub identity_score: f64,
    /// The applied candidate's gain in score over the identity (where the identity stands:
    /// the estimator's first candidate's), in standard errors of a jackknife over tiles; 0
    /// where too few tiles measure it. The frame moves when some candidate reaches [`MIN_Z`].
    pub z: f64,
    /// The fraction of the measured tiles that agree with the decision (the winner scores at
    /// least as high there as the identity, or, where the identity won, at least as high as
    /// the best other candidate), in `[0, 1]`.
    pub confidence: f64,
    /// The fraction of the scored level's pixels that every candidate could be scored on.
    pub usable: f64,
    /// The tiles that measured the gain; under [`MIN_TILES`] the check could not tell (a
    /// pair with almost no pixels well exposed in both) and the estimator's own candidate
    /// stands, unverified.
    pub tiles: usize,
    /// The applied motion's score above those of unrelated motions (it shifted 16 and 32
    /// smoothing lengths in eight directions), in robust standard deviations of theirs
    /// (median and 1.4826 x the median absolute deviation; the deviation at least 0.01): how
    /// surely the frame shows the reference's scene where its motion puts it. Under
    /// [`MIN_NULL_Z`] it does not ([`Check::aligned`]).
    pub null_z: f64,
}

impl Check {
    /// Whether the frame may be merged under its motion: the applied motion stands out from
    /// unrelated motions by [`MIN_NULL_Z`] or scores at least [`SURE_SCORE`]; or the check
    /// could not tell (under [`MIN_TILES`] tiles: a dark or mostly clipped pair, whose
    /// estimate stands unverified, as it carries the highlights or shadows). A frame that is
    /// not (another scene, a motion beyond the search, too little overlap) is left out of the
    /// merge.
    pub fn aligned(&self) -> bool {
        self.tiles < MIN_TILES || self.null_z >= MIN_NULL_Z || self.score >= SURE_SCORE
    }
}

/// A motion and how it was chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// The motion applied.
    pub transform: Transform,
    /// The check that chose it.
    pub check: Check,
}

/// 1 on a fill and within `margin` pixels of it: a region of one constant value that touches
/// the border (what an earlier registration leaves; clipped regions inside the frame are not
/// fills, and their edges are the scene's), grown from the border's pixels that start a
/// constant `FILL_RUN` x `FILL_RUN` window.
fn fills(p: &Plane<f32>, margin: usize) -> Plane<u8> {
    let (w, h) = (p.width(), p.height());
    let mut fill = Plane::<u8>::new(w, h);
    if w < FILL_RUN || h < FILL_RUN {
        return fill;
    }
    let constant_window = |x: usize, y: usize| {
        let (x0, y0) = (x.min(w - FILL_RUN), y.min(h - FILL_RUN));
        let v = p.get(x, y);
        (y0..y0 + FILL_RUN).all(|yy| p.row(yy)[x0..x0 + FILL_RUN].iter().all(|&u| u == v))
    };
    let mut stack: Vec<(usize, usize)> = Vec::new();
    let border = (0..w)
        .flat_map(|x| [(x, 0), (x, h - 1)])
        .chain((0..h).flat_map(|y| [(0, y), (w - 1, y)]));
    for (x, y) in border {
        if fill.get(x, y) == 0 && constant_window(x, y) {
            fill.set(x, y, 1);
            stack.push((x, y));
        }
    }
    while let Some((x, y)) = stack.pop() {
        let v = p.get(x, y);
        let mut visit = |xx: usize, yy: usize| {
            if fill.get(xx, yy) == 0 && p.get(xx, yy) == v {
                fill.set(xx, yy, 1);
                stack.push((xx, yy));
            }
        };
        if x > 0 {
            visit(x - 1, y);
        }
        if x + 1 < w {
            visit(x + 1, y);
        }
        if y > 0 {
            visit(x, y - 1);
        }
        if y + 1 < h {
            visit(x, y + 1);
        }
    }
    // the margin: the window maximum the deblurring's clamp uses
    let f = Plane::from_vec(w, h, fill.data().iter().map(|&v| v as f32).collect());
    let (_, hi) = crate::deblur::grid::window_extremes(&f, margin);
    Plane::from_vec(w, h, hi.iter().map(|&v| (v > 0.0) as u8).collect())
}

/// The smoothed log codes of a level and its usable pixels (1.0 well exposed and not a fill,
/// else 0.0).
fn prepare(level: &Plane<f32>, sigma: f64) -> (Plane<f32>, Plane<f32>) {
    let logs = level.map(|v| (v.max(0.0) + 1.0).ln());
    // (the smoothing carries a fill's edge about two lengths)
    let fill = fills(level, (2.0 * sigma).ceil() as usize + 1);
    let usable = Plane::from_vec(
        level.width(),
        level.height(),
        level
            .data()
            .iter()
            .zip(fill.data())
            .map(|(&v, &f)| (v > WELL_LOW && v < WELL_HIGH && f == 0) as u8 as f32)
            .collect(),
    );
    (refine::gaussian(&logs, sigma), usable)
}

/// [`SIGMA_FULL`] at pyramid level `l`, level pixels.
fn sigma_of(l: usize) -> f64 {
    (SIGMA_FULL / (1u64 << l) as f64).max(1.0)
}

/// Central-difference gradient of `g` at interior pixel `(x, y)` where `ok(x, y)` holds at the
/// pixel and its four neighbours, else `None`.
#[inline]
fn grad(
    g: &Plane<f32>,
    ok: &impl Fn(usize, usize) -> bool,
    x: usize,
    y: usize,
) -> Option<(f32, f32)> {
    let (w, h) = (g.width(), g.height());
    if x == 0 || y == 0 || x + 1 >= w || y + 1 >= h {
        return None;
    }
    if !(ok(x, y) && ok(x - 1, y) && ok(x + 1, y) && ok(x, y - 1) && ok(x, y + 1)) {
        return None;
    }
    Some((
        0.5 * (g.get(x + 1, y) - g.get(x - 1, y)),
        0.5 * (g.get(x, y + 1) - g.get(x, y - 1)),
    ))
}

/// The gradients of one plane over a mask: `(gx, gy)` per pixel, NaN where not measured.
fn gradients(g: &Plane<f32>, usable: &Plane<f32>) -> (Plane<f32>, Plane<f32>) {
    let (w, h) = (g.width(), g.height());
    let ok = |x: usize, y: usize| usable.get(x, y) >= 0.999 && g.get(x, y).is_finite();
    let mut gx = Plane::<f32>::filled(w, h, f32::NAN);
    let mut gy = Plane::<f32>::filled(w, h, f32::NAN);
    gx.data_mut()
        .par_chunks_mut(w.max(1))
        .zip(gy.data_mut().par_chunks_mut(w.max(1)))
        .enumerate()
        .for_each(|(y, (rx, ry))| {
            for x in 0..w {
                if let Some((a, b)) = grad(g, &ok, x, y) {
                    rx[x] = a;
                    ry[x] = b;
                }
            }
        });
    (gx, gy)
}

/// The moving frame's gradient `(mgx, mgy)` at the nearest pixel to where map `m` takes
/// reference pixel `(x, y)`, turned into the reference's axes; `None` outside the frame or
/// where it is not measured.
#[inline]
fn sample(
    mgx: &Plane<f32>,
    mgy: &Plane<f32>,
    m: &[f64; 6],
    x: usize,
    y: usize,
) -> Option<(f64, f64)> {
    let (xf, yf) = (x as f64, y as f64);
    let sx = (m[0] * xf + m[1] * yf + m[2]).round();
    let sy = (m[3] * xf + m[4] * yf + m[5]).round();
    if !(sx >= 0.0 && sy >= 0.0 && sx < mgx.width() as f64 && sy < mgx.height() as f64) {
        return None;
    }
    let j = sy as usize * mgx.width() + sx as usize;
    let (gx, gy) = (mgx.data()[j] as f64, mgy.data()[j] as f64);
    if !gx.is_finite() {
        return None;
    }
    // the reference-axes gradient is A^T g, A = [[m0, m1], [m3, m4]]
    Some((m[0] * gx + m[3] * gy, m[1] * gx + m[4] * gy))
}

/// The reference side of the check, prepared once: the scored level's index and the
/// reference's gradients there.
pub(crate) struct Scorer {
    level: usize,
    gx: Plane<f32>,
    gy: Plane<f32>,
}

/// Per tile: `(sum g_r . g_m, sum |g_r|^2, sum |g_m|^2, pixels)`.
type Sums = [f64; 4];

fn corr(s: &Sums) -> f64 {
    if s[1] > 0.0 && s[2] > 0.0 {
        s[0] / (s[1] * s[2]).sqrt()
    } else {
        0.0
    }
}

impl Scorer {
    /// Prepares the reference's pyramid level `level` (cleaned codes) for scoring.
    pub(crate) fn new(reference_level: &Plane<f32>, level: usize) -> Scorer {
        let (g, usable) = prepare(reference_level, sigma_of(level));
        let (gx, gy) = gradients(&g, &usable);
        Scorer { level, gx, gy }
    }

    /// The pyramid level scored (a moving frame's level of the same index is passed to
    /// [`Scorer::choose`]).
    pub(crate) fn level(&self) -> usize {
        self.level
    }

    /// The candidate to apply among `candidates` (full-resolution motions, most preferred
    /// first; the identity is always scored, listed or not): where some candidate is
    /// measurably better than the identity, the first that scores above it; else the
    /// identity. From the moving frame's pyramid level [`Scorer::level`].
    pub(crate) fn choose(
        &self,
        moving_level: &Plane<f32>,
        candidates: &[(Candidate, Transform)],
    ) -> Estimate {
        let (w, h) = (self.gx.width(), self.gx.height());
        let scale = (1u64 << self.level) as f64;
        let mut cands: Vec<(Candidate, Transform)> =
            vec![(Candidate::Identity, Transform::default())];
        for &(c, t) in candidates {
            if c != Candidate::Identity && !cands.iter().any(|e| e.1 == t) {
                cands.push((c, t));
            }
        }
        let (g, usable) = prepare(moving_level, sigma_of(self.level));
        // the moving frame's gradients in its own geometry, sampled at each candidate's
        // nearest pixel (no interpolation: a bilinear warp would smooth the frame, and its
        // noise, by an amount that depends on the candidate's fractional shift, favouring any
        // sub-pixel motion over the identity), turned into the reference's axes
        let (mgx, mgy) = gradients(&g, &usable);
        let maps: Vec<[f64; 6]> = cands
            .iter()
            .map(|(_, t)| {
                let tl = Transform {
                    dx: t.dx / scale,
                    dy: t.dy / scale,
                    theta_deg: t.theta_deg,
                };
                rigid::matrix(&tl, w, h)
            })
            .collect();
        // per candidate, per tile sums over the pixels every candidate and the reference
        // measure (tile rows in parallel, each summed in order)
        let (tw, th) = (w.div_ceil(TILE), h.div_ceil(TILE));
        let nt = tw * th;
        let bands: Vec<Vec<Sums>> = (0..th)
            .into_par_iter()
            .map(|ty| {
                let mut s = vec![[0f64; 4]; cands.len() * tw];
                let mut vals = vec![(0f64, 0f64); cands.len()];
                let (y0, y1) = (ty * TILE, ((ty + 1) * TILE).min(h));
                for y in y0..y1 {
                    'pixel: for x in 0..w {
                        let i = y * w + x;
                        let (rx, ry) = (self.gx.data()[i] as f64, self.gy.data()[i] as f64);
                        if !rx.is_finite() {
                            continue;
                        }
                        for (v, m) in vals.iter_mut().zip(&maps) {
                            match sample(&mgx, &mgy, m, x, y) {
                                Some(g) => *v = g,
                                None => continue 'pixel,
                            }
                        }
                        let tx = x / TILE;
                        for (k, &(mx, my)) in vals.iter().enumerate() {
                            let e = &mut s[k * tw + tx];
                            e[0] += rx * mx + ry * my;
                            e[1] += rx * rx + ry * ry;
                            e[2] += mx * mx + my * my;
                            e[3] += 1.0;
                        }
                    }
                }
                s
            })
            .collect();
        // tiles[k][tile]
        let tiles: Vec<Vec<Sums>> = (0..cands.len())
            .map(|k| {
                let mut v = Vec::with_capacity(nt);
                for band in &bands {
                    v.extend_from_slice(&band[k * tw..(k + 1) * tw]);
                }
                v
            })
            .collect();
        let total = |k: usize| {
            tiles[k].iter().fold([0f64; 4], |a, s| {
                [a[0] + s[0], a[1] + s[1], a[2] + s[2], a[3] + s[3]]
            })
        };
        let scores: Vec<f64> = (0..cands.len()).map(|k| corr(&total(k))).collect();
        let usable_frac = total(0)[3] / (w * h).max(1) as f64;
        // a candidate's gain over the identity in standard errors, and the measured tiles
        // that favour it and the identity
        let test = |b: usize| -> (f64, usize, usize, usize) {
            // the measured tiles, and the gain's jackknife over them (each tile left out in
            // turn: the statistic weighs the tiles by what they hold)
            let kept: Vec<usize> = (0..nt)
                .filter(|&t| tiles[0][t][3] >= MIN_TILE_PIXELS as f64)
                .collect();
            let d: Vec<f64> = kept
                .iter()
                .map(|&t| corr(&tiles[b][t]) - corr(&tiles[0][t]))
                .collect();
            let k = kept.len();
            let (tb, t0) = (total(b), total(0));
            let less = |s: &Sums, e: &Sums| [s[0] - e[0], s[1] - e[1], s[2] - e[2], s[3] - e[3]];
            let gain = corr(&tb) - corr(&t0);
            let z = if k < MIN_TILES {
                0.0
            } else {
                let loo: Vec<f64> = kept
                    .iter()
                    .map(|&t| corr(&less(&tb, &tiles[b][t])) - corr(&less(&t0, &tiles[0][t])))
                    .collect();
                let mean = loo.iter().sum::<f64>() / k as f64;
                let var =
                    loo.iter().map(|v| (v - mean).powi(2)).sum::<f64>() * (k - 1) as f64 / k as f64;
                let se = var.sqrt();
                if se > 0.0 {
                    gain / se
                } else if gain > 0.0 {
                    f64::INFINITY
                } else {
                    0.0
                }
            };
            let up = d.iter().filter(|&&v| v >= 0.0).count();
            let down = d.iter().filter(|&&v| v <= 0.0).count();
            (z, up, down, k)
        };
        // the candidates' tests against the identity (the scores of different candidates are
        // not compared with each other: nearest-pixel sampling favours whole-pixel shifts)
        let tests: Vec<(f64, usize, usize, usize)> = (1..cands.len()).map(test).collect();
        // (too few measured tiles to tell: the estimator's first candidate stands, unverified)
        let unmeasured = tests.first().is_some_and(|t| t.3 < MIN_TILES);
        let apply = if unmeasured {
            Some(1)
        } else {
            // whether to move: some candidate measurably better than the identity; which
            // motion: the first that scores above the identity at all
            let moves = (1..cands.len()).any(|b| scores[b] > scores[0] && tests[b - 1].0 >= MIN_Z);
            (1..cands.len()).find(|&b| moves && scores[b] > scores[0])
        };
        let (k, z, agree, measured) = match apply {
            Some(b) => (b, tests[b - 1].0, tests[b - 1].1, tests[b - 1].3),
            None => match tests.first() {
                Some(t) => (0, t.0, t.2, t.3),
                None => (0, 0.0, 0, 0),
            },
        };
        let null_z = self.null_z(&mgx, &mgy, &cands[k].1, scores[k]);
        Estimate {
            transform: cands[k].1,
            check: Check {
                candidate: cands[k].0,
                score: scores[k],
                identity_score: scores[0],
                z: if z.is_finite() { z } else { 1e9 },
                confidence: if measured > 0 {
                    agree as f64 / measured as f64
                } else {
                    0.0
                },
                usable: usable_frac,
                tiles: measured,
                null_z,
            },
        }
    }

    /// [`Check::null_z`] of motion `t` (full resolution) scoring `score`, the moving frame's
    /// gradients `(mgx, mgy)` at the scored level.
    fn null_z(&self, mgx: &Plane<f32>, mgy: &Plane<f32>, t: &Transform, score: f64) -> f64 {
        let (w, h) = (self.gx.width(), self.gx.height());
        let scale = (1u64 << self.level) as f64;
        let r = (NULL_RADIUS_SIGMAS * sigma_of(self.level)).min(w.min(h) as f64 / 8.0);
        let maps: Vec<[f64; 6]> = [r, 2.0 * r]
            .iter()
            .flat_map(|&d| {
                (0..8).map(move |k| {
                    let a = k as f64 * std::f64::consts::FRAC_PI_4;
                    (d * a.cos(), d * a.sin())
                })
            })
            .map(|(ox, oy)| {
                let tl = Transform {
                    dx: t.dx / scale + ox,
                    dy: t.dy / scale + oy,
                    theta_deg: t.theta_deg,
                };
                rigid::matrix(&tl, w, h)
            })
            .collect();
        let sums: Vec<Sums> = maps
            .par_iter()
            .map(|m| {
                let mut e = [0f64; 4];
                for y in (0..h).step_by(NULL_STRIDE) {
                    for x in (0..w).step_by(NULL_STRIDE) {
                        let i = y * w + x;
                        let (rx, ry) = (self.gx.data()[i] as f64, self.gy.data()[i] as f64);
                        if !rx.is_finite() {
                            continue;
                        }
                        let Some((mx, my)) = sample(mgx, mgy, m, x, y) else {
                            continue;
                        };
                        e[0] += rx * mx + ry * my;
                        e[1] += rx * rx + ry * ry;
                        e[2] += mx * mx + my * my;
                        e[3] += 1.0;
                    }
                }
                e
            })
            .collect();
        let mut v: Vec<f64> = sums.iter().map(corr).collect();
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            let n = v.len();
            0.5 * (v[(n - 1) / 2] + v[n / 2])
        };
        let mid = median(&mut v);
        let mut dev: Vec<f64> = v.iter().map(|x| (x - mid).abs()).collect();
        let sd = (1.4826 * median(&mut dev)).max(NULL_MIN_SD);
        (score - mid) / sd
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A textured plane of codes, `gain` times brighter, shifted by `(sx, sy)` pixels (the
    /// scene point at p of the reference appears at p + s in the frame).
    fn scene(w: usize, h: usize, gain: f32, sx: f64, sy: f64) -> Plane<f32> {
        Plane::from_fn(w, h, |x, y| {
            let (u, v) = (x as f64 - sx, y as f64 - sy);
            let t = 0.5
                + 0.25 * (u / 7.0).sin() * (v / 11.0).cos()
                + 0.2 * ((u + 2.0 * v) / 23.0).sin();
            (gain * (40.0 + 120.0 * t as f32)).min(255.0)
        })
    }

    fn shift(dx: f64, dy: f64) -> Transform {
        Transform {
            dx,
            dy,
            theta_deg: 0.0,
        }
    }

    /// The true motion wins against the identity across an exposure difference; a wrong one
    /// is refused; a frame that did not move keeps the identity whatever the candidates.
    #[test]
    fn the_identity_stands_unless_a_candidate_is_better() {
        let (w, h) = (240, 180);
        let scorer = Scorer::new(&scene(w, h, 1.0, 0.0, 0.0), 0);
        let moved = scene(w, h, 1.4, 5.0, -3.0);
        let e = scorer.choose(&moved, &[(Candidate::Refined, shift(5.0, -3.0))]);
        assert_eq!(e.check.candidate, Candidate::Refined, "{e:?}");
        assert!(e.check.score > e.check.identity_score + 0.1, "{e:?}");
        assert!(e.check.z >= MIN_Z && e.check.tiles >= MIN_TILES, "{e:?}");
        // a wrong motion, preferred by the estimator, is not applied; the right one behind it is
        let e = scorer.choose(
            &moved,
            &[
                (Candidate::Refined, shift(-20.0, 9.0)),
                (Candidate::Bitmap, shift(5.0, -3.0)),
            ],
        );
        assert_eq!(e.transform, shift(5.0, -3.0), "{e:?}");
        // a frame that did not move: large and sub-pixel candidates both lose to the identity
        let still = scene(w, h, 0.7, 0.0, 0.0);
        for t in [shift(12.0, 4.0), shift(0.3, -0.2)] {
            let e = scorer.choose(&still, &[(Candidate::Refined, t)]);
            assert_eq!(e.check.candidate, Candidate::Identity, "{t:?}: {e:?}");
            assert_eq!(e.transform, Transform::default());
        }
    }

    /// A constant band touching the border is a fill (left out, with its margin); a constant
    /// region inside the frame is not.
    #[test]
    fn fills_touch_the_border() {
        let (w, h) = (40, 30);
        let p = Plane::from_fn(w, h, |x, y| {
            if y < 6 {
                0.0 // a band at the top
            } else if (15..25).contains(&x) && (12..20).contains(&y) {
                255.0 // a clipped patch inside
            } else {
                ((x * 7 + y * 13) % 50) as f32 + 60.0
            }
        });
        let f = fills(&p, 2);
        assert_eq!(f.get(10, 0), 1);
        assert_eq!(f.get(10, 7), 1, "the band's margin");
        assert_eq!(f.get(10, 9), 0);
        assert_eq!(f.get(20, 15), 0, "a clipped patch inside is not a fill");
    }
}
