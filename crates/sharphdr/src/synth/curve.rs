//! Camera response curves of the simulation: DoRF curves, sRGB, gamma, or a response CSV
//! ([`Curve`]), and numpy's `interp` they are sampled with.

use crate::error::{Error, Result};
use std::path::Path;

/// How a curve maps normalised exposure to normalised brightness.
#[derive(Clone, Debug, PartialEq)]
pub enum CurveKind {
    /// Piecewise linear through `(x[j], y[j])` (numpy `interp`), one table for all channels
    /// (the DoRF curves).
    Table1 { x: Vec<f64>, y: Vec<f64> },
    /// Piecewise linear per channel (R, G, B): `(x[c][j], y[c][j])`.
    Table3 { x: [Vec<f64>; 3], y: [Vec<f64>; 3] },
    /// The sRGB opto-electronic transfer function.
    Srgb,
    /// `v^(1 / gamma)`.
    Gamma(f64),
}

/// A camera response `f: [0, 1] -> [0, 1]` (normalised exposure to normalised brightness,
/// code = 255 f), with the name and description written to `truth.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct Curve {
    /// Short name in `forward.py`'s spelling: `dorf50`, `srgb`, `gamma2.2`, or a file name.
    pub name: String,
    /// Human description (`DoRF curve 50`, `sRGB OETF`, `gamma 2.2`, ...).
    pub desc: String,
    /// The mapping.
    pub kind: CurveKind,
}

/// `numpy.interp(x, xp, fp)` exactly (xp non-decreasing; constant beyond the ends).
pub fn np_interp(x: f64, xp: &[f64], fp: &[f64]) -> f64 {
    let n = xp.len();
    if x.is_nan() {
        return x;
    }
    if x >= xp[n - 1] {
        return fp[n - 1];
    }
    if x < xp[0] {
        return fp[0];
    }
    // last j with xp[j] <= x (numpy's binary_search_with_guess)
    let j = xp.partition_point(|&v| v <= x) - 1;
    if xp[j] == x {
        return fp[j];
    }
    let slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
    let r = slope * (x - xp[j]) + fp[j];
    if r.is_nan() {
        let r2 = slope * (x - xp[j + 1]) + fp[j + 1];
        if r2.is_nan() && fp[j] == fp[j + 1] {
            return fp[j];
        }
        return r2;
    }
    r
}

pub(crate) fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

pub(crate) fn parse_numbers(text: &str, path: &Path) -> Result<Vec<Vec<f64>>> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let mut row = Vec::new();
        for tok in line.split(|c: char| c.is_whitespace() || c == ',') {
            if tok.is_empty() {
                continue;
            }
            let v: f64 = tok.parse().map_err(|_| {
                Error::input(
                    path,
                    format!(
                        "line {}: {tok:?} is not a number; expected a numeric matrix",
                        i + 1
                    ),
                )
            })?;
            if !v.is_finite() {
                return Err(Error::input(
                    path,
                    format!("line {}: {tok:?} is not finite", i + 1),
                ));
            }
            row.push(v);
        }
        rows.push(row);
    }
    Ok(rows)
}

impl Curve {
    /// DoRF curve `k` (0..=200): row k of `brightness` (`dorf_201_brightness.txt`, 201 rows of
    /// 1024 values) over the axis in `axis` (`dorf_201_irradiance_axis.txt`, 1024 values).
    pub fn dorf(k: usize, brightness: &Path, axis: &Path) -> Result<Curve> {
        let x: Vec<f64> = parse_numbers(&read_text(axis)?, axis)?
            .into_iter()
            .flatten()
            .collect();
        if x.len() < 2 || x.windows(2).any(|w| w[1] < w[0]) {
            return Err(Error::input(
                axis,
                format!(
                    "expected a non-decreasing irradiance axis, got {} values",
                    x.len()
                ),
            ));
        }
        let rows = parse_numbers(&read_text(brightness)?, brightness)?;
        if k >= rows.len() {
            return Err(Error::InvalidParameter(format!(
                "DoRF curve {k} does not exist; {} has curves 0..={}",
                brightness.display(),
                rows.len().saturating_sub(1)
            )));
        }
        let y = rows[k].clone();
        if y.len() != x.len() {
            return Err(Error::input(
                brightness,
                format!(
                    "row {k} has {} values; expected {} (the axis)",
                    y.len(),
                    x.len()
                ),
            ));
        }
        Ok(Curve {
            name: format!("dorf{k}"),
            desc: format!("DoRF curve {k}"),
            kind: CurveKind::Table1 { x, y },
        })
    }

