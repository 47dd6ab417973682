//! Loading and alignment overlapped: each frame's motion is estimated as soon as the frames
//! it needs are decoded, while the others still decode ([`load_and_align`]).
//!
//! Decoding five JPEGs on two threads leaves one thread idle for the last frame, and the
//! alignment's estimates differ in cost (a chained one prepares its own reference): run one
//! after the other, both stages leave a core idle part of the time. Here the decodes, the
//! reference's preparation and the estimates form one dependency graph on the thread pool,
//! each job spawned when its inputs are ready. Every estimate is the same call on the same
//! frames as [`super::reconstruct`]'s own, so the motions are the same, bit for bit, in any
//! schedule.

use super::memory_need;
use crate::align::{self, AlignParams, Transform};
use crate::bracket::{Bracket, Seconds};
use crate::error::{Error, Result};
use crate::image::Codes;
use crate::io::decode::{self, FrameMeta, Limits};
use crate::progress::Cancel;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::Instant;

/// What to estimate while loading: the parameters, and the reference as an index into the
/// caller's list of files (`None`: the middle exposure, as [`super::Params::reference`]'s
/// default).
#[derive(Clone, Debug)]
pub struct AlignRequest {
    pub params: AlignParams,
    pub reference: Option<usize>,
}

/// A loaded bracket and, when they could be estimated during loading, its motions.
#[derive(Debug)]
pub struct Loaded {
    pub bracket: Bracket,
    /// Per frame (sorted order), its motion against `reference` as [`super::reconstruct`]
    /// estimates it (chained motions composed): to be passed as
    /// [`super::Params::alignment_in`] with [`super::Params::reference`] `Some(reference)`.
    /// `None` when not estimated here (no request, a memory budget too tight to run the
    /// estimates alongside the decoding, a file whose metadata failed, or any estimate
    /// failing: `reconstruct` then estimates, and reports, as usual).
    pub alignment: Option<Vec<Transform>>,
    /// Per frame (sorted order, `None` for the reference), the check that chose its motion (a
    /// chained frame's: its link to the next longer frame); with `alignment`, to be passed as
    /// [`super::Params::alignment_checks`].
    pub checks: Option<Vec<Option<align::Check>>>,
    /// The reference (sorted order) of `alignment`.
    pub reference: usize,
    /// Wall time until the last frame was decoded, ms.
    pub decode_ms: f64,
    /// Wall time after that until the last estimate finished (0 when there was none), ms.
    pub align_ms: f64,
}

