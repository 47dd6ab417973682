//! Frames, curves and the dev evaluation brackets' static cases for the response and merge
//! tests (and the `measure` example's `response-*`).
#![allow(dead_code)]
#![allow(clippy::needless_range_loop)]

use sharphdr::{Image, Plane};
use std::path::{Path, PathBuf};

pub fn all_valid(n: usize, w: usize, h: usize) -> Vec<Plane<u8>> {
    (0..n).map(|_| Plane::filled(w, h, 1u8)).collect()
}

/// Decodes an 8-bit or 16-bit PNG into code planes in [0, 255].
pub fn load_png(path: &Path) -> Image {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let rgb = img.to_rgb16();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let mut planes: Vec<Plane<f32>> = (0..3).map(|_| Plane::new(w, h)).collect();
    for (i, px) in rgb.pixels().enumerate() {
        for c in 0..3 {
            planes[c].data_mut()[i] = px.0[c] as f32 * (255.0 / 65535.0);
        }
    }
    Image::from_planes(planes)
}

pub fn parse_time(s: &str) -> f64 {
    let s = s.trim();
    match s.split_once('/') {
        Some((a, b)) => a.parse::<f64>().unwrap() / b.parse::<f64>().unwrap(),
        None => s.parse().unwrap(),
    }
}

/// `../shared/eval/score.py` `curve_error` for a natural-log curve `g`: RMSE in stops over
/// codes 8..247 against the true inverse of `f` (sampled over linspace(0, 1, len)), after
/// removing the mean difference (the unknown scale).
pub fn curve_rmse_stops(g: &[f64; 256], f: &[f64]) -> f64 {
    let n = f.len();
    let mut fz = f.to_vec();
    for i in 1..n {
        fz[i] = fz[i].max(fz[i - 1]);
    }
    let xs: Vec<f64> = (0..n).map(|i| i as f64 / (n - 1) as f64).collect();
    let interp = |v: f64| -> f64 {
        // np.interp(v, fz, xs): first index with fz >= v
        if v <= fz[0] {
            return xs[0];
        }
        if v >= fz[n - 1] {
            return xs[n - 1];
        }
        let k = fz.partition_point(|&a| a < v);
        let (a0, a1) = (fz[k - 1], fz[k]);
        if a1 == a0 {
            return xs[k];
        }
        xs[k - 1] + (xs[k] - xs[k - 1]) * (v - a0) / (a1 - a0)
    };
    let d: Vec<f64> = (8..248)
        .map(|z| {
            let t = interp(z as f64 / 255.0).max(1e-9).log2();
            g[z] / std::f64::consts::LN_2 - t
        })
        .collect();
    let m = d.iter().sum::<f64>() / d.len() as f64;
    (d.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / d.len() as f64).sqrt()
}

pub struct Case {
    pub name: String,
    pub frames: Vec<Image>,
    pub ts: Vec<f64>,
    pub truth_curve: Vec<f64>,
    pub dir: PathBuf,
}

/// The `*-static5` cases of the dev evaluation brackets in `dir`, sorted by name.
pub fn static5_cases(dir: &Path) -> Vec<Case> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut dirs: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().ends_with("-static5"))
        .collect();
    dirs.sort();
    dirs.into_iter()
        .map(|dir| {
            let ts: Vec<f64> = std::fs::read_to_string(dir.join("times.txt"))
                .unwrap()
                .trim()
                .split(',')
                .map(parse_time)
                .collect();
            let frames = (0..ts.len())
                .map(|i| load_png(&dir.join(format!("frame{i}.png"))))
                .collect();
            let truth: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap())
                    .unwrap();
            let truth_curve = truth["curve_samples"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            Case {
                name: dir.file_name().unwrap().to_string_lossy().into_owned(),
                frames,
                ts,
                truth_curve,
                dir,
            }
        })
        .collect()
}
