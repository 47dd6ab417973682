//! # sharphdr
//!
//! Sharp high-dynamic-range images from hand-held exposure brackets: alignment (median
//! threshold bitmaps, shift + rotation), camera response recovery (Debevec & Malik 1997),
//! weighted merging, and the joint estimation of blur kernels, sharp radiance and response of
//! Lu, Huang, Wu, Cheng & Chuang (CVPR 2009).
//!
//! The library never prints and never exits; progress comes out through a callback
//! ([`progress::Event`]). Images are `f32` ([`image::Image`], planar); least-squares systems
//! and reductions are `f64`.
//!
//! ## Conventions
//! - Pixel (x, y): x right, y down; centres at integer coordinates; image centre
//!   `c = ((w - 1) / 2, (h - 1) / 2)`.
//! - Alignment ([`align::Transform`]): a scene point at pixel p of the reference appears in
//!   frame i at `A (p - c) + c + (dx, dy)`, `A = [[cos t, sin t], [-sin t, cos t]]`
//!   (OpenCV's `getRotationMatrix2D` convention).
//! - Codes: decoded frames hold the decoder's own 8- or 16-bit samples ([`image::Codes`]),
//!   read by the stages as code values in `[0, 255]` in `f32` (16-bit input divided by 257,
//!   keeping its precision as fractions).
//! - Response: `g(z)` is the natural log of the relative exposure that produces code z; green
//!   at code 128 is 0 (exposure 1).
//! - Radiance: `E = exp(g(Z)) / exposure`, scene-referred, linear, up to the response scale.

pub mod align;
pub mod bracket;
pub mod deblur;
pub mod error;
pub mod fft;
pub mod image;
pub mod io;
pub mod merge;
pub mod pipeline;
pub mod preset;
pub mod progress;
pub mod response;
pub mod score;
pub mod synth;
pub mod tonemap;

pub use align::{AlignParams, Transform};
pub use bracket::{Bracket, ExifInfo, Frame, Seconds, TimeSource};
pub use error::{Error, Result};
pub use image::{Image, Plane};
pub use pipeline::{reconstruct, Params, Reconstruction};
pub use preset::Preset;
pub use progress::Event;
pub use response::{ResponseCurve, ResponseParams};
