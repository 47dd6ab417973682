//! The forward model (`synth`) and the scorer (`score`): oracles, properties, and a
//! cross-check of the scorer against `../shared/eval/score.py`.

use sharphdr::image::{Image, Plane};
use sharphdr::score::{self, ScoreParams};
use sharphdr::synth::{self, Curve, SimParams, Truth};
use sharphdr::Transform;
use std::path::Path;

use crate::common::{eval_case, need, python_with, shared_data as data, shared_eval};

/// Reads an RGB float image with the `image` crate (independent of `sharphdr::io`).
fn read_rgb(path: &Path) -> Image {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let rgb = img.to_rgb32f();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let raw = rgb.into_raw();
    Image::from_planes(
        (0..3)
            .map(|c| Plane::from_vec(w, h, raw.iter().skip(c).step_by(3).cloned().collect()))
            .collect(),
    )
}

/// Writes a little-endian RGB PFM (bottom row first), which hdrio.py reads exactly.
fn write_pfm(path: &Path, img: &Image) {
    let (w, h) = (img.width(), img.height());
    let mut out = format!("PF\n{w} {h}\n-1.0\n").into_bytes();
    for y in (0..h).rev() {
        for x in 0..w {
            for c in 0..3 {
                out.extend_from_slice(&img.channels[c].get(x, y).to_le_bytes());
            }
        }
    }
    std::fs::write(path, out).unwrap();
}

/// A smooth positive test radiance: low-frequency sinusoids (periods >= 15 px), so that
/// bilinear sampling of it is accurate to well under one 8-bit code.
fn smooth_scene(w: usize, h: usize) -> Image {
    let f = |c: usize| {
        Plane::from_fn(w, h, move |x, y| {
            let (x, y) = (x as f32, y as f32);
            1.0 + 0.5 * (x / 5.0 + c as f32).sin() * (y / 7.0).cos()
                + 0.3 * ((x + 2.0 * y) / 11.0).sin()
        })
    };
    Image::from_planes(vec![f(0), f(1), f(2)])
}

fn quiet(frames: usize, curve: Curve) -> SimParams {
    SimParams {
        frames,
        curve,
        max_shift_px: 0.0,
        max_theta_deg: 0.0,
        noise: false,
        ..SimParams::default()
    }
}

#[test]
fn noiseless_static_frames_follow_the_analytic_formula() {
    let (w, h) = (64, 48);
    let gt = smooth_scene(w, h);
    let g = 2.2;
    let sim = synth::simulate(&gt, &quiet(5, Curve::gamma(g).unwrap())).unwrap();
    // the metering, recomputed independently: reference = middle frame, log-average -> 0.18
    let lum: Vec<f64> = (0..w * h)
        .map(|i| {
            0.2126 * gt.channels[0].data()[i] as f64
                + 0.7152 * gt.channels[1].data()[i] as f64
                + 0.0722 * gt.channels[2].data()[i] as f64
        })
        .collect();
    let logavg = (lum.iter().map(|l| l.ln()).sum::<f64>() / lum.len() as f64).exp();
    let times: Vec<f64> = (0..5).map(|i| 2f64.powi(i - 9)).collect();
    assert_eq!(sim.times, times);
    let scale = 0.18 / (logavg * times[2]);
    let mut clipped = 0;
    for (i, fr) in sim.frames.iter().enumerate() {
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    let e = gt.channels[c].get(x, y) as f64 * scale * times[i];
                    let want = (255.0 * e.clamp(0.0, 1.0).powf(1.0 / g)).round() as u8;
                    clipped += usize::from(want == 255);
                    assert_eq!(
                        fr.rgb[(y * w + x) * 3 + c],
                        want,
                        "frame {i} ({x},{y}) c{c}"
                    );
                }
            }
        }
    }
    // the longest frames do clip somewhere, so the clip path is exercised too
    assert!(clipped > 0);
    // the truth records what was done
    assert_eq!(sim.truth.reference, 2);
    assert_eq!(sim.truth.size, [w, h]);
    assert!(sim
        .truth
        .frames
        .iter()
        .all(|f| f.dx == 0.0 && f.kernel == vec![vec![1.0]]));
    let s = &sim.truth.curve_samples;
    assert_eq!(s.len(), 1024);
    assert!((s[512] - (512.0f64 / 1023.0).powf(1.0 / g)).abs() < 1e-12);
    // gt is the metered radiance
    let r = sim.gt.channels[1].get(10, 20) as f64 / (gt.channels[1].get(10, 20) as f64 * scale);
    assert!((r - 1.0).abs() < 1e-6);
}

