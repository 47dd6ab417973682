//! Camera response recovery (Debevec & Malik 1997): per channel, g over 256 codes.

pub mod debevec1997;
pub mod sampling;
pub mod weights;

use crate::error::Result;
use crate::image::{Image, Plane};

/// The inverse camera response per channel: `g[c][z]` is the natural log of the relative
/// exposure that produces code z in channel c. Monotonic non-decreasing; green (or the only
/// channel) at code 128 is 0; red and blue are balanced against green.
#[derive(Clone, Debug, PartialEq)]
pub struct ResponseCurve {
    pub g: Vec<[f64; 256]>,
}

impl ResponseCurve {
    /// A linear response: exposure proportional to the code (code 0 treated as 0.5).
    pub fn linear(n_channels: usize) -> Self {
        let mut t = [0.0; 256];
        for (z, v) in t.iter_mut().enumerate() {
            *v = ((z as f64).max(0.5) / 128.0).ln();
        }
        ResponseCurve {
            g: vec![t; n_channels],
        }
    }
    pub fn n_channels(&self) -> usize {
        self.g.len()
    }
    /// Linear relative exposure for a (possibly fractional) code in channel `c`, interpolating
    /// g linearly between codes.
    #[inline]
    pub fn exposure(&self, c: usize, code: f32) -> f32 {
        let z = code.clamp(0.0, 255.0);
        let i = (z as usize).min(254);
        let f = (z - i as f32) as f64;
        let t = &self.g[c];
        (t[i] * (1.0 - f) + t[i + 1] * f).exp() as f32
    }
}

/// Parameters of [`recover`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ResponseParams {
    /// Smoothness weight lambda on g'' (Debevec's lambda), relative to the data term.
    pub smoothness: f64,
    /// Number of sample pixels.
    pub samples: usize,
    /// Seed for the sample choice.
    pub seed: u64,
}

impl Default for ResponseParams {
    fn default() -> Self {
        ResponseParams {
            smoothness: 50.0,
            samples: 1000,
            seed: 0,
        }
    }
}

/// Recovers g from aligned frames (codes in `[0, 255]`, short to long), their validity masks
/// and relative exposures; `reference` is the frame whose edges decide the flat regions.
pub fn recover(
    frames: &[Image],
    valid: &[Plane<u8>],
    exposures: &[f64],
    reference: usize,
    params: &ResponseParams,
) -> Result<ResponseCurve> {
    let _ = (frames, valid, exposures, reference, params);
    todo!("response helper")
}

impl ResponseCurve {
    /// The CSV form: header `code,red,green,blue`, 256 rows, each value the linear relative
    /// exposure that produces that code (green at code 128 = 1). Grey curves repeat the one
    /// channel three times.
    pub fn to_csv(&self) -> String {
        let mut s = String::from("code,red,green,blue\n");
        for z in 0..256 {
            let v: Vec<f64> = (0..3)
                .map(|c| self.g[c.min(self.g.len() - 1)][z].exp())
                .collect();
            s.push_str(&format!("{z},{:.9e},{:.9e},{:.9e}\n", v[0], v[1], v[2]));
        }
        s
    }

    /// Parses the CSV form written by [`ResponseCurve::to_csv`] (header `code,red,green,blue`,
    /// 256 rows, positive non-decreasing values). `n_channels` 1 takes the green column.
    /// `path` names the file in errors.
    pub fn from_csv(text: &str, path: &std::path::Path, n_channels: usize) -> Result<Self> {
        use crate::error::Error;
        let bad = |msg: String| Error::input(path, msg);
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let header = lines.next().ok_or_else(|| {
            bad("empty file; expected a CSV with header code,red,green,blue".into())
        })?;
        let cols: Vec<String> = header.split(',').map(|c| c.trim().to_lowercase()).collect();
        if cols != ["code", "red", "green", "blue"] {
            return Err(bad(format!(
                "header is {header:?}; expected code,red,green,blue"
            )));
        }
        let mut g = vec![[f64::NAN; 256]; 3];
        let mut seen = [false; 256];
        for (k, line) in lines.enumerate() {
            let row = k + 2;
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            if f.len() != 4 {
                return Err(bad(format!(
                    "line {row}: expected 4 fields, got {}",
                    f.len()
                )));
            }
            let z: usize = f[0]
                .parse()
                .ok()
                .filter(|&z: &usize| z < 256)
                .ok_or_else(|| {
                    bad(format!(
                        "line {row}: code {:?} is not an integer 0..255",
                        f[0]
                    ))
                })?;
            if seen[z] {
                return Err(bad(format!("line {row}: code {z} appears twice")));
            }
            seen[z] = true;
            for c in 0..3 {
                let v: f64 = f[c + 1].parse().map_err(|_| {
                    bad(format!("line {row}: value {:?} is not a number", f[c + 1]))
                })?;
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(format!(
                        "line {row}: value {v} must be a positive finite exposure"
                    )));
                }
                g[c][z] = v.ln();
            }
        }
        if let Some(z) = seen.iter().position(|s| !s) {
            return Err(bad(format!(
                "code {z} is missing; expected 256 rows, codes 0..255"
            )));
        }
        for (c, t) in g.iter().enumerate() {
            if let Some(z) = (1..256).find(|&z| t[z] < t[z - 1] - 1e-12) {
                return Err(bad(format!(
                    "column {} decreases at code {z}; a response must be non-decreasing",
                    ["red", "green", "blue"][c]
                )));
            }
        }
        // fix the scale: green at code 128 = 1
        let s = g[1][128];
        for t in g.iter_mut() {
            for v in t.iter_mut() {
                *v -= s;
            }
        }
        let g = if n_channels == 1 { vec![g[1]] } else { g };
        Ok(ResponseCurve { g })
    }
}
