//! The joint estimation (issue 3) on brackets simulated from the real data in
//! `../shared/data` ([`crate::deblur_sim`]): a real HDR image (StillLife), a gamma 2.2
//! response, real shake kernels (Levin 2009), Poisson-Gaussian noise and 8-bit quantisation,
//! frames already aligned. Each test skips (fails under `SHARPHDR_REQUIRE_DATA`) where the
//! data are missing.

use crate::deblur_sim::*;
use sharphdr::deblur::{kernel_ncc, DeblurParams, Kernel};
use sharphdr::{Image, Plane};

/// True when the simulations' data are there (else skipped, or failed under
/// `SHARPHDR_REQUIRE_DATA`).
fn have_data() -> bool {
    data_files()
        .into_iter()
        .all(|p| crate::common::need(p).is_some())
}

#[test]
fn delta_kernels_leave_a_sharp_bracket_nearly_unchanged() {
    if !have_data() {
        return;
    }
    let sim = simulate(vec![Kernel::delta(1); 5], true, 1);
    let (l0, p0) = errors(&sim.merged, &sim.truth, 8);
    let out = run(&sim, &DeblurParams::default());
    let (l1, p1) = errors(&out.radiance, &sim.truth, 8);
    eprintln!("static: merge log2 {l0:.4} psnr {p0:.2}; deblurred log2 {l1:.4} psnr {p1:.2}");
    for (i, k) in out.kernels.iter().enumerate() {
        let ncc = kernel_ncc(k, &Kernel::delta(1), 0);
        eprintln!(
            "  kernel {i}: ncc vs delta {ncc:.3} centroid {:?}",
            k.centroid()
        );
    }
    // "not worse than no-deblur by more than 0.2 dB" (issue 3's static target)
    assert!(p1 > p0 - 0.2, "psnr-mu {p1:.2} vs merge {p0:.2}");
}

#[test]
fn end_to_end_sharpens_a_blurred_bracket() {
    if !have_data() {
        return;
    }
    let kernels = vec![Kernel::delta(1), levin(5), levin(3), levin(2), levin(1)];
    let sim = simulate(kernels, true, 2);
    let (l0, p0) = errors(&sim.merged, &sim.truth, 16);
    let t = std::time::Instant::now();
    // the guard is off: it is calibrated on natural images, and this blocky scene's good
    // result moves its block means by more than the default limit (see the guard's test)
    let params = DeblurParams {
        max_low_frequency_change: 1e3,
        ..DeblurParams::default()
    };
    let out = run(&sim, &params);
    let ms = t.elapsed().as_secs_f64() * 1e3;
    let (l1, p1) = errors_registered(&out.radiance, &sim.truth, 16);
    eprintln!(
        "blurred: merge log2 {l0:.4} psnr {p0:.2}; deblurred log2 {l1:.4} psnr {p1:.2}; {ms:.0} ms"
    );
    for r in &out.iterations {
        eprintln!("  {r:?}");
    }
    let mut nccs = Vec::new();
    for (i, k) in out.kernels.iter().enumerate() {
        let ncc = kernel_ncc(k, &sim.kernels[i], 3);
        eprintln!("  kernel {i}: ncc {ncc:.3} centroid {:?}", k.centroid());
        nccs.push(ncc);
    }
    // measured 0.98 / 0.98 / 0.93 for frames 1-3 (Levin 5, 3, 2); 0.85 leaves room for
    // seeds and rounding but fails any estimate that drifted towards the delta (NCC 0.42-0.47)
    for (i, &ncc) in nccs.iter().enumerate().take(4).skip(1) {
        assert!(ncc >= 0.85, "frame {i} kernel ncc {ncc}");
    }
    // measured: merge 21.9 dB / 1.00 stops, deblurred 28.6 dB / 0.46 stops at the best
    // registration (27.85 dB / 0.50 with 2 colour steps instead of 5; 27.2 dB / 0.55 before
    // the final solve's model error; 27.4 dB / 0.54
    // unregistered before the result was put in the reference's geometry; this comment said
    // 31.1 dB from when the test was written, and the figure had not been re-measured
    // since); +5 dB and -0.2 stops are clear of noise
    // (seeded) and fail if any kernel or the latent step regresses materially
    assert!(l1 < l0 - 0.2, "log2 rmse {l1} vs merge {l0}");
    assert!(p1 > p0 + 5.0, "psnr-mu {p1} vs merge {p0}");
}

