//! The forward model of a hand-held bracket (tests, benches, `simulate`).
//!
//! Frame i of a bracket is rendered from a ground-truth radiance `E` (paper section 4, and
//! `../shared/eval/forward.py`, which this module follows step for step):
//!
//! `Z_i = Q(f((W_i(E) conv K_i) * t_i + n_i))`
//!
//! - `W_i`: rigid camera motion ([`Transform`]): a scene point at pixel p of the reference appears
//!   in frame i at `A (p - c) + c + (dx, dy)`; the frame is resampled from `E` at the inverse map
//!   with Catmull-Rom bicubic interpolation and reflect-101 borders.
//! - `K_i`: a blur kernel, applied as a true convolution (`scipy.signal.fftconvolve` "same"
//!   alignment: element `((h - 1) / 2, (w - 1) / 2)` is the origin) with reflect-101 borders,
//!   through real FFTs; the result is clamped at 0.
//! - `t_i = 2^(-9 + i * stops)` seconds; `E` is first scaled ("metered") so that the reference
//!   (middle) frame maps the log-average luminance to 0.18 of full scale.
//! - `n_i`: Poisson-Gaussian sensor noise in units of full scale: standard deviation
//!   `sqrt(clip(x, 0, 1) / 6000 + (0.4 / 255)^2)` (full well about 6000 e-).
//! - `f`: the camera response ([`Curve`]) on `[0, 1]`; `Q`: `round(255 f(clip(x, 0, 1)))`
//!   (round half to even, like numpy).
//!
//! Everything random comes from ChaCha8 streams of one seed: stream 0 the motion, stream
//! `1 + i` the noise of frame i, stream 1000 the shake kernels of [`shake_kernels`]; frames
//! are rendered in parallel with identical bits for any thread count.

mod curve;
mod kernels;
mod truth;
mod warp;

pub use crate::io::write::{write_frame, write_frame_oriented};
pub use curve::{np_interp, Curve, CurveKind};
pub use kernels::{
    centre_kernel, delta_kernel, kernel_centroid, load_kernel, normalise_kernel, shake_kernel,
    shake_kernels,
};
pub use truth::{FrameTruth, Truth};
pub use warp::resize_area;

use crate::align::Transform;
use crate::error::{Error, Result};
use crate::fft::real64::convolve_planes;
use crate::image::{Image, Plane};
use kernels::{is_delta, normal};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use warp::warp_plane;

/// Rec. 709 luminance weights (R, G, B).
pub const LUM: [f64; 3] = [0.2126, 0.7152, 0.0722];

/// Number of samples of the response written to [`Truth::curve_samples`].
pub const CURVE_SAMPLES: usize = 1024;

/// Parameters of [`simulate`].
#[derive(Clone, Debug)]
pub struct SimParams {
    /// Number of frames, 2..=32. Default 5.
    pub frames: usize,
    /// Exposure step between frames in stops, (0, 8]. Default 1. Frame i has
    /// `t_i = 2^(-9 + i * stops)` seconds.
    pub stops: f64,
    /// The camera response. Default sRGB (DoRF curves need their data files).
    pub curve: Curve,
    /// One kernel per frame (short to long exposure), or empty for no blur. Default empty.
    pub kernels: Vec<Plane<f64>>,
    /// Largest random shift per axis, pixels (uniform in `[-m, m]`), >= 0. Default 8.
    pub max_shift_px: f64,
    /// Largest random rotation, degrees (uniform in `[-m, m]`), >= 0. Default 0.5.
    pub max_theta_deg: f64,
    /// Explicit motion per frame, overriding the random one (length `frames`). Default `None`.
    pub motion: Option<Vec<Transform>>,
    /// Poisson-Gaussian sensor noise on. Default true.
    pub noise: bool,
    /// Seed of every random choice. Default 0.
    pub seed: u64,
    /// Downscale (area averaging) so that the longer side is at most this many pixels.
    /// Default `None` (full size).
    pub max_side: Option<usize>,
}

impl Default for SimParams {
    fn default() -> Self {
        SimParams {
            frames: 5,
            stops: 1.0,
            curve: Curve::srgb(),
            kernels: Vec::new(),
            max_shift_px: 8.0,
            max_theta_deg: 0.5,
            motion: None,
            noise: true,
            seed: 0,
            max_side: None,
        }
    }
}

