//! Response recovery and merge: oracles, a hand-worked Debevec system, properties, synthetic
//! brackets from a known curve, and end to end on the evaluation brackets.
// several parallel per-channel arrays are indexed together
#![allow(clippy::needless_range_loop)]

use crate::response_data::*;
use rand::{Rng, SeedableRng};
use sharphdr::merge;
use sharphdr::response::{self, debevec1997, ResponseCurve, ResponseParams};
use sharphdr::{Image, Plane};

fn is_monotone(g: &[f64; 256]) -> bool {
    g.windows(2).all(|p| p[1] >= p[0])
}

// ---------------------------------------------------------------- oracles

#[test]
fn merge_of_one_exposure_with_the_linear_response_is_x_over_t() {
    let (w, h) = (37, 23);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let planes: Vec<Plane<f32>> = (0..3)
        .map(|_| Plane::from_fn(w, h, |_, _| rng.gen_range(0..=255) as f32))
        .collect();
    let frame = Image::from_planes(planes);
    let curve = ResponseCurve::linear(3);
    let t = 0.037;
    let out = merge::merge(
        std::slice::from_ref(&frame),
        &all_valid(1, w, h),
        &[t],
        &curve,
    )
    .unwrap();
    for c in 0..3 {
        for (i, &z) in frame.channels[c].data().iter().enumerate() {
            let want = curve.exposure(c, z) as f64 / t;
            let got = out.radiance.channels[c].data()[i] as f64;
            // f32 exp and f32 division: a few ulps
            assert!(
                (got - want).abs() <= 1e-6 * want,
                "code {z}: {got} vs {want}"
            );
        }
    }
    assert!(out.trusted.data().iter().all(|&k| k == 0));
}

/// A log-linear camera: code = 128 + 32 log2(X), so doubling the exposure adds exactly 32 codes.
/// With frames at t = 1 and 2 and samples whose short-frame codes are 1..=222, the data fit is
/// exact for g(z) = (z - 128) ln 2 / 32, whose g'' is 0: the least-squares optimum is that curve
/// exactly (zero objective), whatever lambda, and the solve must return it to rounding.
#[test]
fn hand_worked_two_frame_system_recovers_a_log_linear_curve_exactly() {
    let mut codes = Vec::new();
    for z in 1u8..=222 {
        codes.push(z);
        codes.push(z + 32);
    }
    let log_t = [0.0, 2f64.ln()];
    // lambda > 0: without smoothness the chains z, z+32, z+64.. of different residues mod 32
    // would not be linked to each other (each with its own free offset)
    for lambda in [0.01, 1.0, 100.0] {
        let g = debevec1997::solve(&debevec1997::System {
            codes: &codes,
            log_t: &log_t,
            lambda,
        })
        .unwrap();
        for (z, &v) in g.iter().enumerate() {
            let want = (z as f64 - 128.0) * 2f64.ln() / 32.0;
            // the solver's 1e-9 ridge (relative to the data) competes with the weak links that
            // lambda 0.01 makes between the chains: ~1e-5 at worst; 1e-4 is far below a code
            assert!(
                (v - want).abs() < 1e-4,
                "lambda {lambda} code {z}: {v} vs {want}"
            );
        }
    }
}

/// Frames synthesised from a known monotone curve (gamma 2.2) with exact radiances: the
/// recovered curve matches the truth within a fraction of a code's worth of log exposure.
#[test]
fn two_frame_gamma_curve_is_recovered() {
    let f = |x: f64| x.clamp(0.0, 1.0).powf(1.0 / 2.2);
    let (w, h) = (512, 32);
    // a smooth ramp of radiance over x (log-spaced over 10 stops, so that both frames reach
    // down to codes ~5..10), constant down columns: flat in y
    let rad = Plane::from_fn(w, h, |x, _| {
        (-10.0 + 10.0 * x as f64 / (w - 1) as f64).exp2()
    });
    let ts = [0.25, 1.0];
    let frames: Vec<Image> = ts
        .iter()
        .map(|&t| Image::from_planes(vec![rad.map(|e| (255.0 * f(e * t)).round() as f32)]))
        .collect();
    let p = ResponseParams {
        smoothness: 1.0,
        samples: 2000,
        ..Default::default()
    };
    let curve = response::recover(&frames, &all_valid(2, w, h), &ts, 1, &p).unwrap();
    let truth: Vec<f64> = (0..1024).map(|i| f(i as f64 / 1023.0)).collect();
    let e = curve_rmse_stops(&curve.g[0], &truth);
    // 8-bit rounding: half a code at code 8 of a gamma-2.2 curve is ~0.2 stops, at code 128
    // ~0.01 stops; over 8..247 the RMSE of the rounding alone is a few hundredths
    assert!(e < 0.06, "curve RMSE {e} stops");
    assert!(is_monotone(&curve.g[0]));
    assert_eq!(curve.g[0][128], 0.0);
}

