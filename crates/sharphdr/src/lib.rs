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
//!
//! ## Example
//! A tripod bracket of three exposures, simulated in memory from a small HDR scene (four
//! decades), merged with the classic method (no deblurring, to keep it quick) and scored
//! against the truth. [`Params::default`] is what the command line does by default (with
//! the joint deblurring, [`Preset::Balanced`]); `examples/` has a merge of the shipped sample,
//! a deconvolution with given kernels and a simulation scored end to end.
//!
//! ```
//! use sharphdr::image::Codes;
//! use sharphdr::score::{self, ScoreParams};
//! use sharphdr::synth::{self, SimParams};
//! use sharphdr::{Bracket, Frame, Image, Params, Plane, Seconds};
//!
//! // the scene: a horizontal ramp over four decades of radiance with some texture
//! let (w, h) = (96, 64);
//! let scene = Image::from_planes(
//!     [0.9f32, 1.0, 0.8]
//!         .iter()
//!         .map(|&k| {
//!             Plane::from_fn(w, h, |x, y| {
//!                 let ramp = 10f32.powf(4.0 * x as f32 / w as f32 - 2.0);
//!                 k * ramp * (1.0 + 0.3 * ((x as f32 * 0.7).sin() * (y as f32 * 0.5).cos()))
//!             })
//!         })
//!         .collect(),
//! );
//! // three frames two stops apart, sRGB response with sensor noise, no motion, no blur
//! let sim = synth::simulate(
//!     &scene,
//!     &SimParams {
//!         frames: 3,
//!         stops: 2.0,
//!         max_shift_px: 0.0,
//!         max_theta_deg: 0.0,
//!         ..SimParams::default()
//!     },
//! )?;
//! let frames = sim
//!     .frames
//!     .iter()
//!     .enumerate()
//!     .map(|(i, f)| {
//!         let codes = Codes::from_image(&f.to_image(sim.width, sim.height), 8);
//!         Frame::from_codes(format!("frame{i}"), i, codes, Seconds(f.time))
//!     })
//!     .collect();
//! let bracket = Bracket::new(frames)?;
//!
//! let params = Params {
//!     no_align: true,
//!     deblur: None,
//!     ..Params::default()
//! };
//! let rec = sharphdr::reconstruct(bracket, &params, &mut |_event| {})?;
//! assert_eq!((rec.radiance.width(), rec.radiance.height()), (w, h));
//!
//! // a small image: a narrower crop than the default 40 px margin
//! let scoring = ScoreParams {
//!     margin: Some(8),
//!     ..ScoreParams::default()
//! };
//! let s = score::score(&rec.radiance, &sim.gt, &scoring)?;
//! assert!(s.log2_rmse < 0.5, "log2 RMSE {} stops", s.log2_rmse);
//! # Ok::<(), sharphdr::Error>(())
//! ```

pub mod align;
pub mod bracket;
pub mod deblur;
pub mod error;
pub mod fft;
pub mod highlight;
pub mod image;
pub mod io;
pub mod merge;
pub mod pipeline;
pub mod preset;
pub mod progress;
pub mod report;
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