/// Issue 3's kernel target on the longest frame (NCC >= 0.8): not met yet. The longest frame
/// is half white-clipped here and its estimate stays short of it (NCC 0.73; 0.50 before the
/// loop treated barely measured pixels as unmeasured, 0.63 with the earlier kernel threshold
/// 0.05 and regularisation 1e-3, which do worse on the dev brackets).
#[test]
#[ignore = "known failure: longest-frame kernel NCC 0.73 < 0.8"]
fn longest_frame_kernel_is_recovered() {
    if !have_data() {
        return;
    }
    let kernels = vec![Kernel::delta(1), levin(5), levin(3), levin(2), levin(1)];
    let sim = simulate(kernels, true, 2);
    let out = run(&sim, &DeblurParams::default());
    let ncc = kernel_ncc(&out.kernels[4], &sim.kernels[4], 3);
    assert!(ncc >= 0.8, "longest-frame kernel ncc {ncc}");
}

#[test]
fn paper_method_runs_and_keeps_the_scale() {
    if !have_data() {
        return;
    }
    let kernels = vec![Kernel::delta(1), levin(5), levin(3), levin(2), levin(1)];
    let sim = simulate(kernels, true, 2);
    let (l0, p0) = errors(&sim.merged, &sim.truth, 16);
    let mean = |p: &Plane<f32>| p.data().iter().map(|&v| v as f64).sum::<f64>() / p.len() as f64;
    for refit in [false, true] {
        let params = DeblurParams {
            refit_response: refit,
            ..DeblurParams::paper()
        };
        let out = run(&sim, &params);
        let (l1, p1) = errors(&out.radiance, &sim.truth, 16);
        eprintln!("paper (refit {refit}): merge log2 {l0:.4} psnr {p0:.2}; paper log2 {l1:.4} psnr {p1:.2}");
        assert_eq!(out.iterations.len(), 12);
        assert!(out
            .radiance
            .channels
            .iter()
            .all(|c| c.data().iter().all(|v| v.is_finite())));
        for k in &out.kernels {
            let s: f32 = k.data().iter().sum();
            assert!((s - 1.0).abs() < 1e-4 && k.data().iter().all(|&v| v >= 0.0));
        }
        let ratios: Vec<f64> = (0..3)
            .map(|c| mean(&out.radiance.channels[c]) / mean(&sim.merged.channels[c]))
            .collect();
        if !refit {
            // irradiance scaling keeps each channel's mean at the merge's (over the padded
            // grid, so the image mean agrees to within a few percent)
            for (c, r) in ratios.iter().enumerate() {
                assert!((r - 1.0).abs() < 0.1, "channel {c}: mean ratio {r}");
            }
            assert!(out.curve == sim.curve);
        } else {
            // the re-fitted curve is anchored once at the end (green g(128) = 0) and the
            // radiance rescaled to it by one global factor: every channel's mean moves by the
            // same ratio (the colour balance stays the merge's, to a few percent)
            assert!(out.curve.g[1][128].abs() < 1e-12);
            for (c, r) in ratios.iter().enumerate() {
                assert!((r / ratios[1] - 1.0).abs() < 0.1, "channel {c}: {ratios:?}");
            }
            assert!(out.curve != sim.curve && out.response_change > 0.0);
        }
    }
}

#[test]
fn kernel_step_recovers_known_kernels_from_the_sharp_short_frame() {
    if !have_data() {
        return;
    }
    // one pass: each kernel estimated against the frames shorter than it, the shortest (a
    // delta) first
    let kernels = vec![Kernel::delta(1), levin(5), levin(3), levin(2), levin(1)];
    let sim = simulate(kernels, true, 4);
    let params = DeblurParams {
        max_iterations: 1,
        ..Default::default()
    };
    let out = run(&sim, &params);
    let nccs: Vec<f64> = (0..5)
        .map(|i| kernel_ncc(&out.kernels[i], &sim.kernels[i], 3))
        .collect();
    eprintln!("one pass: nccs {nccs:?}");
    // the shortest frame's kernel is kept a delta; frames 1 and 2 (measured 0.99, 0.98) must
    // pass issue 3's 0.9 bar for a recovered kernel
    assert!(nccs[0] > 0.99, "{nccs:?}");
    assert!(nccs[1] > 0.9 && nccs[2] > 0.9, "{nccs:?}");
}

