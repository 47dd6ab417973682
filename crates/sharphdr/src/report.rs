//! The JSON report of a merge (the command line's `--report`, the Python package's
//! `Result.report`): the frames, the alignment in the crate's [`crate::Transform`]
//! convention, each motion's check, per-stage milliseconds, warnings and the deblurring's
//! outcome. One builder, so every front end writes the same keys.
use crate::pipeline::{Params, Reconstruction};
use crate::Bracket;
use serde_json::{json, Map, Value};
use std::path::Path;

/// The report's `"frames"`: per frame, in the bracket's order (short to long exposure), its
/// file (or in-memory name), index into the caller's inputs, exposure time (seconds), relative
/// exposure, where the time came from and bit depth. Taken before [`crate::reconstruct`]
/// consumes the bracket.
pub fn frames(bracket: &Bracket) -> Vec<Value> {
    bracket
        .frames()
        .iter()
        .map(|f| {
            json!({
                "file": f.path.display().to_string(),
                "index": f.index,
                "time": f.time.0,
                "exposure": f.exposure,
                "time_source": f.time_source,
                "bit_depth": f.bit_depth,
                // the EXIF orientation the frame was turned upright by (1: none)
                "orientation": f.orientation(),
            })
        })
        .collect()
}

/// What the report says beyond the reconstruction and its parameters.
#[derive(Clone, Debug, Default)]
pub struct Context<'a> {
    /// The HDR file written (`"output"`; null where none was).
    pub output: Option<&'a Path>,
    /// The file the given kernels came from (`"deblur"."kernels_in"`; null where none).
    pub kernels_in: Option<&'a Path>,
    /// Milliseconds per stage, in order (`"milliseconds"`; the reconstruction's own
    /// timings go between what the front end measured before and after).
    pub milliseconds: Map<String, Value>,
}

/// The report of `rec`, made with `params`, of a bracket whose [`frames`] are `frames`.
pub fn report(frames: Vec<Value>, rec: &Reconstruction, params: &Params, ctx: Context) -> Value {
    json!({
        "software": format!("sharphdr {}", env!("CARGO_PKG_VERSION")),
        "output": ctx.output.map(|p| p.display().to_string()),
        "reference": rec.reference,
        "frames": frames,
        "alignment": rec.alignment,
        // the frames (sorted order) left out of the merge: no motion aligns them
        "excluded": rec.excluded,
        // per frame: which candidate motion won and against what (null: the reference,
        // given motions, no alignment)
        "alignment_checks": rec.alignment_checks.iter().enumerate().map(|(i, c)| c.map(|c| {
            let chained = params.align.chain_short && i + 1 < rec.reference;
            json!({
                "candidate": c.candidate.name(),
                "against": if chained { i + 1 } else { rec.reference },
                "score": c.score,
                "identity_score": c.identity_score,
                "z": c.z,
                "confidence": c.confidence,
                "usable": c.usable,
                "tiles": c.tiles,
                "verified": c.tiles >= crate::align::verify::MIN_TILES,
                "null_z": c.null_z,
                "aligned": c.aligned(),
            })
        })).collect::<Vec<_>>(),
        "milliseconds": ctx.milliseconds,
        "warnings": rec.warnings,
        "deblur": match &params.deblur {
            None => Value::Null,
            Some(d) => json!({
                "method": format!("{:?}", d.method).to_lowercase(),
                // given kernels keep their own size
                "kernel_size": if params.kernels_in.is_some() {
                    rec.kernels.iter().map(|k| k.size()).max().unwrap_or(d.kernel_size)
                } else {
                    d.kernel_size
                },
                "iterations": rec.iterations,
                "low_frequency_change_stops": rec.deblur_check.map(|c| c.0),
                "rejected": rec.deblur_check.map(|c| c.1),
                "response_change_stops": rec.response_change,
                "crop_low_frequency_change_stops": rec.crop_low_frequency_change,
                "kernel_centroids": rec.kernels.iter().map(|k| k.centroid()).collect::<Vec<_>>(),
                "kernels_in": ctx.kernels_in.map(|p| p.display().to_string()),
            }),
        },
    })
}
