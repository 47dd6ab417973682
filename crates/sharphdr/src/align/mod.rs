//! Alignment (paper 3.1, Ward 2003): median-threshold bitmaps on a pyramid, integer shift plus
//! in-plane rotation searched coarse to fine, refined to sub-pixel; one bilinear warp per frame
//! with a validity mask.

pub mod mtb;
pub mod rigid;

use crate::error::Result;
use crate::image::Plane;

pub use rigid::warp;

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
}

impl Default for AlignParams {
    fn default() -> Self {
        AlignParams {
            max_shift_px: 96,
            max_rotation_deg: 3.5,
            subpixel: true,
        }
    }
}

/// Estimates the motion of `moving` against `reference`, both grey code planes in `[0, 255]`
/// of the same size.
pub fn estimate(
    reference: &Plane<f32>,
    moving: &Plane<f32>,
    params: &AlignParams,
) -> Result<Transform> {
    let _ = (reference, moving, params);
    todo!("align helper")
}
