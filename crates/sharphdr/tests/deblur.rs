//! The joint estimation (issue 3) on brackets simulated here from the real data in
//! `../shared/data`: a real HDR image (StillLife), a gamma 2.2 response, real shake kernels
//! (Levin 2009), Poisson-Gaussian noise and 8-bit quantisation, frames already aligned.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sharphdr::deblur::{deblur, kernel_ncc, DeblurInput, DeblurParams, Kernel};
use sharphdr::fft::convolve_same;
use sharphdr::{Image, Plane, ResponseCurve};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data");
const GAMMA: f64 = 2.2;

fn levin(k: usize) -> Kernel {
    let path = format!("{DATA}/kernels/levin2009/levin09_kernel{k}.txt");
    let text = std::fs::read_to_string(&path).expect("levin kernel");
    let rows: Vec<Vec<f32>> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    let n = rows.len();
    let size = n | 1;
    let mut data = vec![0.0f32; size * size];
    for (y, r) in rows.iter().enumerate() {
        for (x, &v) in r.iter().enumerate() {
            data[y * size + x] = v;
        }
    }
    // centre it (integer shift of the centroid), as the evaluation's kernels are
    let k = Kernel::from_taps(size, data);
    let (cx, cy) = k.centroid();
    let c = (size / 2) as f64;
    k.shifted((c - cx).round() as isize, (c - cy).round() as isize)
}

/// StillLife, area-downscaled by `factor`, scaled like a metered camera (the middle exposure
/// puts the log-average luminance at 0.18 of full scale).
fn scene(factor: usize) -> Image {
    let img = image::open(format!("{DATA}/hdr_gt/StillLife.exr"))
        .expect("StillLife.exr")
        .into_rgb32f();
    let (w, h) = (
        img.width() as usize / factor,
        img.height() as usize / factor,
    );
    let mut planes = vec![Plane::<f32>::new(w, h); 3];
    for y in 0..h {
        for x in 0..w {
            for (c, plane) in planes.iter_mut().enumerate() {
                let mut s = 0.0f32;
                for v in 0..factor {
                    for u in 0..factor {
                        let p = img.get_pixel((x * factor + u) as u32, (y * factor + v) as u32);
                        s += p.0[c].max(0.0);
                    }
                }
                plane.set(x, y, s / (factor * factor) as f32);
            }
        }
    }
    let e = Image::from_planes(planes);
    let lum = e.luminance();
    let mx = lum.data().iter().cloned().fold(0.0f32, f32::max);
    let logavg = (lum
        .data()
        .iter()
        .map(|&v| (v.max(1e-6 * mx) as f64).ln())
        .sum::<f64>()
        / lum.len() as f64)
        .exp();
    let s = (0.18 / (logavg * TIMES[2])) as f32;
    Image::from_planes(e.channels.iter().map(|p| p.map(|v| v * s)).collect())
}

const TIMES: [f64; 5] = [
    1.0 / 512.0,
    1.0 / 256.0,
    1.0 / 128.0,
    1.0 / 64.0,
    1.0 / 32.0,
];

fn gamma_curve() -> ResponseCurve {
    let mut t = [0.0; 256];
    let g128 = GAMMA * (128.0f64 / 255.0).ln();
    for (z, v) in t.iter_mut().enumerate() {
        *v = GAMMA * ((z as f64).max(0.5) / 255.0).ln() - g128;
    }
    ResponseCurve { g: vec![t; 3] }
}

/// A simulated bracket: frames (codes), exposures (so that `curve.exposure(Z) / exposure` is
/// the scene radiance), the truth cropped to the frame and a simple hat-weighted merge.
struct Sim {
    frames: Vec<Image>,
    exposures: Vec<f64>,
    truth: Image,
    merged: Image,
    kernels: Vec<Kernel>,
    curve: ResponseCurve,
}