#[test]
fn shake_kernels_sum_to_one_and_are_centred() {
    let lengths = [0.3, 1.0, 2.0, 4.0, 7.0, 11.0, 17.0, 27.0];
    let ks = synth::shake_kernels(&lengths, 42);
    for (k, &l) in ks.iter().zip(&lengths) {
        assert_eq!(k.width(), k.height());
        assert_eq!(k.width() % 2, 1);
        let s: f64 = k.data().iter().sum();
        assert!((s - 1.0).abs() < 1e-12, "sum {s}");
        assert!(k.data().iter().all(|&v| v >= 0.0));
        // centre_kernel shifts by whole pixels, so the centroid is within half a pixel
        let (cx, cy) = synth::kernel_centroid(k);
        let c = (k.width() / 2) as f64;
        assert!(
            (cx - c).abs() <= 0.5 + 1e-9 && (cy - c).abs() <= 0.5 + 1e-9,
            "{cx},{cy}"
        );
        // the extent is about the requested length (the path spans l pixels; the bilinear
        // splat adds at most one)
        if l > 0.5 {
            let n = k.width();
            let cols: Vec<usize> = (0..n)
                .filter(|&x| (0..n).any(|y| k.get(x, y) > 0.0))
                .collect();
            let rows: Vec<usize> = (0..n)
                .filter(|&y| (0..n).any(|x| k.get(x, y) > 0.0))
                .collect();
            let ext = (cols.last().unwrap() - cols[0]).max(rows.last().unwrap() - rows[0]);
            assert!(
                (ext as f64) <= l.ceil() + 1.0 && (ext as f64) >= l.floor() - 1.0,
                "{l}: {ext}"
            );
        } else {
            assert_eq!(k.width(), 3);
            assert_eq!(k.get(1, 1), 1.0);
        }
    }
    // deterministic from the seed, and the seed matters
    assert_eq!(ks, synth::shake_kernels(&lengths, 42));
    assert_ne!(ks, synth::shake_kernels(&lengths, 43));
}