// ---------------------------------------------------------------- synthetic brackets

/// DoRF curve `k` (0-based row of dorf_201_brightness.txt), resampled on linspace(0, 1, 1024).
/// `None` (skipped, or failed under `SHARPHDR_REQUIRE_DATA`) where `../shared/data/crf` is
/// missing.
fn dorf(k: usize) -> Option<Vec<f64>> {
    let crf = crate::common::shared_data().join("crf");
    let b = crate::common::need(crf.join("dorf_201_brightness.txt"))?;
    let x = crate::common::need(crf.join("dorf_201_irradiance_axis.txt"))?;
    let (b, x) = (
        std::fs::read_to_string(b).unwrap(),
        std::fs::read_to_string(x).unwrap(),
    );
    let xs: Vec<f64> = x.split_whitespace().map(|v| v.parse().unwrap()).collect();
    let row: Vec<f64> = b
        .lines()
        .filter(|l| !l.trim().is_empty())
        .nth(k)?
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(row.len(), xs.len());
    Some(
        (0..1024)
            .map(|i| {
                let v = i as f64 / 1023.0;
                let j = xs.partition_point(|&a| a < v).clamp(1, xs.len() - 1);
                let t = ((v - xs[j - 1]) / (xs[j] - xs[j - 1])).clamp(0.0, 1.0);
                row[j - 1] + (row[j] - row[j - 1]) * t
            })
            .collect(),
    )
}

fn apply(curve: &[f64], x: f64) -> f64 {
    let v = x.clamp(0.0, 1.0) * 1023.0;
    let i = (v as usize).min(1022);
    curve[i] + (curve[i + 1] - curve[i]) * (v - i as f64)
}

/// A procedural HDR scene (flat patches over 4 decades with smooth shading and a few edges)
/// rendered through `curve` at 1-stop exposures with Gaussian noise of ~0.5 code and 8-bit
/// quantisation. Returns frames, exposures and the radiance.
fn synth_bracket(curve: &[f64], seed: u64, w: usize, h: usize) -> (Vec<Image>, Vec<f64>, Image) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let tile = 16;
    let (tw, th) = (w.div_ceil(tile), h.div_ceil(tile));
    let base: Vec<[f64; 3]> = (0..tw * th)
        .map(|_| {
            let l = rng.gen_range(-13.0..-1.0f64);
            [
                (l + rng.gen_range(-0.5..0.5f64)).exp2(),
                l.exp2(),
                (l + rng.gen_range(-0.5..0.5f64)).exp2(),
            ]
        })
        .collect();
    let rad = Image::from_planes(
        (0..3)
            .map(|c| {
                Plane::from_fn(w, h, |x, y| {
                    let b = base[(y / tile) * tw + x / tile][c];
                    (b * (1.0 + 0.2 * ((x as f64) * 0.05).sin())) as f32
                })
            })
            .collect(),
    );
    let ts: Vec<f64> = (0..5).map(|i| 2f64.powi(i) * 8.0).collect();
    let mut frames = Vec::new();
    for &t in &ts {
        let mut planes = Vec::new();
        for p in &rad.channels {
            let mut d = Vec::with_capacity(w * h);
            for &e in p.data() {
                let n: f64 = rng.gen_range(-1.0..1.0) + rng.gen_range(-1.0..1.0);
                let z = 255.0 * apply(curve, e as f64 * t) + 0.6 * n;
                d.push(z.round().clamp(0.0, 255.0) as f32);
            }
            planes.push(Plane::from_vec(w, h, d));
        }
        frames.push(Image::from_planes(planes));
    }
    (frames, ts, rad)
}

#[test]
fn dorf_bracket_curve_and_radiance_are_recovered() {
    let Some(curve) = dorf(50) else {
        return;
    };
    let (w, h) = (320, 240);
    let (frames, ts, rad) = synth_bracket(&curve, 11, w, h);
    let valid = all_valid(5, w, h);
    let rc = response::recover(&frames, &valid, &ts, 2, &ResponseParams::default()).unwrap();
    for c in 0..3 {
        assert!(is_monotone(&rc.g[c]));
        let e = curve_rmse_stops(&rc.g[c], &curve);
        // measured ~0.02 stops; OpenCV's Debevec gets 0.03..0.29 on the dev set
        assert!(e < 0.05, "channel {c}: curve RMSE {e} stops");
    }
    let out = merge::merge(&frames, &valid, &ts, &rc).unwrap();
    // log radiance error after removing the global scale, over pixels some frame saw well
    let (mut s, mut s2, mut n) = (0.0, 0.0, 0.0);
    for c in 0..3 {
        for (i, (&a, &b)) in out.radiance.channels[c]
            .data()
            .iter()
            .zip(rad.channels[c].data())
            .enumerate()
        {
            assert!(a.is_finite() && a > 0.0, "pixel {i} channel {c}: {a}");
            let z = frames[4].channels[c].data()[i];
            let z0 = frames[0].channels[c].data()[i];
            if z0 < 250.0 && z > 5.0 {
                let d = (a as f64 / b as f64).log2();
                s += d;
                s2 += d * d;
                n += 1.0;
            }
        }
    }
    let m = s / n;
    let rmse = (s2 / n - m * m).sqrt();
    // noise of 0.5 code through a merge of up to 5 frames: a few hundredths of a stop
    assert!(rmse < 0.08, "log2 radiance RMSE {rmse}");
}