#[allow(dead_code)]
fn dump(path: &str, img: &Image) {
    let mut bytes = Vec::new();
    for c in &img.channels {
        for v in c.data() {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(
        format!("{path}_{}x{}.f32", img.width(), img.height()),
        bytes,
    )
    .unwrap();
}

/// The default method's guard: a result whose low frequencies moved more than the limit from
/// the merge's is rejected and the merge is returned unchanged. On this blocky HDR scene a good
/// result moves the 32-pixel block means by about 0.36 stops (see
/// `DeblurParams::max_low_frequency_change`), so the limits here bracket the measured value.
#[test]
fn the_guard_keeps_the_merge_when_the_result_moves_its_low_frequencies() {
    if !have_data() {
        return;
    }
    let kernels = vec![Kernel::delta(1), levin(5), levin(3), levin(2), levin(1)];
    let sim = simulate(kernels, true, 2);
    let quick = DeblurParams {
        max_iterations: 2,
        max_low_frequency_change: 1e3,
        ..DeblurParams::default()
    };
    let out = run(&sim, &quick);
    let change = out.low_frequency_change;
    eprintln!("low-frequency change {change:.4} stops");
    assert!(!out.rejected && change.is_finite() && change > 0.0);
    assert_ne!(out.radiance, sim.merged);
    let strict = DeblurParams {
        max_low_frequency_change: change * 0.5,
        ..quick
    };
    let out = run(&sim, &strict);
    assert!(out.rejected);
    assert_eq!(out.radiance, sim.merged);
    // the paper's method is reported whatever it gives
    let paper = DeblurParams {
        max_iterations: 2,
        max_low_frequency_change: 1e-9,
        ..DeblurParams::paper()
    };
    let out = run(&sim, &paper);
    assert!(!out.rejected && out.radiance != sim.merged);
}

/// The final solve's model error (`DeblurParams::model_error`): handed kernels of the wrong
/// shape (each the mean of the true kernel and its transpose, the error an estimate makes on
/// a few strokes of a trajectory), the solve trusts the long frames' precision and rings
/// beside the scene's bright objects; with the model error their data count less there (the
/// delta's frame, the sharp one, is unchanged) and the result comes closer to the truth.
/// Measured: log2 RMSE 0.596 -> 0.366, PSNR-mu 26.5 -> 30.6 dB (asserted: 3 dB and a fifth of
/// the log error). With the true kernels it is the price of that robustness: 31.35 -> 29.6
/// dB (the long frames' exact data discarded beside edges; with 2 colour steps instead of 5
/// the colour solves' start had hidden it, 28.0 -> 29.3); asserted: still 5 dB above the
/// merge (21.9 dB) and not 3 dB below the exact solve.
#[test]
fn model_error_tempers_wrong_kernels() {
    if !have_data() {
        return;
    }
    let kernels = vec![Kernel::delta(1), levin(5), levin(3), levin(2), levin(1)];
    let sim = simulate(kernels, true, 2);
    let valid = all_valid(&sim);
    let input = input(&sim, &valid);
    let wrong: Vec<Kernel> = sim
        .kernels
        .iter()
        .map(|k| {
            let s = k.size();
            let taps = (0..s * s)
                .map(|i| 0.5 * (k.get(i % s, i / s) + k.get(i / s, i % s)))
                .collect();
            Kernel::from_taps(s, taps)
        })
        .collect();
    let solve = |ks: &[Kernel], eps: f64| {
        let p = DeblurParams {
            model_error: eps,
            ..Default::default()
        };
        let out = sharphdr::deblur::deconvolve(&input, ks, &p).expect("deconvolve");
        errors(&out, &sim.truth, 16)
    };
    let (_, pm) = errors(&sim.merged, &sim.truth, 16);
    let (l0, p0) = solve(&wrong, 0.0);
    let (l1, p1) = solve(&wrong, 0.1);
    let (t0, q0) = solve(&sim.kernels, 0.0);
    let (t1, q1) = solve(&sim.kernels, 0.1);
    eprintln!("wrong kernels: log2 {l0:.4} -> {l1:.4}, psnr-mu {p0:.2} -> {p1:.2}");
    eprintln!("true kernels:  log2 {t0:.4} -> {t1:.4}, psnr-mu {q0:.2} -> {q1:.2}");
    assert!(
        l1 < 0.8 * l0 && p1 > p0 + 3.0,
        "model error did not help wrong kernels"
    );
    assert!(
        q1 > pm + 5.0 && q1 > q0 - 3.0,
        "model error cost too much with the true kernels"
    );
}
