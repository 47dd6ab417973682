//! `reconstruct()`: every stage in order, every result used.

use crate::align::{self, rigid, AlignParams, Transform};
use crate::bracket::Bracket;
use crate::deblur::{self, DeblurInput, DeblurParams, IterationRecord, Kernel};
use crate::error::{Error, Result};
use crate::image::{CodeData, Codes, Image, Plane};
use crate::merge;
use crate::progress::{Cancel, Event, Stage};
use crate::response::{self, ResponseCurve, ResponseParams};
use std::time::Instant;

mod overlap;
pub use overlap::{load_and_align, AlignRequest, Loaded};

/// Parameters of [`reconstruct`]. The default is [`crate::Preset::Balanced`], what the
/// command line does by default (deblurring on).
#[derive(Clone, Debug)]
pub struct Params {
    /// Index (into the sorted bracket, short to long) of the reference frame; default the
    /// middle exposure.
    pub reference: Option<usize>,
    /// Skip alignment (tripod brackets).
    pub no_align: bool,
    /// Use these motions (one per frame, sorted order, see [`Transform`]) instead of
    /// estimating them (a known alignment: a previous run's report, or a simulation's truth).
    pub alignment_in: Option<Vec<Transform>>,
    /// With `alignment_in`: the checks that chose those motions, when they are this
    /// library's own estimates made elsewhere ([`load_and_align`]), reported as
    /// [`Reconstruction::alignment_checks`].
    pub alignment_checks: Option<Vec<Option<align::Check>>>,
    pub align: AlignParams,
    pub response: ResponseParams,
    /// Use this response instead of recovering one.
    pub response_in: Option<ResponseCurve>,
    /// Run the joint deblurring after the merge (`None`: the classic result; the default:
    /// [`DeblurParams::default`]).
    pub deblur: Option<DeblurParams>,
    /// Given kernels, one per frame in sorted order (short to long), for a non-blind
    /// deconvolution: with `deblur` set, its kernel estimation is skipped and its final
    /// full-resolution solve ([`deblur::deconvolve`]) runs with these; the response is not
    /// re-fitted and no guard applies (the kernels are the caller's). Ignored without
    /// `deblur`.
    pub kernels_in: Option<Vec<Kernel>>,
    /// Memory budget in bytes (`None`, the default: unlimited). A bracket whose estimated
    /// peak ([`memory_need`]) exceeds it is refused before any stage runs; within it,
    /// alignment runs as many frames at once as fit. The command line's `--max-memory`.
    pub max_memory: Option<u64>,
}

