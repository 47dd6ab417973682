//! `response-static5 DEV` and `response-big CASE`: response and merge measurements.
#![allow(clippy::needless_range_loop)]
use crate::response_data::*;
use sharphdr::merge::{self, Weighting};
use sharphdr::response::{self, ResponseParams};
use sharphdr::Image;
use std::path::Path;

/// Prints curve RMSE and log radiance RMSE against gt.exr for parameter choices (`LAMBDAS`,
/// default 50) on the `*-static5` cases of the dev evaluation brackets in `dev`.
pub fn measure_static5(dev: &Path) {
    let lambdas: Vec<f64> = std::env::var("LAMBDAS")
        .unwrap_or("50".into())
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    for case in static5_cases(dev) {
        let (w, h) = (case.frames[0].width(), case.frames[0].height());
        let valid = all_valid(case.frames.len(), w, h);
        let gt = image::open(case.dir.join("gt.exr")).unwrap().to_rgb32f();
        for &l in &lambdas {
            for bal in [
                response::ColourBalance::Anchor,
                response::ColourBalance::LeastSquares,
            ] {
                let p = ResponseParams {
                    smoothness: l,
                    balance: bal,
                    ..Default::default()
                };
                let t0 = std::time::Instant::now();
                let rc = response::recover(&case.frames, &valid, &case.ts, 2, &p).unwrap();
                let dt = t0.elapsed().as_secs_f64() * 1e3;
                let e: Vec<f64> = (0..3)
                    .map(|c| curve_rmse_stops(&rc.g[c], &case.truth_curve))
                    .collect();
                for wt in [Weighting::Noise, Weighting::HatTimesExposure] {
                    let out = merge::merge_with(&case.frames, &valid, &case.ts, &rc, wt).unwrap();
                    // log2 RMSE after a global scale (mean over all channels), and the
                    // per-channel mean offsets (colour cast)
                    let mut d = [Vec::new(), Vec::new(), Vec::new()];
                    for (i, px) in gt.pixels().enumerate() {
                        for c in 0..3 {
                            let a = out.radiance.channels[c].data()[i] as f64;
                            let b = px.0[c] as f64;
                            if b > 1e-6 {
                                d[c].push((a / b).log2());
                            }
                        }
                    }
                    let all: Vec<f64> = d.iter().flatten().cloned().collect();
                    let m = all.iter().sum::<f64>() / all.len() as f64;
                    let r = (all.iter().map(|v| (v - m).powi(2)).sum::<f64>() / all.len() as f64)
                        .sqrt();
                    let cm: Vec<f64> = d
                        .iter()
                        .map(|v| v.iter().sum::<f64>() / v.len() as f64 - m)
                        .collect();
                    eprintln!(
                        "{:26} l={l:6} {bal:?} {wt:?}: curve rgb {:.4} {:.4} {:.4}  log2rmse {r:.4} cast {:+.3} {:+.3} {:+.3}  recover {dt:.1} ms",
                        case.name, e[0], e[1], e[2], cm[0], cm[1], cm[2]
                    );
                }
            }
        }
    }
}

/// Times recover and merge on a five-frame JPEG case such as `bench.py build big`'s
/// `stilllife-2000x1500-shake5` (folder `dir`: frames, times.txt, truth.json).
pub fn time_big(dir: &Path) {
    let t = std::fs::read_to_string(dir.join("times.txt"))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.join("times.txt").display()));
    let ts: Vec<f64> = t.trim().split(',').map(parse_time).collect();
    let frames: Vec<Image> = (0..ts.len())
        .map(|i| load_png(&dir.join(format!("frame{i}.jpg"))))
        .collect();
    let (w, h) = (frames[0].width(), frames[0].height());
    let valid = all_valid(5, w, h);
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    let f: Vec<f64> = truth["curve_samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for _ in 0..2 {
        let t0 = std::time::Instant::now();
        let rc = response::recover(&frames, &valid, &ts, 2, &ResponseParams::default()).unwrap();
        let t1 = std::time::Instant::now();
        let out = merge::merge(&frames, &valid, &ts, &rc).unwrap();
        let t2 = std::time::Instant::now();
        eprintln!(
            "{w}x{h}x5 RGB: recover {:.1} ms, merge {:.1} ms ({} threads), curve RMSE {:.4} stops",
            (t1 - t0).as_secs_f64() * 1e3,
            (t2 - t1).as_secs_f64() * 1e3,
            rayon::current_num_threads(),
            curve_rmse_stops(&rc.g[1], &f)
        );
        assert!(out.radiance.channels[1]
            .data()
            .iter()
            .all(|v| v.is_finite()));
    }
}