#[test]
fn levin_kernels_load_and_sum_to_one() {
    if need(data().join("kernels")).is_none() {
        return;
    }
    for i in 1..=8 {
        let p = data().join(format!("kernels/levin2009/levin09_kernel{i}.txt"));
        let k = synth::load_kernel(&p).unwrap();
        assert!((k.data().iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(k.width() >= 13);
    }
    let p = data().join("kernels/lai2016/kernel_01.png");
    let k = synth::load_kernel(&p).unwrap();
    assert!((k.data().iter().sum::<f64>() - 1.0).abs() < 1e-12);
    // errors name the file
    let e = synth::load_kernel(Path::new("/nonexistent/k.txt")).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/k.txt"));
}

#[test]
fn blur_with_a_shifted_delta_moves_the_image() {
    // a kernel with its only mass one pixel right of the origin shifts content right by one
    let (w, h) = (40, 30);
    let gt = smooth_scene(w, h);
    let mut k = Plane::new(3, 3);
    k.set(2, 1, 1.0);
    let mut p = quiet(2, Curve::gamma(1.0).unwrap());
    p.kernels = vec![k.clone(), k];
    p.stops = 0.5;
    let sim = synth::simulate(&gt, &p).unwrap();
    let t = sim.times[0];
    for y in 0..h {
        for x in 1..w {
            let want = (255.0 * (sim.gt.channels[0].get(x - 1, y) as f64 * t).min(1.0)).round();
            let got = sim.frames[0].rgb[(y * w + x) * 3] as f64;
            // f32 storage of gt vs the f64 render: at most one code on a .5 boundary
            assert!((got - want).abs() <= 1.0, "({x},{y}) {got} vs {want}");
        }
    }
}

/// Mean |frame code / 255 / t - gt sampled at the inverse map of `tr`| over the interior.
fn convention_error(sim: &synth::Simulation, tr: &Transform) -> f64 {
    let (w, h) = (sim.width, sim.height);
    let t = sim.times[0];
    let (s, co) = tr.theta_deg.to_radians().sin_cos();
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (mut sum, mut n) = (0.0, 0);
    for y in 12..h - 12 {
        for x in 12..w - 12 {
            // frame pixel q = A (p - c) + c + d  =>  p = A^T (q - c - d) + c
            let (qx, qy) = (x as f64 - cx - tr.dx, y as f64 - cy - tr.dy);
            let px = co * qx - s * qy + cx;
            let py = s * qx + co * qy + cy;
            let Some(e) = sim.gt.channels[1].sample_bilinear(px as f32, py as f32) else {
                continue;
            };
            let code = sim.frames[0].rgb[(y * w + x) * 3 + 1] as f64;
            sum += (code / 255.0 - e as f64 * t).abs();
            n += 1;
        }
    }
    sum / n as f64
}

#[test]
fn rigid_motion_follows_the_alignment_convention() {
    let (w, h) = (160, 120);
    let gt = smooth_scene(w, h);
    let tr = Transform {
        dx: 5.3,
        dy: -3.2,
        theta_deg: 2.0,
    };
    let mut p = quiet(3, Curve::gamma(1.0).unwrap());
    p.motion = Some(vec![tr, Transform::default(), Transform::default()]);
    let sim = synth::simulate(&gt, &p).unwrap();
    assert_eq!(sim.truth.frames[0].dx, 5.3);
    let right = convention_error(&sim, &tr);
    let wrong_sign = convention_error(
        &sim,
        &Transform {
            theta_deg: -2.0,
            ..tr
        },
    );
    let wrong_shift = convention_error(
        &sim,
        &Transform {
            dx: -5.3,
            dy: 3.2,
            ..tr
        },
    );
    // right: quantisation (<= 0.5/255 ~ 0.002) plus bilinear-vs-bicubic error on a smooth
    // scene; each wrong convention displaces content by pixels, i.e. errors of 0.01 and more
    assert!(right < 0.003, "right {right}");
    assert!(wrong_sign > 4.0 * right, "{wrong_sign} vs {right}");
    assert!(wrong_shift > 4.0 * right, "{wrong_shift} vs {right}");
}

#[test]
fn simulation_is_deterministic_across_thread_counts() {
    let gt = smooth_scene(120, 90);
    let mut p = SimParams {
        frames: 3,
        seed: 7,
        ..SimParams::default()
    };
    p.kernels = synth::shake_kernels(&[1.0, 3.0, 9.0], 7);
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| synth::simulate(&gt, &p).unwrap())
    };
    let (a, b) = (run(1), run(2));
    for (fa, fb) in a.frames.iter().zip(&b.frames) {
        assert_eq!(fa.rgb, fb.rgb);
    }
    assert_eq!(a.truth, b.truth);
    // motion is random but bounded, and the reference does not move
    assert!(a
        .truth
        .frames
        .iter()
        .all(|f| f.dx.abs() <= 8.0 && f.theta_deg.abs() <= 0.5));
    assert_eq!(a.truth.frames[1].dx, 0.0);
    assert!(a.truth.frames[0].dx != 0.0);
    // noise is there: a different seed changes the codes
    p.seed = 8;
    let c = synth::simulate(&gt, &p).unwrap();
    assert_ne!(a.frames[1].rgb, c.frames[1].rgb);
}

#[test]
fn bad_parameters_are_refused() {
    let gt = smooth_scene(20, 20);
    let bad = |p: SimParams| synth::simulate(&gt, &p).unwrap_err();
    assert!(bad(SimParams {
        frames: 1,
        ..SimParams::default()
    })
    .is_usage());
    assert!(bad(SimParams {
        stops: 0.0,
        ..SimParams::default()
    })
    .is_usage());
    assert!(bad(SimParams {
        kernels: vec![synth::delta_kernel()],
        ..SimParams::default()
    })
    .is_usage());
    assert!(Curve::gamma(-1.0).is_err());
    if need(data().join("crf")).is_none() {
        return;
    }
    let e = Curve::dorf(
        500,
        &data().join("crf/dorf_201_brightness.txt"),
        &data().join("crf/dorf_201_irradiance_axis.txt"),
    )
    .unwrap_err();
    assert!(e.to_string().contains("0..=200"), "{e}");
}

#[test]
fn dorf_curve_matches_the_table() {
    if need(data().join("crf")).is_none() {
        return;
    }
    let c = Curve::dorf(
        50,
        &data().join("crf/dorf_201_brightness.txt"),
        &data().join("crf/dorf_201_irradiance_axis.txt"),
    )
    .unwrap();
    assert_eq!(c.name, "dorf50");
    let s = c.samples(1024);
    assert_eq!(s[0], 0.0);
    assert!((s[1023] - 1.0).abs() < 1e-6);
    assert!(s.windows(2).all(|w| w[1] >= w[0]));
    // forward.py's curve_samples for dorf10 (the StillLife-static5 case) agree
    if let Some(case) = eval_case("StillLife-static5") {
        let truth = Truth::read(&case.join("truth.json")).unwrap();
        let c10 = Curve::dorf(
            10,
            &data().join("crf/dorf_201_brightness.txt"),
            &data().join("crf/dorf_201_irradiance_axis.txt"),
        )
        .unwrap();
        let ours = c10.samples(1024);
        let worst = ours
            .iter()
            .zip(&truth.curve_samples)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        // the same numpy-interp of the same table: only last-bit differences
        assert!(worst < 1e-12, "{worst}");
    }
}