/// What [`reconstruct`] produces.
#[derive(Clone, Debug)]
pub struct Reconstruction {
    /// Linear radiance in the reference frame's geometry (the sharp one when deblurring ran).
    pub radiance: Image,
    /// The classic (merged, not deblurred) radiance, when deblurring ran.
    pub classic: Option<Image>,
    /// Per frame (sorted order), its blur kernel (empty when deblurring did not run).
    pub kernels: Vec<Kernel>,
    /// The deblur loop's record per iteration (empty when it did not run).
    pub iterations: Vec<IterationRecord>,
    /// When deblurring ran: how far its result's low frequencies moved from the merge's
    /// (stops, [`deblur::low_frequency_change`]) and whether it was rejected for it (then
    /// `radiance` is the merge).
    pub deblur_check: Option<(f64, bool)>,
    /// When deblurring ran: how far its response step moved the curve (RMS over codes and
    /// channels, stops; 0 when it was not re-fitted or the result was rejected).
    pub response_change: Option<f64>,
    /// When deblurring ran: [`deblur::DeblurOutput::crop_low_frequency_change`].
    pub crop_low_frequency_change: Option<f64>,
    pub response: ResponseCurve,
    /// Per frame (sorted order), its motion against the reference.
    pub alignment: Vec<Transform>,
    /// Per frame (sorted order), how its motion was chosen among the candidates
    /// ([`align::verify`]; a chained frame's: its link to the next longer frame); `None` for
    /// the reference, given motions and a bracket not aligned.
    pub alignment_checks: Vec<Option<align::Check>>,
    /// The frames (sorted order) left out of the response, the merge and the deblurring: no
    /// candidate motion aligns them with confidence ([`align::Check::aligned`]), or their
    /// motion is chained through such a frame. Each is named in `warnings`.
    pub excluded: Vec<usize>,
    /// Per pixel, the frame the merge trusted most (sorted order, every frame counted).
    pub trusted: Plane<u8>,
    /// Index of the reference frame (sorted order).
    pub reference: usize,
    /// (stage, milliseconds).
    pub timings: Vec<(&'static str, f64)>,
    pub warnings: Vec<String>,
}

/// Runs align -> response -> merge on a loaded bracket (consumed: its frames' memory is
/// reused or freed as the stages go).
///
/// Memory: when deblurring, every frame is warped once into `f32` (the deblurring needs
/// them whole). Otherwise the frames stay compact ([`Codes`], unwarped): the merge warps them
/// strip by strip ([`merge::merge_warped`]), and the response is recovered from the pixels
/// its sampler looks at, resampled on demand ([`response::recover_warped`]); frames above
/// [`RESPONSE_MAX_PIXELS`] recover it from a warped subsample ([`rigid::warp_sampled`]).
/// Both paths give the same result, bit for bit. With [`Params::max_memory`] the bracket is
/// refused up front when [`memory_need`] exceeds it.
pub fn reconstruct(
    bracket: Bracket,
    params: &Params,
    progress: &mut dyn FnMut(Event),
) -> Result<Reconstruction> {
    reconstruct_with(bracket, params, progress, &Cancel::default())
}

/// [`reconstruct`] that stops with [`Error::Cancelled`] once `cancel` is cancelled: checked
/// at every stage boundary, per frame during alignment, and at each deblur iteration and
/// before its final full-size solve (a cancel lands within one iteration).
pub fn reconstruct_with(
    mut bracket: Bracket,
    params: &Params,
    progress: &mut dyn FnMut(Event),
    cancel: &Cancel,
) -> Result<Reconstruction> {
    cancel.check()?;
    let n = bracket.len();
    let reference = params
        .reference
        .unwrap_or_else(|| bracket.default_reference());
    if reference >= n {
        return Err(Error::InvalidParameter(format!(
            "reference {reference} is out of range (expected 0..{})",
            n - 1
        )));
    }
    if let Some(c) = &params.response_in {
        if c.n_channels() != bracket.n_channels() {
            return Err(Error::InvalidParameter(format!(
                "the given response has {} channel(s), the frames have {}",
                c.n_channels(),
                bracket.n_channels()
            )));
        }
    }
    let mut timings = Vec::new();
    let mut warnings = Vec::new();
    let (w, h, nc) = (bracket.width(), bracket.height(), bracket.n_channels());
    let bits = bracket.frames()[0].codes.bits();
    let shape = Shape {
        width: w,
        height: h,
        channels: nc,
        bits,
        frames: n,
    };
    // deblurring (the command line's default) over the memory budget where the classic merge
    // fits: merge without it, with a warning, rather than refuse the bracket
    let mut deblur_params = params.deblur.as_ref();
    if let (Some(_), Some(budget)) = (deblur_params, params.max_memory) {
        let need = memory_need(&shape, true, 1);
        if need > budget {
            // even the classic merge does not fit: refused below, with its own need
            if memory_need(&shape, false, 1) <= budget {
                warnings.push(format!(
                    "deblurring skipped: it needs about {} MiB, above the memory budget of {}; \
                     merged without it",
                    need.div_ceil(1 << 20),
                    format_bytes(budget)
                ));
                deblur_params = None;
            }
        }
    }
    let deblurring = deblur_params.is_some();
    // the memory budget: refuse before any stage, and pick how many frames align at once
    let align_at_once = match params.max_memory {
        None => n,
        Some(budget) => {
            check_budget(
                &shape,
                deblurring && memory_need(&shape, false, 1) <= budget,
                budget,
            )?;
            (1..=n)
                .take_while(|&k| memory_need(&shape, deblurring, k) <= budget)
                .last()
                .unwrap_or(1)
        }
    };

    // ---- align ----
    let t0 = Instant::now();
    progress(Event::Start {
        stage: Stage::Align,
        total: n,
    });
    let mut alignment = vec![Transform::default(); n];
    let mut alignment_checks: Vec<Option<align::Check>> = vec![None; n];
    if let Some(given) = &params.alignment_in {
        if given.len() != n {
            return Err(Error::InvalidParameter(format!(
                "{} given motions for {n} frames (expected one per frame)",
                given.len()
            )));
        }
        if let Some(t) = given
            .iter()
            .find(|t| !(t.dx.is_finite() && t.dy.is_finite() && t.theta_deg.is_finite()))
        {
            return Err(Error::InvalidParameter(format!(
                "given motion {t:?} is not finite"
            )));
        }
        alignment.clone_from(given);
        if let Some(c) = &params.alignment_checks {
            if c.len() == n {
                alignment_checks.clone_from(c);
            }
        }
    } else if !params.no_align {
        // the reference's pyramid and smoothed refinement levels are made once for all frames
        // (the same estimates as align::estimate per frame, bit for bit)
        let prepared =
            align::Reference::from_plane(bracket.frames()[reference].codes.guide(), &params.align)?;
        // each frame against the reference, or (`chain_short`) a frame two or more steps
        // shorter against its next longer frame, chained below; the frames are sorted by
        // exposure, so that is frame i + 1
        let chained = |i: usize| params.align.chain_short && i + 1 < reference;
        // frames in groups of `align_at_once` (each estimate holds a few full-size planes,
        // a chained one also its own prepared reference, counted in memory_need); every
        // estimate is independent of the others, so the grouping does not change them
        let order: Vec<usize> = (0..n).filter(|&i| i != reference).collect();
        for group in order.chunks(align_at_once.max(1)) {
            use rayon::prelude::*;
            let estimates: Vec<Result<align::Estimate>> = group
                .par_iter()
                .map(|&i| {
                    let frames = bracket.frames();
                    if cancel.is_cancelled() {
                        Err(Error::Cancelled)
                    } else if chained(i) {
                        align::Reference::from_plane(frames[i + 1].codes.guide(), &params.align)?
                            .estimate_codes_checked(&frames[i].codes)
                    } else {
                        prepared.estimate_codes_checked(&frames[i].codes)
                    }
                })
                .collect();
            for (&i, e) in group.iter().zip(estimates) {
                let e = e?;
                alignment[i] = e.transform;
                alignment_checks[i] = Some(e.check);
            }
        }
        drop(prepared);
        // the chained motions, from the reference's shorter neighbour outwards
        for i in (0..n).rev().filter(|&i| chained(i)) {
            alignment[i] = align::compose(&alignment[i], &alignment[i + 1]);
        }
        for i in 0..n {
            progress(Event::Advance {
                stage: Stage::Align,
                done: i + 1,
            });
        }
    }
    cancel.check()?;
    // frames no candidate aligns with confidence are left out of every later stage (their
    // motion and check still reported); the stages below see the kept frames only, in order
    let excluded = unaligned(&bracket, &alignment_checks, reference, &params.align)?;
    for &i in &excluded {
        warnings.push(format!(
            "{}: left out of the merge: {}",
            bracket.frames()[i].path.display(),
            why_unaligned(&alignment_checks, i)
        ));
    }
    let kept_idx: Vec<usize> = (0..n).filter(|i| !excluded.contains(i)).collect();
    let all_alignment = alignment;
    let mut alignment: Vec<Transform> = kept_idx.iter().map(|&i| all_alignment[i]).collect();
    let reference_all = reference;
    let reference = kept_idx
        .iter()
        .position(|&i| i == reference_all)
        .expect("the reference is never left out");
    let n_all = n;
    let n = kept_idx.len();
    let kernels_in: Option<Vec<Kernel>> =
        params.kernels_in.as_ref().map(|k| match k.len() == n_all {
            true => kept_idx.iter().map(|&i| k[i].clone()).collect(),
            // (a wrong count: refused by the deblurring, naming it)
            false => k.clone(),
        });
    let all_exposures = bracket.exposures();
    let exposures: Vec<f64> = kept_idx.iter().map(|&i| all_exposures[i]).collect();
    let all_light = crate::io::decode::relative_light(
        &bracket
            .frames()
            .iter()
            .map(|f| (f.time, f.time_source, f.exif.as_ref()))
            .collect::<Vec<_>>(),
    );
    let light: Vec<f64> = kept_idx.iter().map(|&i| all_light[i]).collect();
    // move the kept frames' codes out of the bracket (no copy)
    let codes: Vec<Codes> = bracket
        .frames_mut()
        .iter_mut()
        .enumerate()
        .filter(|(i, _)| kept_idx.contains(i))
        .map(|(_, f)| {
            std::mem::replace(&mut f.codes, Codes::new(0, 0, 1, CodeData::U8(Vec::new())))
        })
        .collect();
    drop(bracket);
    // full-frame path (deblurring): every frame warped once into f32 (its compact codes
    // dropped as it goes); otherwise the frames stay compact and unwarped, the response is
    // recovered from resampled pixels (a warped subsample above RESPONSE_MAX_PIXELS) and the
    // merge warps strip by strip. Both paths give the same merge and the same curve (the
    // contracts of merge_warped and recover_warped, bit for bit); the subsample is the only
    // change of result, and only for frames above RESPONSE_MAX_PIXELS.
    let step = response_step(w, h);
    let full = deblurring;
    // the motions re-fitted against the kernels after a first deblurring need the unwarped
    // frames again (DeblurParams::refine_motion): their codes are kept, where the memory
    // budget allows it
    let refine = match deblur_params {
        Some(dp) => dp.refine_motion && kernels_in.is_none() && !params.no_align,
        None => false,
    };
    let refine = refine && {
        let extra = refine_memory(&shape);
        let fits = params
            .max_memory
            .is_none_or(|b| memory_need(&shape, true, align_at_once) + extra <= b);
        if !fits {
            warnings.push(
                "motion refinement skipped: keeping the frames for it is above the memory budget"
                    .to_string(),
            );
        }
        fits
    };
    let mut warped: Vec<(Image, Plane<u8>)> = Vec::new();
    let mut compact: Vec<Codes> = Vec::new();
    let mut kept: Vec<Codes> = Vec::new();
    if full {
        for (c, t) in codes.into_iter().zip(&alignment) {
            cancel.check()?;
            warped.push(rigid::warp_codes(&c, t));
            if refine {
                kept.push(c);
            }
        }
    } else {
        compact = codes;
    }
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    progress(Event::Finish {
        stage: Stage::Align,
        ms,
    });
    timings.push(("align", ms));
    let (mut frames, mut valid): (Vec<Image>, Vec<Plane<u8>>) = warped.into_iter().unzip();

    // ---- response ----
    cancel.check()?;
    let t0 = Instant::now();
    progress(Event::Start {
        stage: Stage::Response,
        total: 1,
    });
    let curve = match &params.response_in {
        Some(c) => c.clone(),
        None if full => {
            response::recover(&frames, &valid, &exposures, reference, &params.response)?
        }
        None if step == 1 => response::recover_warped(
            &compact,
            &alignment,
            &exposures,
            reference,
            &params.response,
        )?,
        None => {
            let (sub, sub_valid): (Vec<Image>, Vec<Plane<u8>>) = compact
                .iter()
                .zip(&alignment)
                .map(|(c, t)| rigid::warp_sampled(c, t, step))
                .unzip();
            response::recover(&sub, &sub_valid, &exposures, reference, &params.response)?
        }
    };
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    progress(Event::Finish {
        stage: Stage::Response,
        ms,
    });
    timings.push(("response", ms));

    // ---- merge ----
    cancel.check()?;
    let t0 = Instant::now();
    progress(Event::Start {
        stage: Stage::Merge,
        total: 1,
    });
    let mut merged = if full {
        merge::merge(&frames, &valid, &exposures, &curve)?
    } else {
        merge::merge_warped(&compact, &alignment, &exposures, &curve)?
    };
    // highlights: the shortest frame trusted where the longer ones near their clip (with
    // deblurring, on its result, below; the deblurring starts from the merge itself)
    if !full {
        let mats: Vec<Option<[f64; 6]>> = alignment
            .iter()
            .map(|t| (!rigid::is_identity(t)).then(|| rigid::matrix(t, w, h)))
            .collect();
        let compact = &compact;
        crate::highlight::reconstruct(
            &mut merged.radiance,
            &|f, c, idx| rigid::warped_code(&compact[f], mats[f].as_ref(), w, h, idx, c),
            &exposures,
            reference,
            &curve,
        );
    }
    drop(compact);
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    progress(Event::Finish {
        stage: Stage::Merge,
        ms,
    });
    timings.push(("merge", ms));

    // ---- deblur ----
    cancel.check()?;
    let mut deblur_check = None;
    let mut response_change = None;
    let mut crop_low_frequency_change = None;
    let (radiance, classic, curve, kernels, iterations) = match deblur_params {
        None => (merged.radiance, None, curve, Vec::new(), Vec::new()),
        Some(dp) => {
            // with `refine`, a second pass: the motions re-fitted against the first pass's
            // kernels, then the frames warped, merged and deblurred again under them. Also
            // where the guard rejected the first result: on the dev brackets its kernels
            // still bring the rotations of the rejected scenes near the truth (Desk-levin5's
            // 0.08-0.39 degree errors to 0.00-0.05)
            let mut deblur_ms = 0.0;
            let mut first = true;
            let out = loop {
                let t0 = Instant::now();
                let input = DeblurInput {
                    frames: &frames,
                    valid: &valid,
                    exposures: &exposures,
                    light: &light,
                    curve: &curve,
                    initial: &merged.radiance,
                    reference,
                    cancel: Some(cancel),
                };
                let out = match &kernels_in {
                    Some(given) => deblur::deblur_given(&input, given, dp, progress)?,
                    None => deblur::deblur(&input, dp, progress)?,
                };
                deblur_ms += t0.elapsed().as_secs_f64() * 1e3;
                if !(first && refine && out.kernels.len() == n) {
                    break out;
                }
                first = false;
                let t1 = Instant::now();
                let refined = refine_motions(
                    &kept,
                    &exposures,
                    &curve,
                    reference,
                    &out.kernels,
                    &alignment,
                );
                timings.push(("motion", t1.elapsed().as_secs_f64() * 1e3));
                if refined == alignment {
                    break out;
                }
                cancel.check()?;
                alignment = refined;
                drop((frames, valid));
                (frames, valid) = kept
                    .iter()
                    .zip(&alignment)
                    .map(|(c, t)| rigid::warp_codes(c, t))
                    .unzip();
                merged = merge::merge(&frames, &valid, &exposures, &curve)?;
            };
            drop(kept);
            timings.push(("deblur", deblur_ms));
            deblur_check = Some((out.low_frequency_change, out.rejected));
            response_change = Some(out.response_change);
            crop_low_frequency_change = Some(out.crop_low_frequency_change);
            if out.rejected_early {
                warnings.push(format!(
                    "deblurring rejected: on the kernel crop its result's low frequencies moved \
                     {:.3} stops RMS from the merge's (more than {} x the limit \
                     deblur.max_low_frequency_change = {}; the kernels are likely wrong); the \
                     classic merge is written instead",
                    out.low_frequency_change,
                    crate::deblur::EARLY_REJECT,
                    dp.max_low_frequency_change
                ));
            } else if out.rejected {
                warnings.push(format!(
                    "deblurring rejected: its result's low frequencies moved {:.3} stops RMS from \
                     the merge's (limit deblur.max_low_frequency_change = {}); the classic merge \
                     is written instead",
                    out.low_frequency_change, dp.max_low_frequency_change
                ));
            }
            (
                out.radiance,
                Some(merged.radiance),
                out.curve,
                out.kernels,
                out.iterations,
            )
        }
    };
    let mut radiance = radiance;
    // with deblurring, the floor only where the result is the merge's geometry and sharpness
    // (rejected, or every kernel the delta): a deblurred result is sharper than the shortest
    // frame's view of it, and shifted from it by that frame's kernel
    let as_merge =
        !matches!(deblur_check, Some((_, false))) || kernels.iter().all(Kernel::is_delta);
    if full && as_merge {
        crate::highlight::reconstruct(
            &mut radiance,
            &|f, c, idx| (valid[f].data()[idx] != 0).then(|| frames[f].channels[c].data()[idx]),
            &exposures,
            reference,
            &curve,
        );
    }
    drop(frames);
    drop(valid);
    cancel.check()?;

    let max_rot = alignment
        .iter()
        .map(|t| t.theta_deg.abs())
        .fold(0.0, f64::max);
    if max_rot >= params.align.max_rotation_deg - 1e-9 && !params.no_align {
        warnings.push(format!(
            "a frame's rotation reached the search limit of {} degrees; alignment may be wrong",
            params.align.max_rotation_deg
        ));
    }
    for w in &warnings {
        progress(Event::Warning(w.clone()));
    }

    // back to every frame's index: the kept frames' motions (re-fitted or not), a left-out
    // frame's as estimated; its kernel the delta; the trusted map's frames renumbered
    let mut full_alignment = all_alignment;
    for (k, &i) in kept_idx.iter().enumerate() {
        full_alignment[i] = alignment[k];
    }
    let kernels = if kernels.is_empty() || excluded.is_empty() {
        kernels
    } else {
        let size = kernels[0].size();
        let mut it = kernels.into_iter();
        (0..n_all)
            .map(|i| match excluded.contains(&i) {
                true => Kernel::delta(size),
                false => it.next().expect("one kernel per kept frame"),
            })
            .collect()
    };
    let mut trusted = merged.trusted;
    if !excluded.is_empty() {
        for t in trusted.data_mut() {
            *t = kept_idx.get(*t as usize).map_or(*t, |&i| i as u8);
        }
    }

    Ok(Reconstruction {
        radiance,
        classic,
        kernels,
        iterations,
        deblur_check,
        response_change,
        crop_low_frequency_change,
        response: curve,
        alignment: full_alignment,
        alignment_checks,
        excluded,
        trusted,
        reference: reference_all,
        timings,
        warnings,
    })
}

/// The frames (sorted order) to leave out: those whose check says no candidate aligns them
/// with confidence, and the frames chained through one (their motion composes its link).
/// Frames without a check (the reference, given motions without checks, no alignment) stay.
/// An error naming the frames when fewer than two would remain.
fn unaligned(
    bracket: &Bracket,
    checks: &[Option<align::Check>],
    reference: usize,
    align: &AlignParams,
) -> Result<Vec<usize>> {
    let n = checks.len();
    let mut out = vec![false; n];
    for (i, c) in checks.iter().enumerate() {
        out[i] = i != reference && c.is_some_and(|c| !c.aligned());
    }
    for i in (0..n).rev() {
        if align.chain_short && i + 1 < reference && out[i + 1] {
            out[i] = true;
        }
    }
    let excluded: Vec<usize> = (0..n).filter(|&i| out[i]).collect();
    if n - excluded.len() < 2 {
        let names = |keep: bool| {
            (0..n)
                .filter(|&i| out[i] != keep)
                .map(|i| bracket.frames()[i].path.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        return Err(Error::Bracket(format!(
            "no motion aligns {} with the reference {} with confidence (another scene, too \
             little overlap, or too little well exposed in both); fewer than two frames remain",
            names(false),
            names(true)
        )));
    }
    Ok(excluded)
}

/// Why frame `i` was left out (for its warning).
fn why_unaligned(checks: &[Option<align::Check>], i: usize) -> String {
    match checks[i] {
        Some(c) if !c.aligned() => format!(
            "no motion aligns it with confidence (its best scored {:.2}, {:.1} deviations above \
             unrelated motions; {} or {} needed: another scene, or too little overlap)",
            c.score,
            c.null_z,
            align::verify::SURE_SCORE,
            align::verify::MIN_NULL_Z
        ),
        _ => format!(
            "its motion is chained through frame {} (sorted order), which was left out",
            i + 1
        ),
    }
}

/// Each frame's motion but the reference's re-fitted against the reference with the
/// deblurring's kernels ([`deblur::motion::refine_motion`], on the guide channel of the
/// unwarped codes, linearised by `curve`; a sample counts where its code is within 3..=247);
/// a frame whose fit fails keeps its motion. One frame at a time (each fit is parallel
/// inside), so that the memory held does not grow with the threads.
fn refine_motions(
    codes: &[Codes],
    exposures: &[f64],
    curve: &ResponseCurve,
    reference: usize,
    kernels: &[Kernel],
    alignment: &[Transform],
) -> Vec<Transform> {
    use deblur::motion::{refine_motion, Linear};
    let linear = |i: usize| -> (Plane<f32>, Vec<bool>) {
        let c = codes[i].guide();
        let g = codes[i].guide_index();
        let ok = c.data().iter().map(|&z| z > 2.5 && z < 247.5).collect();
        let e = exposures[i];
        (c.map(|z| (curve.exposure(g, z) as f64 / e) as f32), ok)
    };
    let (rv, rok) = linear(reference);
    let r = Linear {
        values: &rv,
        ok: &rok,
    };
    (0..codes.len())
        .map(|i| {
            if i == reference {
                return alignment[i];
            }
            let (v, ok) = linear(i);
            let f = Linear {
                values: &v,
                ok: &ok,
            };
            refine_motion(&r, &f, &kernels[reference], &kernels[i], &alignment[i])
                .unwrap_or(alignment[i])
        })
        .collect()
}

/// Bytes that [`DeblurParams::refine_motion`] holds beyond [`memory_need`]'s deblurring:
/// the compact frames kept for the second warp, and the fit's planes (two frames' linear
/// values and masks, gradients, warps and padded convolution buffers: about 16 `f32`
/// planes, one frame fitted at a time).
pub fn refine_memory(shape: &Shape) -> u64 {
    let p = shape.width as u64 * shape.height as u64;
    let codes = shape.frames as u64 * p * shape.channels as u64 * (shape.bits as u64 / 8).max(1);
    codes + 16 * 4 * p
}

/// The size of a bracket, for [`memory_need`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shape {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// 1 (grey) or 3 (RGB).
    pub channels: usize,
    /// Bits per sample: 8 or 16.
    pub bits: u8,
    /// Number of frames.
    pub frames: usize,
}

/// Frames of at most this many pixels recover the response from every pixel (the sampler's
/// grid of 150 000 to 600 000 candidates, read from the compact frames); larger frames recover it
/// from a warped subsample of at most this many pixels. 4 megapixels: the 2000x1500 frames
/// of the speed target use every pixel.
pub const RESPONSE_MAX_PIXELS: usize = 4_000_000;

/// The subsampling step of the response recovery for a `w` x `h` frame: the smallest step
/// whose grid has at most [`RESPONSE_MAX_PIXELS`] pixels (1: every pixel).
pub fn response_step(w: usize, h: usize) -> usize {
    let mut s = 1;
    while w.div_ceil(s) * h.div_ceil(s) > RESPONSE_MAX_PIXELS {
        s += 1;
    }
    s
}

/// A byte count for messages: "512 bytes", "12 KiB", "3 MiB", "4.0 GiB" (rounded down).
pub fn format_bytes(b: u64) -> String {
    if b < 1 << 10 {
        format!("{b} bytes")
    } else if b < 1 << 20 {
        format!("{} KiB", b >> 10)
    } else if b < 1 << 30 {
        format!("{} MiB", b >> 20)
    } else {
        format!("{:.1} GiB", (b >> 20) as f64 / 1024.0)
    }
}

/// Refuses a bracket of `shape` whose estimated peak ([`memory_need`] with one frame aligned
/// at a time) exceeds `budget` bytes, with an [`Error::Bracket`] that gives both (its
/// [`Error::remedy`]: raise the budget).
pub fn check_budget(shape: &Shape, deblur: bool, budget: u64) -> Result<()> {
    let need = memory_need(shape, deblur, 1);
    if need <= budget {
        return Ok(());
    }
    Err(Error::Bracket(format!(
        "{} frames of {}x{} ({} channel(s), {}-bit) need about {} MiB, above the memory \
         budget of {}{}",
        shape.frames,
        shape.width,
        shape.height,
        shape.channels,
        shape.bits,
        need.div_ceil(1 << 20),
        format_bytes(budget),
        if deblur {
            "; merging without deblurring needs less (its full-frame solves need most of it)"
        } else {
            ""
        }
    )))
}

/// Fixed overhead of a run (binary, thread stacks, allocator slack, decoder scratch), bytes.
const BASE_BYTES: u64 = 96 << 20;
/// Memory of the prepared alignment reference per pixel of the frame (its guide plane,
/// pyramid and smoothed refinement levels; its bitmaps, a quarter byte per pixel at full
/// resolution for each frame's threshold, are counted in [`ALIGN_BYTES_PER_PIXEL`]), bytes.
const ALIGN_REFERENCE_BYTES_PER_PIXEL: u64 = 6;
/// Working memory of one alignment estimate per pixel of the frame, bytes: on 7 x 24 MP two
/// frames at a time peaked 51 MiB above one at a time (848 vs 797 MiB) when an estimate held
/// the frame's full-size `f32` guide plane; it now holds the half level and pyramid (1.3
/// bytes), bitmaps (a quarter byte each for it and the reference) and row buffers, so 5 is a
/// wide margin.
const ALIGN_BYTES_PER_PIXEL: u64 = 5;
/// The extra working memory of an estimate chained to a neighbour frame
/// ([`AlignParams::chain_short`]: it prepares that frame as its own reference), bytes per
/// pixel: on 7 x 24 MP, with two chained estimates the peak was 853-893 MiB over four runs
/// against 833-879 MiB over three without chaining, at most 60 MiB more (1.25 bytes per
/// pixel per chained estimate); 2 leaves a margin.
const ALIGN_CHAINED_BYTES_PER_PIXEL: u64 = 2;
/// Working memory of the joint deblurring, in `f32` frame-sized images (latent image,
/// gradients, conjugate-gradient vectors, FFT buffers): conservative (5 x 3 MP with
/// `--method default`: 669 MiB measured, 765 MiB estimated).
const DEBLUR_F32_IMAGES: u64 = 12;

/// The estimated peak memory of [`reconstruct`] and the writing of its result, in bytes,
/// for a bracket of `shape`, with `align_at_once` frames aligned in parallel: the largest of
/// the decode, align, response, merge (and deblur) and write phases, plus a fixed overhead.
/// An estimate, used for the `max_memory` budget, on the safe side: 0 to 30 % above the peak
/// RSS of `sharphdr merge` measured on 7 x 24 MP (one and two frames aligned at once), 5 x 6
/// MP and 5 x 3 MP JPEG brackets (`scripts/bench_memory.sh`, `scripts/bench_vs_opencv.py`),
/// 15 % above it with deblurring on 5 x 3 MP.
pub fn memory_need(shape: &Shape, deblur: bool, align_at_once: usize) -> u64 {
    let p = shape.width as u64 * shape.height as u64;
    let n = shape.frames as u64;
    let nc = shape.channels as u64;
    let f32_frame = p * nc * 4;
    let codes = n * p * nc * (shape.bits as u64 / 8).max(1);
    // decoding: the frames plus one decoder buffer per frame in flight (16-bit, alpha)
    let decode = codes + codes / n.max(1);
    // (an estimate chained to a neighbour, AlignParams::chain_short, also prepares that
    // neighbour as its reference: at most n - 2 frames are chained, whatever the reference)
    let k = align_at_once.max(1) as u64;
    let chained = k.min(n.saturating_sub(2));
    let align = codes
        + ALIGN_REFERENCE_BYTES_PER_PIXEL * p
        + k * ALIGN_BYTES_PER_PIXEL * p
        + chained * ALIGN_CHAINED_BYTES_PER_PIXEL * p;
    let out = f32_frame + p; // radiance + trusted map
    let write = 3 * f32_frame; // radiance, EXR/preview buffers
    let step = response_step(shape.width, shape.height) as u64;
    let work = if deblur {
        // every frame warped in f32 with its mask, the flatness map, the output, the solves
        let frames = n * (f32_frame + p);
        frames + 12 * p + out + DEBLUR_F32_IMAGES * f32_frame
    } else {
        // compact frames; the response's flatness map (or warped subsample), then the output
        let response = if step == 1 {
            codes + 12 * p
        } else {
            let sub = p.div_ceil(step * step);
            codes + n * sub * (nc * 4 + 1) + 12 * sub
        };
        response.max(codes + out)
    };
    BASE_BYTES + decode.max(align).max(work).max(write)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bracket::{Frame, Seconds, TimeSource};

    fn shape(w: usize, h: usize, n: usize) -> Shape {
        Shape {
            width: w,
            height: h,
            channels: 3,
            bits: 8,
            frames: n,
        }
    }

    /// The estimate against the measured peaks (release, 2 threads; scripts/bench_memory.sh,
    /// scripts/bench_vs_opencv.py, a deblur run): 7 x 24 MP 803 MiB aligning one frame at a
    /// time and 853-893 MiB two at a time (2026-12-19, with the short frames' chained
    /// estimates; 797 and 848 before them), 5 x 6 MP 302 MiB, 5 x 3 MP 112 MiB and 669 MiB with
    /// deblurring. Never below the measurement (3 % slack for run-to-run variation of the
    /// allocator), at most 35 % above it (a budget check that refuses what would fit is a
    /// nuisance, not a failure).
    #[test]
    fn memory_need_matches_the_measured_peaks() {
        let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
        // 5 x 3 MP without deblurring (compact frames, nothing warped in full) peaks well
        // below its phase estimate, whose fixed overhead (BASE_BYTES) is sized for the larger
        // brackets: up to 80 % above the measurement there
        for (s, deblur, k, measured, over) in [
            (shape(6000, 4000, 7), false, 1, 803.0, 1.35),
            (shape(6000, 4000, 7), false, 2, 893.0, 1.35),
            (shape(3000, 2000, 5), false, 2, 302.0, 1.35),
            (shape(2000, 1500, 5), false, 2, 112.0, 1.8),
            (shape(2000, 1500, 5), true, 2, 669.0, 1.35),
        ] {
            let est = mib(memory_need(&s, deblur, k));
            let r = est / measured;
            assert!((0.97..=over).contains(&r), "{s:?} {k}: {est} vs {measured}");
        }
        // more frames aligned at once, deblurring, 16-bit: never less
        let s = shape(6000, 4000, 7);
        assert!(memory_need(&s, false, 3) > memory_need(&s, false, 2));
        assert!(memory_need(&s, true, 1) > memory_need(&s, false, 1));
        let s16 = Shape { bits: 16, ..s };
        assert!(memory_need(&s16, false, 1) > memory_need(&s, false, 1));
        // the default budget of the command line (4 GiB) holds 7 x 24 MP, not with deblurring
        assert!(check_budget(&s, false, 4 << 30).is_ok());
        let m = check_budget(&s, true, 4 << 30).unwrap_err().to_string();
        assert!(
            m.contains("7 frames of 6000x4000") && m.contains("without deblurring"),
            "{m}"
        );
    }

    /// `reconstruct` refuses a bracket over `max_memory` before any stage, and runs it
    /// within the budget.
    #[test]
    fn reconstruct_refuses_a_bracket_over_the_budget() {
        let frames: Vec<Frame> = (0..3)
            .map(|i| {
                let data = (0..64 * 48 * 3)
                    .map(|k| ((k * 7 + i * 40) % 256) as u8)
                    .collect();
                let t = 0.25 * 4f64.powi(i as i32);
                Frame {
                    path: format!("f{i}.png").into(),
                    index: i,
                    codes: Codes::new(64, 48, 3, CodeData::U8(data)),
                    bit_depth: 8,
                    time: Seconds(t),
                    time_source: TimeSource::Given,
                    exposure: t,
                    exif: None,
                }
            })
            .collect();
        let b = Bracket::new(frames).unwrap();
        let p = Params {
            no_align: true,
            response_in: Some(ResponseCurve::linear(3)),
            max_memory: Some(1 << 20),
            deblur: None,
            ..Params::default()
        };
        let mut events = 0;
        let m = reconstruct(b.clone(), &p, &mut |_| events += 1)
            .unwrap_err()
            .to_string();
        assert!(m.contains("above the memory budget of 1 MiB"), "{m}");
        assert_eq!(format_bytes(1000), "1000 bytes");
        assert_eq!(format_bytes(1024), "1 KiB");
        assert_eq!(format_bytes(4 << 30), "4.0 GiB");
        assert_eq!(events, 0, "refused before any stage");
        let p = Params {
            max_memory: Some(1 << 30),
            ..p
        };
        let r = reconstruct(b.clone(), &p, &mut |_| {}).unwrap();
        assert_eq!((r.radiance.width(), r.radiance.height()), (64, 48));

        // deblurring over the budget, the classic merge within it: merged without deblurring,
        // with a warning that says so
        let shape = Shape {
            width: 64,
            height: 48,
            channels: 3,
            bits: 8,
            frames: 3,
        };
        let classic = memory_need(&shape, false, 1);
        assert!(memory_need(&shape, true, 1) > classic);
        let p = Params {
            max_memory: Some(classic),
            deblur: Some(DeblurParams::default()),
            ..p
        };
        let r = reconstruct(b.clone(), &p, &mut |_| {}).unwrap();
        assert!(
            r.kernels.is_empty() && r.classic.is_none(),
            "deblurring ran"
        );
        assert!(
            r.warnings
                .iter()
                .any(|w| w.starts_with("deblurring skipped")),
            "{:?}",
            r.warnings
        );
        // neither fits: refused with the classic merge's need, not a hint to drop deblurring
        let p = Params {
            max_memory: Some(classic - 1),
            ..p
        };
        let m = reconstruct(b, &p, &mut |_| {}).unwrap_err().to_string();
        assert!(
            m.contains("above the memory budget") && !m.contains("without deblurring"),
            "{m}"
        );
    }
}