/// One rendered frame.
#[derive(Clone, Debug)]
pub struct SimFrame {
    /// 8-bit codes, interleaved RGB, `width * height * 3` bytes.
    pub rgb: Vec<u8>,
    /// Exposure time, seconds.
    pub time: f64,
}

impl SimFrame {
    /// The codes as a planar [`Image`] of three channels with values in `[0, 255]` (the form
    /// of [`crate::bracket::Frame::codes`]).
    pub fn to_image(&self, width: usize, height: usize) -> Image {
        let planes = (0..3)
            .map(|c| {
                Plane::from_vec(
                    width,
                    height,
                    self.rgb
                        .iter()
                        .skip(c)
                        .step_by(3)
                        .map(|&v| v as f32)
                        .collect(),
                )
            })
            .collect();
        Image::from_planes(planes)
    }
}

/// A simulated bracket.
#[derive(Clone, Debug)]
pub struct Simulation {
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Frames, short to long exposure.
    pub frames: Vec<SimFrame>,
    /// Exposure times, seconds, one per frame.
    pub times: Vec<f64>,
    /// Ground-truth radiance in the reference frame's geometry, scaled as the frames saw it
    /// (frame i's sensor saw `gt * t_i` before blur, noise and the response).
    pub gt: Image,
    /// The truth (motion, kernels, curve samples, reference, seed, size).
    pub truth: Truth,
}

/// Replaces NaN, infinities and negative values by 0 (forward.py's `load_gt`).
pub fn sanitise_radiance(img: &mut Image) {
    for p in img.channels.iter_mut() {
        for v in p.data_mut() {
            if !v.is_finite() || *v < 0.0 {
                *v = 0.0;
            }
        }
    }
}