#[test]
fn scaling_all_exposures_scales_radiance_inversely_and_leaves_g() {
    let Some(curve) = dorf(120) else {
        return;
    };
    let (w, h) = (96, 64);
    let (frames, ts, _) = synth_bracket(&curve, 5, w, h);
    let valid = all_valid(5, w, h);
    let p = ResponseParams::default();
    let a = response::recover(&frames, &valid, &ts, 2, &p).unwrap();
    for c in [0.001, 3.0, 1000.0] {
        let tc: Vec<f64> = ts.iter().map(|t| t * c).collect();
        let b = response::recover(&frames, &valid, &tc, 2, &p).unwrap();
        for ch in 0..3 {
            for z in 0..256 {
                // ln t shifts by ln c; the per-sample ln E absorb it; f64 rounding only
                assert!((a.g[ch][z] - b.g[ch][z]).abs() < 1e-7);
            }
        }
        let ma = merge::merge(&frames, &valid, &ts, &a).unwrap();
        let mb = merge::merge(&frames, &valid, &tc, &a).unwrap();
        for ch in 0..3 {
            for (&x, &y) in ma.radiance.channels[ch]
                .data()
                .iter()
                .zip(mb.radiance.channels[ch].data())
            {
                // weights scale by c^2 in f32 tables; values by 1/c: f32 rounding
                assert!(((y as f64) * c - x as f64).abs() <= 1e-5 * x as f64);
            }
        }
    }
}

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 12, .. ProptestConfig::default() })]
        /// Whatever the curve (gamma 1..3, any DoRF-like warping) and scene, the result is
        /// monotone and anchored.
        #[test]
        fn recovered_curve_is_monotone(gamma in 1.0f64..3.0, seed in 0u64..1000, lambda in 0.0f64..200.0) {
            let f: Vec<f64> = (0..1024).map(|i| (i as f64 / 1023.0).powf(1.0 / gamma)).collect();
            let (frames, ts, _) = synth_bracket(&f, seed, 64, 48);
            let p = ResponseParams { smoothness: lambda, samples: 300, seed, ..Default::default() };
            let rc = response::recover(&frames, &all_valid(5, 64, 48), &ts, 2, &p).unwrap();
            for c in 0..3 {
                prop_assert!(is_monotone(&rc.g[c]));
                prop_assert!(rc.g[c].iter().all(|v| v.is_finite()));
            }
            prop_assert_eq!(rc.g[1][128], 0.0);
        }
    }
}

#[test]
fn merge_is_deterministic_and_errors_are_reported() {
    let Some(curve) = dorf(7) else {
        return;
    };
    let (frames, ts, _) = synth_bracket(&curve, 1, 64, 40);
    let valid = all_valid(5, 64, 40);
    let rc = response::recover(&frames, &valid, &ts, 2, &ResponseParams::default()).unwrap();
    let a = merge::merge(&frames, &valid, &ts, &rc).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let b = pool.install(|| merge::merge(&frames, &valid, &ts, &rc).unwrap());
    assert_eq!(a.radiance, b.radiance);
    assert_eq!(a.trusted, b.trusted);
    assert!(merge::merge(&frames, &valid, &ts[..4], &rc).is_err());
    assert!(merge::merge(&frames, &valid, &ts, &ResponseCurve::linear(1)).is_err());
    let mut bad = ts.clone();
    bad[0] = -1.0;
    assert!(response::recover(&frames, &valid, &bad, 2, &ResponseParams::default()).is_err());
    assert!(response::recover(
        &frames[..1],
        &valid[..1],
        &ts[..1],
        0,
        &ResponseParams::default()
    )
    .is_err());
    assert!(response::recover(&frames, &valid, &ts, 9, &ResponseParams::default()).is_err());
}

// ---------------------------------------------------------------- real data

