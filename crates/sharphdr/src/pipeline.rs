//! `reconstruct()`: every stage in order, every result used.

use crate::align::{self, AlignParams, Transform};
use crate::bracket::Bracket;
use crate::deblur::{self, DeblurInput, DeblurParams, IterationRecord, Kernel};
use crate::error::{Error, Result};
use crate::image::{Image, Plane};
use crate::merge;
use crate::progress::{Cancel, Event, Stage};
use crate::response::{self, ResponseCurve, ResponseParams};
use std::time::Instant;

/// Parameters of [`reconstruct`].
#[derive(Clone, Debug, Default)]
pub struct Params {
    /// Index (into the sorted bracket, short to long) of the reference frame; default the
    /// middle exposure.
    pub reference: Option<usize>,
    /// Skip alignment (tripod brackets).
    pub no_align: bool,
    pub align: AlignParams,
    pub response: ResponseParams,
    /// Use this response instead of recovering one.
    pub response_in: Option<ResponseCurve>,
    /// Run the joint deblurring after the merge (`None`: the classic result).
    pub deblur: Option<DeblurParams>,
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
    pub response: ResponseCurve,
    /// Per frame (sorted order), its motion against the reference.
    pub alignment: Vec<Transform>,
    /// Per pixel, the frame the merge trusted most.
    pub trusted: Plane<u8>,
    /// Index of the reference frame (sorted order).
    pub reference: usize,
    /// (stage, milliseconds).
    pub timings: Vec<(&'static str, f64)>,
    pub warnings: Vec<String>,
}

/// Runs align -> response -> merge on a loaded bracket (consumed: frames are warped in place).
pub fn reconstruct(
    bracket: Bracket,
    params: &Params,
    progress: &mut dyn FnMut(Event),
) -> Result<Reconstruction> {
    reconstruct_with(bracket, params, progress, &Cancel::default())
}

/// [`reconstruct`] that stops with [`Error::Cancelled`] once `cancel` is cancelled: checked
/// at every stage boundary and per frame during alignment. (The deblur loop itself is not
/// interruptible yet: a cancel during it takes effect when it returns.)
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
    let (w, h) = (bracket.width(), bracket.height());

    // ---- align ----
    let t0 = Instant::now();
    progress(Event::Start {
        stage: Stage::Align,
        total: n,
    });
    let mut alignment = vec![Transform::default(); n];
    let mut valid: Vec<Plane<u8>> = vec![Plane::filled(w, h, 1u8); n];
    if !params.no_align {
        let ref_grey = bracket.frames()[reference].codes.guide_channel().clone();
        let estimates: Vec<Result<Transform>> = {
            use rayon::prelude::*;
            bracket
                .frames()
                .par_iter()
                .enumerate()
                .map(|(i, f)| {
                    if i == reference {
                        Ok(Transform::default())
                    } else if cancel.is_cancelled() {
                        Err(Error::Cancelled)
                    } else {
                        align::estimate(&ref_grey, f.codes.guide_channel(), &params.align)
                    }
                })
                .collect()
        };
        drop(ref_grey);
        for (i, e) in estimates.into_iter().enumerate() {
            alignment[i] = e?;
        }
        for (i, f) in bracket.frames_mut().iter_mut().enumerate() {
            cancel.check()?;
            if i != reference {
                let (warped, mask) = align::warp(&f.codes, &alignment[i]);
                f.codes = warped;
                valid[i] = mask;
            }
            progress(Event::Advance {
                stage: Stage::Align,
                done: i + 1,
            });
        }
    }
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    progress(Event::Finish {
        stage: Stage::Align,
        ms,
    });
    timings.push(("align", ms));

    let exposures = bracket.exposures();
    let frames: Vec<Image> = {
        // move the codes out of the bracket (no copy)
        let mut v = Vec::with_capacity(n);
        for f in bracket.frames_mut() {
            v.push(std::mem::replace(&mut f.codes, Image::new(0, 0, 1)));
        }
        v
    };

    // ---- response ----
    cancel.check()?;
    let t0 = Instant::now();
    progress(Event::Start {
        stage: Stage::Response,
        total: 1,
    });
    let curve = match &params.response_in {
        Some(c) => c.clone(),
        None => response::recover(&frames, &valid, &exposures, reference, &params.response)?,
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
    let merged = merge::merge(&frames, &valid, &exposures, &curve)?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    progress(Event::Finish {
        stage: Stage::Merge,
        ms,
    });
    timings.push(("merge", ms));

    // ---- deblur ----
    cancel.check()?;
    let (radiance, classic, curve, kernels, iterations) = match &params.deblur {
        None => (merged.radiance, None, curve, Vec::new(), Vec::new()),
        Some(dp) => {
            let t0 = Instant::now();
            let input = DeblurInput {
                frames: &frames,
                valid: &valid,
                exposures: &exposures,
                curve: &curve,
                initial: &merged.radiance,
                reference,
            };
            let out = deblur::deblur(&input, dp, progress)?;
            timings.push(("deblur", t0.elapsed().as_secs_f64() * 1e3));
            (
                out.radiance,
                Some(merged.radiance),
                out.curve,
                out.kernels,
                out.iterations,
            )
        }
    };
    drop(frames);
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

    Ok(Reconstruction {
        radiance,
        classic,
        kernels,
        iterations,
        response: curve,
        alignment,
        trusted: merged.trusted,
        reference,
        timings,
        warnings,
    })
}