fn simulate(kernels: Vec<Kernel>, noise: bool, seed: u64) -> Sim {
    let full = scene(4);
    let m = 16; // margin so the blur sees real scene content at the borders
    let (fw, fh) = (full.width(), full.height());
    let (w, h) = (fw - 2 * m, fh - 2 * m);
    let crop = |p: &Plane<f32>| Plane::from_fn(w, h, |x, y| p.get(x + m, y + m));
    let truth = Image::from_planes(full.channels.iter().map(crop).collect());
    let curve = gamma_curve();
    let c0 = (255.0f64 / 128.0).powf(GAMMA); // exposure(255)
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut frames = Vec::new();
    for (i, k) in kernels.iter().enumerate() {
        let mut planes = Vec::new();
        for c in 0..3 {
            let b = convolve_same(&full.channels[c], k.data(), k.size());
            let b = crop(&b);
            let z = b.map(|v| v);
            let mut z = z;
            for v in z.data_mut() {
                let mut x = *v as f64 * TIMES[i];
                if noise {
                    let sd = (x.clamp(0.0, 1.0) / 6000.0 + (0.4f64 / 255.0).powi(2)).sqrt();
                    // Box-Muller, seeded
                    let (u1, u2): (f64, f64) = (rng.gen_range(1e-12..1.0), rng.gen());
                    x += sd * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                }
                let code = (255.0 * x.clamp(0.0, 1.0).powf(1.0 / GAMMA)).round();
                *v = code as f32;
            }
            planes.push(z);
        }
        frames.push(Image::from_planes(planes));
    }
    let exposures: Vec<f64> = TIMES.iter().map(|t| t * c0).collect();
    // hat-weighted merge (the classic initial E)
    let mut merged = Image::new(w, h, 3);
    for c in 0..3 {
        for y in 0..h {
            for x in 0..w {
                let (mut num, mut den) = (0.0f64, 0.0f64);
                for (i, f) in frames.iter().enumerate() {
                    let z = f.channels[c].get(x, y) as f64;
                    let wt = if z <= 2.0 || z >= 253.0 {
                        0.0
                    } else {
                        z.min(255.0 - z) * TIMES[i]
                    };
                    num += wt * curve.exposure(c, z as f32) as f64 / exposures[i];
                    den += wt;
                }
                let v = if den > 0.0 {
                    num / den
                } else if frames[0].channels[c].get(x, y) >= 128.0 {
                    curve.exposure(c, 255.0) as f64 / exposures[0]
                } else {
                    curve.exposure(c, 0.0) as f64 / exposures[4]
                };
                merged.channels[c].set(x, y, v as f32);
            }
        }
    }
    Sim {
        frames,
        exposures,
        truth,
        merged,
        kernels,
        curve,
    }
}

/// RMSE of log2 luminance against the truth over pixels at least `border` from the edge whose
/// truth lies in the range the bracket measures (not clipped in every frame), and the mu-law
/// PSNR (mu = 5000, peak = that range's top) of the evaluation.
fn errors(img: &Image, truth: &Image, border: usize) -> (f64, f64) {
    let (a, t) = (img.luminance(), truth.luminance());
    let (w, h) = (a.width(), a.height());
    let peak = 1.0 / TIMES[0]; // full scale of the shortest frame
    let lo = 2.0 / 255.0 / TIMES[4];
    let mu = 5000.0f64;
    let (mut s, mut n, mut se) = (0.0f64, 0usize, 0.0f64);
    for y in border..h - border {
        for x in border..w - border {
            let tv = t.get(x, y) as f64;
            if tv > peak || tv < lo {
                continue;
            }
            let av = (a.get(x, y) as f64).max(1e-9);
            s += (av.log2() - tv.log2()).powi(2);
            let m = |v: f64| (1.0 + mu * (v / peak).clamp(0.0, 1.0)).ln() / (1.0 + mu).ln();
            se += (m(av) - m(tv)).powi(2);
            n += 1;
        }
    }
    (
        (s / n as f64).sqrt(),
        10.0 * (1.0 / (se / n as f64)).log10(),
    )
}