fn stilllife_gt() -> Option<(Image, Truth)> {
    let dir = eval_case("StillLife-static5")?;
    Some((
        read_rgb(&dir.join("gt.exr")),
        Truth::read(&dir.join("truth.json")).unwrap(),
    ))
}

fn shifted(img: &Image, dx: i64, dy: i64) -> Image {
    // result(x + dx, y + dy) = img(x, y), edges clamped
    let (w, h) = (img.width() as i64, img.height() as i64);
    Image::from_planes(
        img.channels
            .iter()
            .map(|p| {
                Plane::from_fn(w as usize, h as usize, |x, y| {
                    let sx = (x as i64 - dx).clamp(0, w - 1) as usize;
                    let sy = (y as i64 - dy).clamp(0, h - 1) as usize;
                    p.get(sx, sy)
                })
            })
            .collect(),
    )
}

#[test]
fn score_of_truth_against_itself_scaled_and_shifted() {
    let Some((gt, truth)) = stilllife_gt() else {
        return;
    };
    let params = ScoreParams {
        lum_range: Some(score::measurable_range(&truth)),
        ..ScoreParams::default()
    };
    let s = score::score(&gt, &gt, &params).unwrap();
    assert_eq!(s.psnr_mu, 120.0); // mse floored at 1e-12
    assert!((s.ssim_mu - 1.0).abs() < 1e-12);
    assert_eq!(s.log2_rmse, 0.0);
    assert_eq!(s.shift, [0, 0]);
    assert!((s.detail_ratio - 1.0).abs() < 1e-12);
    assert_eq!(s.highlight_holes, 0.0);
    // a global scale is fitted away (power of two: exact in floating point)
    let scaled = Image::from_planes(gt.channels.iter().map(|p| p.map(|v| v * 8.0)).collect());
    let s8 = score::score(&scaled, &gt, &params).unwrap();
    assert_eq!(s8.scale_log2, 3.0);
    assert_eq!(s8.psnr_mu, 120.0);
    assert!((s8.ssim_mu - 1.0).abs() < 1e-12);
    // ... and a non-power-of-two one up to rounding
    let s3 = score::score(
        &Image::from_planes(gt.channels.iter().map(|p| p.map(|v| v * 3.7)).collect()),
        &gt,
        &params,
    )
    .unwrap();
    assert!((s3.scale_log2 - 3.7f64.log2()).abs() < 1e-6);
    assert!(s3.psnr_mu > 100.0 && s3.log2_rmse < 1e-6);
    // a shifted result: the search finds the shift
    let sh = score::score(&shifted(&gt, 2, -1), &gt, &params).unwrap();
    assert_eq!(sh.shift, [2, -1]);
    assert_eq!(sh.psnr_mu, 120.0);
    // NaN pixels are counted and treated as black
    let mut nan = gt.clone();
    nan.channels[0].set(100, 100, f32::NAN);
    nan.channels[2].set(300, 200, f32::INFINITY);
    let sn = score::score(&nan, &gt, &params).unwrap();
    assert_eq!(sn.nonfinite, 2);
    assert!(sn.psnr_mu < 120.0 && sn.psnr_mu > 60.0);
    // a wrong size is refused
    let small = Image::new(10, 10, 3);
    assert!(score::score(&small, &gt, &params).is_err());
}

/// A deterministic perturbation of a radiance image: a scale, a one-pixel shift, a gentle
/// 3-tap blur, and multiplicative noise of a few percent.
fn perturbed(gt: &Image) -> Image {
    let (w, h) = (gt.width(), gt.height());
    let mut state = 12345u64;
    let mut rnd = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    let mut planes = Vec::new();
    for p in &gt.channels {
        let mut q = Plane::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let sx = |d: i64| (x as i64 - 1 + d).clamp(0, w as i64 - 1) as usize;
                let sy = (y as i64 + 1).clamp(0, h as i64 - 1) as usize;
                let v = 0.25 * p.get(sx(-1), sy) + 0.5 * p.get(sx(0), sy) + 0.25 * p.get(sx(1), sy);
                q.set(x, y, v * 2.3 * (1.0 + 0.08 * rnd() as f32));
            }
        }
        planes.push(q);
    }
    Image::from_planes(planes)
}