/// Loads a bracket as [`decode::load_bracket_within`] (the same frames, the same errors)
/// and, with `align`, estimates each frame's motion against the reference while the others
/// decode (see the module's comment). The estimates are those of [`super::reconstruct`]
/// for the same reference and parameters, bit for bit.
pub fn load_and_align(
    paths: &[PathBuf],
    times: Option<&[Seconds]>,
    limits: &Limits,
    max_memory: Option<u64>,
    deblur: bool,
    align: Option<&AlignRequest>,
    cancel: &Cancel,
) -> Result<Loaded> {
    let t0 = Instant::now();
    let plain = || -> Result<Loaded> {
        let bracket = decode::load_bracket_within(paths, times, limits, max_memory, deblur)?;
        let reference = bracket.default_reference();
        Ok(Loaded {
            bracket,
            alignment: None,
            checks: None,
            reference,
            decode_ms: t0.elapsed().as_secs_f64() * 1e3,
            align_ms: 0.0,
        })
    };
    let Some(req) = align else {
        return plain();
    };
    if paths.len() < 2 || times.is_some_and(|t| t.len() != paths.len()) {
        return plain();
    }
    // every file's bytes and time first (cheap): the exposures give the order and so which
    // frame each estimate needs; any failure goes the plain way, for its exact error
    use rayon::prelude::*;
    let metas: Vec<Result<(Vec<u8>, FrameMeta)>> = paths
        .par_iter()
        .enumerate()
        .map(|(i, p)| decode::read_frame_meta(p, times.map(|t| t[i])))
        .collect();
    let Ok(metas) = metas.into_iter().collect::<Result<Vec<_>>>() else {
        return plain();
    };
    let n = paths.len();
    let (bytes, metas): (Vec<Vec<u8>>, Vec<FrameMeta>) = metas.into_iter().unzip();
    let exposures = decode::relative_exposures(
        &metas
            .iter()
            .map(|m| (m.time, m.time_source, m.exif.as_ref()))
            .collect::<Vec<_>>(),
    );
    // the budget: the plain path's refusal, and room for the estimates beside the decoding
    if let Some(budget) = max_memory {
        let heads: Vec<Result<decode::Header>> =
            paths.par_iter().map(|p| decode::probe(p, limits)).collect();
        let Ok(heads) = heads.into_iter().collect::<Result<Vec<_>>>() else {
            return plain();
        };
        if memory_need(&decode::bracket_shape(&heads), deblur, n) > budget {
            return plain();
        }
    }
    // the bracket's order (a stable sort by exposure, as Bracket::new): sorted position s
    // holds file order[s]
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| exposures[a].total_cmp(&exposures[b]));
    let reference = match req.reference {
        None => crate::bracket::default_reference_of(n),
        Some(r) => match order.iter().position(|&i| i == r) {
            Some(s) => s,
            None => return plain(),
        },
    };

    // ---- the graph: decode every frame; prepare the reference; estimate every other frame
    // decode priority: the reference, then outwards from it (the chained estimates, the
    // longest jobs, need the frames below it)
    let mut priority: Vec<usize> = vec![reference];
    for k in 1..n {
        if reference >= k {
            priority.push(reference - k);
        }
        if reference + k < n {
            priority.push(reference + k);
        }
    }
    let cx = Ctx {
        paths,
        bytes: bytes.into_iter().map(|b| Mutex::new(Some(b))).collect(),
        limits,
        order: &order,
        priority,
        next_decode: AtomicUsize::new(0),
        reference,
        chain_short: req.params.chain_short,
        params: &req.params,
        cancel,
        decoded: (0..n).map(|_| OnceLock::new()).collect(),
        prepared: OnceLock::new(),
        estimates: (0..n).map(|_| OnceLock::new()).collect(),
        flags: Mutex::new(Flags {
            spawned: (0..n).map(|s| s == reference).collect(),
            decodes_left: n,
            last_decode: None,
        }),
    };
    rayon::scope(|sc| {
        for _ in 0..n {
            sc.spawn(|sc| decode_job(&cx, sc));
        }
    });
    let Ctx {
        decoded,
        prepared,
        estimates,
        flags,
        ..
    } = cx;
    let last_decode = flags
        .into_inner()
        .expect("overlap flags")
        .last_decode
        .unwrap_or_else(Instant::now);
    let decode_ms = (last_decode - t0).as_secs_f64() * 1e3;
    let align_ms = last_decode.elapsed().as_secs_f64() * 1e3;

    // ---- the bracket, with the plain path's errors: the first failing file in the order
    // of `paths` (every file's metadata was read: a failure here is its decoding), then the
    // bracket's own checks
    let mut by_file: Vec<Option<Result<Codes>>> = (0..n).map(|_| None).collect();
    for (s, cell) in decoded.into_iter().enumerate() {
        by_file[order[s]] = cell.into_inner();
    }
    let mut frames = Vec::with_capacity(n);
    for (i, (meta, c)) in metas.into_iter().zip(by_file).enumerate() {
        let c = c.expect("every frame is decoded")?;
        let mut f = meta.into_frame(c);
        f.index = i;
        f.exposure = exposures[i];
        frames.push(f);
    }
    let bracket = Bracket::new(frames)?;

    // ---- the motions, composed as reconstruct does; any failure leaves them to it
    let same_order = bracket
        .frames()
        .iter()
        .map(|f| f.index)
        .eq(order.iter().copied());
    let mut alignment = vec![Transform::default(); n];
    let mut checks = vec![None; n];
    let mut complete = same_order && matches!(prepared.into_inner(), Some(Ok(_)));
    for (s, e) in estimates.into_iter().enumerate() {
        if s == reference {
            continue;
        }
        match e.into_inner() {
            Some(Ok(e)) => {
                alignment[s] = e.transform;
                checks[s] = Some(e.check);
            }
            _ => complete = false,
        }
    }
    let chained = |s: usize| req.params.chain_short && s + 1 < reference;
    for s in (0..n).rev().filter(|&s| chained(s)) {
        alignment[s] = align::compose(&alignment[s], &alignment[s + 1]);
    }
    Ok(Loaded {
        bracket,
        alignment: complete.then_some(alignment),
        checks: complete.then_some(checks),
        reference,
        decode_ms,
        align_ms,
    })
}

struct Flags {
    /// Per frame (sorted order), whether its estimate was spawned (the reference's: never).
    spawned: Vec<bool>,
    decodes_left: usize,
    last_decode: Option<Instant>,
}