/// OpenCV 4's `CalibrateDebevec` (defaults) on the same frames, green channel, the same RMSE
/// (measured with /tmp/resp/ocv.py, cv2 4.x): Desk 0.1142, Grace_Cathedral 0.0317,
/// MtTamWest 0.2876, StillLife 0.0416, memorial 0.0226 stops.
const OPENCV_RMSE: [(&str, f64); 5] = [
    ("Desk-static5", 0.1142),
    ("Grace_Cathedral-static5", 0.0317),
    ("MtTamWest-static5", 0.2876),
    ("StillLife-static5", 0.0416),
    ("memorial-static5", 0.0226),
];

#[test]
fn static5_curves_beat_opencv_and_highlights_have_no_holes() {
    let Some(dir) = crate::common::eval_dev() else {
        return;
    };
    let cases = static5_cases(&dir);
    assert!(!cases.is_empty(), "no *-static5 case in {}", dir.display());
    let (mut sum_ours, mut sum_ocv) = (0.0, 0.0);
    for case in &cases {
        let (w, h) = (case.frames[0].width(), case.frames[0].height());
        let valid = all_valid(case.frames.len(), w, h);
        let rc = response::recover(
            &case.frames,
            &valid,
            &case.ts,
            2,
            &ResponseParams::default(),
        )
        .unwrap();
        let e = curve_rmse_stops(&rc.g[1], &case.truth_curve);
        let ocv = OPENCV_RMSE
            .iter()
            .find(|(n, _)| *n == case.name)
            .map(|p| p.1)
            .unwrap_or(f64::INFINITY);
        eprintln!("{}: curve RMSE {e:.4} stops (OpenCV {ocv:.4})", case.name);
        for c in 0..3 {
            assert!(is_monotone(&rc.g[c]));
        }
        // below OpenCV's on every case by a clear margin (measured ratios 0.22..0.70), and
        // well below it over the set (checked after the loop; measured 0.47)
        assert!(e < 0.8 * ocv, "{}: {e} vs OpenCV {ocv}", case.name);
        sum_ours += e;
        sum_ocv += ocv;
        let out = merge::merge(&case.frames, &valid, &case.ts, &rc).unwrap();
        let tmin = case.ts[0];
        for c in 0..3 {
            let floor = 0.5 * rc.g[c][255].exp() / tmin;
            for i in 0..w * h {
                let v = out.radiance.channels[c].data()[i];
                assert!(v.is_finite() && v > 0.0, "{}: pixel {i}: {v}", case.name);
                if case.frames.iter().all(|f| f.channels[c].data()[i] >= 255.0) {
                    assert!(v as f64 >= floor, "{}: hole at pixel {i}", case.name);
                }
            }
        }
        let _ = &case.dir;
    }
    assert!(
        sum_ours < 0.6 * sum_ocv,
        "total {sum_ours} vs OpenCV {sum_ocv}"
    );
}

#[test]
fn memorial_bracket_gives_a_monotone_curve_and_a_positive_merge() {
    let dir = crate::common::shared_data().join("brackets/memorial");
    let Some(list) = crate::common::need(dir.join("exposures.txt")) else {
        return;
    };
    let text = std::fs::read_to_string(list).unwrap();
    let mut list: Vec<(f64, String)> = text
        .lines()
        .filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let mut it = l.split_whitespace();
            let f = it.next().unwrap().to_string();
            (parse_time(it.next().unwrap()), f)
        })
        .collect();
    list.sort_by(|a, b| a.0.total_cmp(&b.0));
    assert_eq!(list.len(), 16);
    let frames: Vec<Image> = list.iter().map(|(_, f)| load_png(&dir.join(f))).collect();
    let ts: Vec<f64> = list.iter().map(|p| p.0).collect();
    let (w, h) = (frames[0].width(), frames[0].height());
    // pure blue (0, 0, 255) is border fill, not scene
    let valid: Vec<Plane<u8>> = frames
        .iter()
        .map(|f| {
            Plane::from_fn(w, h, |x, y| {
                let (r, g, b) = (
                    f.channels[0].get(x, y),
                    f.channels[1].get(x, y),
                    f.channels[2].get(x, y),
                );
                u8::from(!(r == 0.0 && g == 0.0 && b == 255.0))
            })
        })
        .collect();
    let rc = response::recover(&frames, &valid, &ts, 8, &ResponseParams::default()).unwrap();
    for c in 0..3 {
        assert!(is_monotone(&rc.g[c]), "channel {c}");
        // a real camera's curve rises by many stops over the code range
        assert!(
            rc.g[c][250] - rc.g[c][5] > 3.0,
            "channel {c} range too small"
        );
    }
    let out = merge::merge(&frames, &valid, &ts, &rc).unwrap();
    for c in 0..3 {
        assert!(out.radiance.channels[c]
            .data()
            .iter()
            .all(|v| v.is_finite() && *v > 0.0));
    }
}