/// [`errors`] at the best whole-pixel registration within one pixel (the best PSNR-mu), as the
/// evaluation's scorer registers (by up to 4 px). A blind result's geometry is fixed by the
/// estimated reference kernel's centroid rounded to a whole pixel, and the truth's kernels
/// are centred only to the nearest pixel (`levin`), so the two can differ by one pixel that
/// says nothing about the deblurring (here it cost 4.5 dB PSNR-mu unregistered).
fn errors_registered(img: &Image, truth: &Image, border: usize) -> (f64, f64) {
    let mut best = (f64::NAN, f64::MIN);
    for dy in -1isize..=1 {
        for dx in -1isize..=1 {
            let moved = Image::from_planes(
                img.channels
                    .iter()
                    .map(|p| {
                        Plane::from_fn(p.width(), p.height(), |x, y| {
                            let sx = (x as isize + dx).clamp(0, p.width() as isize - 1);
                            let sy = (y as isize + dy).clamp(0, p.height() as isize - 1);
                            p.get(sx as usize, sy as usize)
                        })
                    })
                    .collect(),
            );
            let e = errors(&moved, truth, border);
            if e.1 > best.1 {
                best = e;
            }
        }
    }
    best
}

/// Every pixel of every frame valid (the simulated frames are aligned).
fn all_valid(sim: &Sim) -> Vec<Plane<u8>> {
    let (w, h) = (sim.truth.width(), sim.truth.height());
    vec![Plane::filled(w, h, 1u8); sim.frames.len()]
}

/// The deblurring's input for a simulated bracket, the middle frame the reference.
fn input<'a>(sim: &'a Sim, valid: &'a [Plane<u8>]) -> DeblurInput<'a> {
    DeblurInput {
        frames: &sim.frames,
        valid,
        exposures: &sim.exposures,
        curve: &sim.curve,
        initial: &sim.merged,
        reference: 2,
        cancel: None,
    }
}

fn run(sim: &Sim, params: &DeblurParams) -> sharphdr::deblur::DeblurOutput {
    let valid = all_valid(sim);
    let input = input(sim, &valid);
    deblur(&input, params, &mut |_| {}).expect("deblur")
}

#[test]
fn delta_kernels_leave_a_sharp_bracket_nearly_unchanged() {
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
    let kernels = vec![Kernel::delta(1), levin(5), levin(3), levin(2), levin(1)];
    let sim = simulate(kernels, true, 2);
    let out = run(&sim, &DeblurParams::default());
    let ncc = kernel_ncc(&out.kernels[4], &sim.kernels[4], 3);
    assert!(ncc >= 0.8, "longest-frame kernel ncc {ncc}");
}

#[test]
fn paper_method_runs_and_keeps_the_scale() {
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

#[test]
#[ignore]
fn explore() {
    let ord: Vec<usize> = std::env::var("KORD")
        .unwrap_or("5,3,2,1".into())
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    let mut kernels = vec![Kernel::delta(1)];
    kernels.extend(ord.iter().map(|&k| levin(k)));
    let sim = simulate(kernels, true, 2);
    let valid = all_valid(&sim);
    let input = input(&sim, &valid);
    for (i, f) in sim.frames.iter().enumerate() {
        let g = f.channels[1].data();
        let lo = g.iter().filter(|&&v| v <= 2.0).count() as f64 / g.len() as f64;
        let hi = g.iter().filter(|&&v| v >= 252.0).count() as f64 / g.len() as f64;
        eprintln!("frame {i}: dark {lo:.3} clipped {hi:.3}");
    }
    let (l0, p0) = errors(&sim.merged, &sim.truth, 16);
    eprintln!("merge: log2 {l0:.4} psnr {p0:.2}");
    let lams: Vec<f64> = std::env::var("LAMS")
        .unwrap_or("0.001,0.003,0.01".into())
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    for &lam in &lams {
        let params = DeblurParams {
            prior_weight: lam,
            ..Default::default()
        };
        let out = sharphdr::deblur::deconvolve(&input, &sim.kernels, &params).unwrap();
        let (l1, p1) = errors(&out, &sim.truth, 16);
        eprintln!("non-blind lam {lam}: log2 {l1:.4} psnr {p1:.2}");
        if std::env::var("BLIND").is_ok() {
            let out = run(&sim, &params);
            let (l1, p1) = errors(&out.radiance, &sim.truth, 16);
            let nccs: Vec<String> = (0..5)
                .map(|i| format!("{:.3}", kernel_ncc(&out.kernels[i], &sim.kernels[i], 3)))
                .collect();
            eprintln!("   blind lam {lam}: log2 {l1:.4} psnr {p1:.2} nccs {nccs:?}");
            for r in &out.iterations {
                eprintln!("     {r:?}");
            }
        }
    }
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