#[test]
fn score_agrees_with_score_py() {
    let Some((gt, truth)) = stilllife_gt() else {
        return;
    };
    if !python_with(&["numpy", "cv2", "skimage", "OpenEXR"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let res = perturbed(&gt);
    let rpath = dir.path().join("result.pfm");
    write_pfm(&rpath, &res);
    let case = eval_case("StillLife-static5").unwrap();
    let (gpath, tpath) = (case.join("gt.exr"), case.join("truth.json"));
    let script = format!(
        "import sys, json; sys.path.insert(0, {eval:?}); import hdrio, score\n\
         gt = hdrio.read_hdr({g:?}); r = hdrio.read_hdr({r:?})\n\
         t = json.load(open({t:?}))\n\
         a = score.score(r, gt, lum_range=score.measurable_range(t))\n\
         b = score.score(r, gt)\n\
         print(json.dumps([a, b]))",
        eval = shared_eval().to_string_lossy(),
        g = gpath.to_string_lossy(),
        r = rpath.to_string_lossy(),
        t = tpath.to_string_lossy(),
    );
    let out = std::process::Command::new("python3")
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "score.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let with_truth = ScoreParams {
        lum_range: Some(score::measurable_range(&truth)),
        ..ScoreParams::default()
    };
    for (p, params) in py.iter().zip([with_truth, ScoreParams::default()]) {
        let s = score::score(&res, &gt, &params).unwrap();
        let f = |k: &str| p[k].as_f64().unwrap();
        eprintln!(
            "rust psnr_mu {:.6} ssim_mu {:.6} log2_rmse {:.6}; |rust - python| {:.1e} {:.1e} {:.1e}",
            s.psnr_mu,
            s.ssim_mu,
            s.log2_rmse,
            (s.psnr_mu - f("psnr_mu")).abs(),
            (s.ssim_mu - f("ssim_mu")).abs(),
            (s.log2_rmse - f("log2_rmse")).abs()
        );
        // the brief asks for 0.01 dB / 1e-3 / 1e-3; both sides compute the same float64
        // arithmetic in a different order (measured differences ~1e-14), so assert 1e-9
        assert!((s.psnr_mu - f("psnr_mu")).abs() < 1e-9, "psnr");
        assert!((s.ssim_mu - f("ssim_mu")).abs() < 1e-9, "ssim");
        assert!((s.log2_rmse - f("log2_rmse")).abs() < 1e-9, "log2");
        assert!((s.scale_log2 - f("scale_log2")).abs() < 1e-6, "scale");
        assert!((s.detail_ratio - f("detail_ratio")).abs() < 1e-6, "detail");
        assert!(
            (s.highlight_holes - f("highlight_holes")).abs() < 1e-9,
            "holes"
        );
        assert_eq!(
            [s.shift[0] as i64, s.shift[1] as i64],
            [
                p["shift"][0].as_i64().unwrap(),
                p["shift"][1].as_i64().unwrap()
            ]
        );
    }
}

#[test]
fn curve_error_agrees_with_score_py() {
    let Some(case) = eval_case("StillLife-static5") else {
        return;
    };
    let truth = Truth::read(&case.join("truth.json")).unwrap();
    // a gamma-2.0 response in the CSV form
    let mut csv = String::from("code,red,green,blue\n");
    for z in 0..256 {
        let e = ((z as f64).max(0.5) / 128.0).powf(2.0);
        csv.push_str(&format!("{z},{e:.9e},{e:.9e},{e:.9e}\n"));
    }
    let ours = score::curve_error(&csv, Path::new("r.csv"), &truth).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("r.csv");
    std::fs::write(&p, &csv).unwrap();
    let script = format!(
        "import sys, json; sys.path.insert(0, {e:?}); import score\n\
         print(score.curve_error({p:?}, json.load(open({t:?}))))",
        e = shared_eval().to_string_lossy(),
        p = p.to_string_lossy(),
        t = case.join("truth.json").to_string_lossy()
    );
    if !python_with(&["numpy"]) {
        return;
    }
    let out = std::process::Command::new("python3")
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "score.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: f64 = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap();
    assert!((ours - py).abs() < 1e-9, "{ours} vs {py}");
    assert!(ours > 0.05); // gamma 2 is not DoRF 10
}
