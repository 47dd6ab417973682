//! Rigid transforms and warping.
use super::Transform;
use crate::image::{Image, Plane};

/// Resamples `img` (a frame) into the reference geometry: output pixel p takes the frame's
/// value at `A (p - c) + c + (dx, dy)`. Returns the warped image and a validity mask (1 where
/// the sample came from inside the frame, 0 elsewhere; such pixels hold 0).
pub fn warp(img: &Image, t: &Transform) -> (Image, Plane<u8>) {
    let _ = (img, t);
    todo!("align helper")
}