/// Renders a hand-held bracket from ground-truth radiance `gt` (RGB or grey; grey is
/// replicated to RGB). See the module documentation for the model.
pub fn simulate(gt: &Image, params: &SimParams) -> Result<Simulation> {
    let n = params.frames;
    if !(2..=32).contains(&n) {
        return Err(Error::InvalidParameter(format!(
            "frames = {n}; expected 2..=32"
        )));
    }
    if !(params.stops > 0.0 && params.stops <= 8.0) {
        return Err(Error::InvalidParameter(format!(
            "stops = {}; expected 0 < stops <= 8",
            params.stops
        )));
    }
    if !(0.0..=1e4).contains(&params.max_shift_px) || !(0.0..=180.0).contains(&params.max_theta_deg)
    {
        return Err(Error::InvalidParameter(format!(
            "motion = {},{}; expected 0 <= shift <= 10000 px and 0 <= theta <= 180 degrees",
            params.max_shift_px, params.max_theta_deg
        )));
    }
    if !params.kernels.is_empty() && params.kernels.len() != n {
        return Err(Error::InvalidParameter(format!(
            "{} kernels for {n} frames; expected one per frame",
            params.kernels.len()
        )));
    }
    if let Some(m) = &params.motion {
        if m.len() != n {
            return Err(Error::InvalidParameter(format!(
                "{} motions for {n} frames; expected one per frame",
                m.len()
            )));
        }
    }
    if gt.width() < 2 || gt.height() < 2 {
        return Err(Error::InvalidParameter(format!(
            "ground truth is {}x{}; expected at least 2x2",
            gt.width(),
            gt.height()
        )));
    }
    let mut e = if gt.n_channels() >= 3 {
        Image::from_planes(gt.channels[..3].to_vec())
    } else {
        Image::from_planes(vec![gt.channels[0].clone(); 3])
    };
    sanitise_radiance(&mut e);
    if let Some(ms) = params.max_side {
        let (w, h) = (e.width(), e.height());
        if ms < 2 {
            return Err(Error::InvalidParameter(format!(
                "max side {ms}; expected at least 2 px"
            )));
        }
        if w.max(h) > ms {
            let s = ms as f64 / w.max(h) as f64;
            let nw = ((w as f64 * s) as usize).max(1);
            let nh = ((h as f64 * s) as usize).max(1);
            e = resize_area(&e, nw, nh);
        }
    }
    let (w, h) = (e.width(), e.height());
    let reference = n / 2;
    let times: Vec<f64> = (0..n)
        .map(|i| 2f64.powf(-9.0 + i as f64 * params.stops))
        .collect();

    // metering: the reference frame maps the log-average luminance to 0.18 of full scale
    let lum: Vec<f64> = (0..w * h)
        .map(|i| {
            (0..3)
                .map(|c| LUM[c] * e.channels[c].data()[i] as f64)
                .sum()
        })
        .collect();
    let lmax = lum.iter().cloned().fold(0.0f64, f64::max);
    if lmax <= 0.0 {
        return Err(Error::Numerical(
            "ground truth is black everywhere; nothing to meter".into(),
        ));
    }
    let floor = 1e-6 * lmax;
    let logavg = (lum.iter().map(|&l| l.max(floor).ln()).sum::<f64>() / lum.len() as f64).exp();
    let scale = 0.18 / (logavg * times[reference]);
    let scaled: Vec<Vec<f64>> = e
        .channels
        .iter()
        .map(|p| p.data().iter().map(|&v| v as f64 * scale).collect())
        .collect();

    // motion
    let motion: Vec<Transform> = match &params.motion {
        Some(m) => m.clone(),
        None => {
            let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
            rng.set_stream(0);
            let uni = |rng: &mut ChaCha8Rng, m: f64| {
                if m > 0.0 {
                    rng.gen_range(-m..m)
                } else {
                    0.0
                }
            };
            (0..n)
                .map(|i| {
                    if i == reference {
                        Transform::default()
                    } else {
                        let dx = uni(&mut rng, params.max_shift_px);
                        let dy = uni(&mut rng, params.max_shift_px);
                        let th = uni(&mut rng, params.max_theta_deg);
                        Transform {
                            dx,
                            dy,
                            theta_deg: th,
                        }
                    }
                })
                .collect()
        }
    };
    let kernels: Vec<Plane<f64>> = if params.kernels.is_empty() {
        vec![delta_kernel(); n]
    } else {
        params.kernels.clone()
    };

    let curve = &params.curve;
    let frames: Vec<SimFrame> = (0..n)
        .into_par_iter()
        .map(|i| {
            let tr = motion[i];
            let warped: Vec<Vec<f64>> = if tr.dx == 0.0 && tr.dy == 0.0 && tr.theta_deg == 0.0 {
                scaled.clone()
            } else {
                scaled.iter().map(|p| warp_plane(p, w, h, &tr)).collect()
            };
            let blurred = if is_delta(&kernels[i]) {
                warped
            } else {
                let mut b = convolve_planes(&warped, w, h, &kernels[i]);
                for p in b.iter_mut() {
                    for v in p.iter_mut() {
                        *v = v.max(0.0);
                    }
                }
                b
            };
            let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
            rng.set_stream(1 + i as u64);
            let t = times[i];
            let mut rgb = vec![0u8; w * h * 3];
            for (px, out) in rgb.chunks_mut(3).enumerate() {
                for c in 0..3 {
                    let mut x = blurred[c][px] * t;
                    if params.noise {
                        let sd = (x.clamp(0.0, 1.0) / 6000.0 + (0.4f64 / 255.0).powi(2)).sqrt();
                        x += normal(&mut rng) * sd;
                    }
                    let z = (255.0 * curve.apply(c, x.clamp(0.0, 1.0))).round_ties_even();
                    out[c] = z.clamp(0.0, 255.0) as u8;
                }
            }
            SimFrame { rgb, time: t }
        })
        .collect();

    let gt_scaled = Image::from_planes(
        scaled
            .iter()
            .map(|p| Plane::from_vec(w, h, p.iter().map(|&v| v as f32).collect()))
            .collect(),
    );
    let truth = Truth {
        gt: String::new(),
        source: String::new(),
        curve: curve.name.clone(),
        curve_desc: curve.desc.clone(),
        reference,
        frames: (0..n)
            .map(|i| FrameTruth {
                file: String::new(),
                time: times[i],
                dx: motion[i].dx,
                dy: motion[i].dy,
                theta_deg: motion[i].theta_deg,
                kernel: (0..kernels[i].height())
                    .map(|y| kernels[i].row(y).to_vec())
                    .collect(),
            })
            .collect(),
        noise: params.noise,
        curve_samples: curve.samples(CURVE_SAMPLES),
        seed: params.seed,
        size: [w, h],
    };
    Ok(Simulation {
        width: w,
        height: h,
        frames,
        times,
        gt: gt_scaled,
        truth,
    })
}