    /// The sRGB OETF.
    pub fn srgb() -> Curve {
        Curve {
            name: "srgb".into(),
            desc: "sRGB OETF".into(),
            kind: CurveKind::Srgb,
        }
    }

    /// `v^(1/g)`; `g` in (0, 100].
    pub fn gamma(g: f64) -> Result<Curve> {
        if !(g > 0.0 && g <= 100.0) {
            return Err(Error::InvalidParameter(format!(
                "gamma {g} is out of range; expected 0 < gamma <= 100"
            )));
        }
        Ok(Curve {
            name: format!("gamma{g}"),
            desc: format!("gamma {g}"),
            kind: CurveKind::Gamma(g),
        })
    }

    /// A response in sharphdr's CSV form (header `code,red,green,blue`, 256 rows, each value the
    /// linear relative exposure that produces that code), inverted to `f` per channel: the
    /// exposure axis is normalised by green's exposure at code 255, so that full scale (1)
    /// gives green code 255.
    pub fn from_csv(path: &Path) -> Result<Curve> {
        let text = read_text(path)?;
        let rc = crate::response::ResponseCurve::from_csv(&text, path, 3)?;
        let top = rc.g[1][255].exp();
        let mut xs: [Vec<f64>; 3] = Default::default();
        let mut ys: [Vec<f64>; 3] = Default::default();
        for c in 0..3 {
            let mut x = Vec::with_capacity(257);
            let mut y = Vec::with_capacity(257);
            x.push(0.0);
            y.push(0.0);
            for z in 0..256 {
                let e = rc.g[c][z].exp() / top;
                if !(e.is_finite() && e >= 0.0) {
                    return Err(Error::input(
                        path,
                        format!("code {z}: exposure not positive"),
                    ));
                }
                x.push(e.max(*x.last().unwrap()));
                y.push(z as f64 / 255.0);
            }
            xs[c] = x;
            ys[c] = y;
        }
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "response.csv".into());
        Ok(Curve {
            desc: format!("table {name}"),
            name,
            kind: CurveKind::Table3 { x: xs, y: ys },
        })
    }

    /// `f(v)` for channel `c` (0 R, 1 G, 2 B); `v` is clipped to `[0, 1]` first.
    #[inline]
    pub fn apply(&self, c: usize, v: f64) -> f64 {
        let v = v.clamp(0.0, 1.0);
        match &self.kind {
            CurveKind::Table1 { x, y } => np_interp(v, x, y),
            CurveKind::Table3 { x, y } => np_interp(v, &x[c.min(2)], &y[c.min(2)]),
            CurveKind::Srgb => {
                if v <= 0.0031308 {
                    12.92 * v
                } else {
                    1.055 * v.powf(1.0 / 2.4) - 0.055
                }
            }
            CurveKind::Gamma(g) => v.powf(1.0 / g),
        }
    }

    /// The green channel's curve at `linspace(0, 1, n)`.
    pub fn samples(&self, n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| self.apply(1, i as f64 / (n - 1).max(1) as f64))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn np_interp_matches_numpy_semantics() {
        let xp = [0.0, 1.0, 1.0, 2.0];
        let fp = [0.0, 1.0, 3.0, 4.0];
        // exact hit on a duplicate takes the last of the run, like numpy
        assert_eq!(np_interp(1.0, &xp, &fp), 3.0);
        assert_eq!(np_interp(0.5, &xp, &fp), 0.5);
        assert_eq!(np_interp(1.5, &xp, &fp), 3.5);
        assert_eq!(np_interp(-1.0, &xp, &fp), 0.0);
        assert_eq!(np_interp(9.0, &xp, &fp), 4.0);
    }
}
