//! Weighted, noise-aware merge of aligned frames into radiance, with no holes.
use crate::error::Result;
use crate::image::{Image, Plane};
use crate::response::ResponseCurve;

/// The merged radiance and, per pixel, the index of the frame it trusted most.
#[derive(Clone, Debug)]
pub struct MergeOutput {
    pub radiance: Image,
    pub trusted: Plane<u8>,
}

/// Merges aligned frames (codes, short to long exposure) with validity masks.
pub fn merge(
    frames: &[Image],
    valid: &[Plane<u8>],
    exposures: &[f64],
    curve: &ResponseCurve,
) -> Result<MergeOutput> {
    let _ = (frames, valid, exposures, curve);
    todo!("response helper")
}
