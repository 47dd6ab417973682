//! `truth.json`: what [`simulate`](super::simulate) did to each frame ([`Truth`], [`FrameTruth`]).

use super::curve::read_text;
use crate::align::Transform;
use crate::error::{Error, Result};
use std::path::Path;

/// The truth about one simulated frame (`truth.json`'s `frames[i]`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameTruth {
    /// File name of the frame (set by the writer; empty from [`simulate`]).
    #[serde(default)]
    pub file: String,
    /// Exposure time, seconds.
    pub time: f64,
    /// Shift x, pixels ([`Transform`] convention).
    pub dx: f64,
    /// Shift y, pixels.
    pub dy: f64,
    /// Rotation, degrees.
    pub theta_deg: f64,
    /// The blur kernel, rows of values (sums to 1).
    #[serde(default)]
    pub kernel: Vec<Vec<f64>>,
}

impl FrameTruth {
    /// The frame's motion.
    pub fn transform(&self) -> Transform {
        Transform {
            dx: self.dx,
            dy: self.dy,
            theta_deg: self.theta_deg,
        }
    }
}

/// Everything known about a simulated bracket; serialises to forward.py's `truth.json` keys.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Truth {
    /// File name of the ground truth radiance (`gt.exr`).
    #[serde(default)]
    pub gt: String,
    /// File name of the source HDR image.
    #[serde(default)]
    pub source: String,
    /// Curve name ([`Curve::name`]).
    #[serde(default)]
    pub curve: String,
    /// Curve description.
    #[serde(default)]
    pub curve_desc: String,
    /// Index of the reference frame.
    pub reference: usize,
    /// Per frame truth, short to long exposure.
    pub frames: Vec<FrameTruth>,
    /// Whether sensor noise was added.
    #[serde(default)]
    pub noise: bool,
    /// The (green) response at `linspace(0, 1, 1024)`.
    pub curve_samples: Vec<f64>,
    /// Seed.
    #[serde(default)]
    pub seed: u64,
    /// `[width, height]` of the frames.
    #[serde(default)]
    pub size: [usize; 2],
}

impl Truth {
    /// Parses a `truth.json` (ours or forward.py's); `path` names the file in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Truth> {
        let t: Truth = serde_json::from_str(text)
            .map_err(|e| Error::input(path, format!("not a truth.json: {e}")))?;
        if t.frames.is_empty() || t.curve_samples.len() < 2 {
            return Err(Error::input(
                path,
                "truth.json needs frames and curve_samples (at least 2)",
            ));
        }
        if t.frames
            .iter()
            .any(|f| !f.time.is_finite() || f.time <= 0.0)
        {
            return Err(Error::input(path, "every frame's time must be positive"));
        }
        Ok(t)
    }

    /// Reads and parses a `truth.json`.
    pub fn read(path: &Path) -> Result<Truth> {
        Truth::from_json(&read_text(path)?, path)
    }

    /// The true response samples alone (`curve_samples`, at least two numbers) from a
    /// `truth.json` that may hold nothing else (what the CLI's `--truth` plot needs).
    pub fn read_curve_samples(path: &Path) -> Result<Vec<f64>> {
        let text = read_text(path)?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| Error::input(path, format!("not JSON: {e}")))?;
        let samples = v
            .get("curve_samples")
            .and_then(|s| s.as_array())
            .ok_or_else(|| {
                Error::input(
                    path,
                    "expected a \"curve_samples\" array (simulate's truth.json)",
                )
            })?;
        let f: Option<Vec<f64>> = samples.iter().map(|x| x.as_f64()).collect();
        match f {
            Some(f) if f.len() >= 2 => Ok(f),
            _ => Err(Error::input(
                path,
                "\"curve_samples\" must hold at least two numbers",
            )),
        }
    }
}