/// The graph's inputs and results, shared by its jobs.
struct Ctx<'x> {
    paths: &'x [PathBuf],
    /// Per file, its bytes until its decode takes them (so that they do not outlive it).
    bytes: Vec<Mutex<Option<Vec<u8>>>>,
    limits: &'x Limits,
    /// Sorted position -> file index.
    order: &'x [usize],
    /// The decode jobs take the frames (sorted positions) in this order.
    priority: Vec<usize>,
    next_decode: AtomicUsize,
    reference: usize,
    chain_short: bool,
    params: &'x AlignParams,
    cancel: &'x Cancel,
    /// Per sorted position.
    decoded: Vec<OnceLock<Result<Codes>>>,
    prepared: OnceLock<Result<align::Reference>>,
    estimates: Vec<OnceLock<Result<align::Estimate>>>,
    flags: Mutex<Flags>,
}

impl Ctx<'_> {
    /// Sorted position `s` is estimated against its next longer frame (as reconstruct).
    fn chained(&self, s: usize) -> bool {
        self.chain_short && s + 1 < self.reference
    }

    fn codes(&self, s: usize) -> Option<&Codes> {
        match self.decoded[s].get() {
            Some(Ok(c)) => Some(c),
            _ => None,
        }
    }

    /// The estimates whose inputs are ready and that were not spawned yet (marked spawned).
    fn take_ready(&self) -> Vec<usize> {
        let mut f = self.flags.lock().expect("overlap flags");
        let have_ref = matches!(self.prepared.get(), Some(Ok(_)));
        (0..self.decoded.len())
            .filter(|&s| {
                let ready = !f.spawned[s]
                    && self.codes(s).is_some()
                    && if self.chained(s) {
                        self.codes(s + 1).is_some()
                    } else {
                        have_ref
                    };
                if ready {
                    f.spawned[s] = true;
                }
                ready
            })
            .collect()
    }
}

fn spawn_ready<'s, 'x: 's>(cx: &'s Ctx<'x>, sc: &rayon::Scope<'s>) {
    for s in cx.take_ready() {
        sc.spawn(move |_| estimate_job(cx, s));
    }
}

/// Decodes the next frame in priority order, then spawns what it made ready.
fn decode_job<'s, 'x: 's>(cx: &'s Ctx<'x>, sc: &rayon::Scope<'s>) {
    let k = cx.next_decode.fetch_add(1, Ordering::Relaxed);
    let s = cx.priority[k];
    let i = cx.order[s];
    let bytes = cx.bytes[i]
        .lock()
        .expect("overlap bytes")
        .take()
        .expect("each file is decoded once");
    let c = decode::decode_compact(&cx.paths[i], &bytes, cx.limits);
    drop(bytes);
    let _ = cx.decoded[s].set(c);
    {
        let mut f = cx.flags.lock().expect("overlap flags");
        f.decodes_left -= 1;
        if f.decodes_left == 0 {
            f.last_decode = Some(Instant::now());
        }
    }
    if s == cx.reference && cx.codes(s).is_some() {
        sc.spawn(move |sc| prepare_job(cx, sc));
    }
    spawn_ready(cx, sc);
}

/// Prepares the reference (as reconstruct), then spawns the estimates waiting for it.
fn prepare_job<'s, 'x: 's>(cx: &'s Ctx<'x>, sc: &rayon::Scope<'s>) {
    let r = match cx.codes(cx.reference) {
        _ if cx.cancel.is_cancelled() => Err(Error::Cancelled),
        Some(c) => align::Reference::from_plane(c.guide(), cx.params),
        None => Err(Error::Cancelled),
    };
    let _ = cx.prepared.set(r);
    spawn_ready(cx, sc);
}

/// Frame `s`'s motion, as reconstruct estimates it.
fn estimate_job(cx: &Ctx<'_>, s: usize) {
    let e = match (cx.codes(s), cx.prepared.get()) {
        _ if cx.cancel.is_cancelled() => Err(Error::Cancelled),
        (Some(c), _) if cx.chained(s) => match cx.codes(s + 1) {
            Some(next) => align::Reference::from_plane(next.guide(), cx.params)
                .and_then(|r| r.estimate_codes_checked(c)),
            None => Err(Error::Cancelled),
        },
        (Some(c), Some(Ok(r))) => r.estimate_codes_checked(c),
        _ => Err(Error::Cancelled),
    };
    let _ = cx.estimates[s].set(e);
}
