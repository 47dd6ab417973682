//! `sharphdr tonemap`: formats and bit depths, operators and controls, non-finite pixels,
//! progress and timings on stderr, exit codes.

use sharphdr::tonemap::{self, Encoding, LocalParams, Operator, ReinhardParams};
use sharphdr::{Image, Plane};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sharphdr"))
        .args(args)
        .output()
        .expect("run sharphdr")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A high-contrast scene: a textured interior (about 1) and a textured window 2^10 brighter.
fn scene(w: usize, h: usize) -> Image {
    let f = |k: f32| {
        Plane::from_fn(w, h, |x, y| {
            let t = 1.0 + 0.5 * ((x / 4 + y / 4) % 2) as f32;
            k * t * if x >= w * 2 / 3 { 1024.0 } else { 1.0 }
        })
    };
    Image::from_planes(vec![f(0.9), f(1.0), f(0.7)])
}

fn write_exr(dir: &Path, img: &Image) -> PathBuf {
    let p = dir.join("in.exr");
    sharphdr::io::write_radiance(&p, img, &Default::default()).unwrap();
    p
}

/// A PFM (RGB, little endian) written by hand, so that it can hold NaN and infinities.
fn write_pfm(path: &Path, w: usize, h: usize, px: impl Fn(usize, usize) -> [f32; 3]) {
    let mut b = format!("PF\n{w} {h}\n-1.0\n").into_bytes();
    for y in (0..h).rev() {
        for x in 0..w {
            for v in px(x, y) {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    std::fs::write(path, b).unwrap();
}

fn mean_u8(p: &Path) -> f64 {
    let img = image::open(p).unwrap().into_rgb8();
    img.as_raw().iter().map(|&v| v as f64).sum::<f64>() / img.as_raw().len() as f64
}

#[test]
fn writes_png_jpeg_and_16_bit_tiff() {
    let d = tempfile::tempdir().unwrap();
    let inp = write_exr(d.path(), &scene(96, 48));
    for (name, color) in [
        ("o.png", image::ColorType::Rgb8),
        ("o.jpg", image::ColorType::Rgb8),
        ("o.tif", image::ColorType::Rgb16),
        ("o16.png", image::ColorType::Rgb16),
    ] {
        let out = d.path().join(name);
        let mut args = vec!["tonemap", s(&inp), "-o", s(&out)];
        if name == "o16.png" {
            args.extend(["--bits", "16"]);
        }
        let o = run(&args);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let img = image::open(&out).unwrap();
        assert_eq!((img.width(), img.height()), (96, 48), "{name}");
        assert_eq!(img.color(), color, "{name}");
    }
    // the 16-bit TIFF carries more than 256 distinct levels where the 8-bit PNG cannot
    let t = image::open(d.path().join("o.tif")).unwrap().into_rgb16();
    let p = image::open(d.path().join("o.png")).unwrap().into_rgb8();
    // same picture: the TIFF's top byte is the PNG within rounding
    for (a, b) in t.as_raw().iter().zip(p.as_raw()) {
        assert!((((*a as f64) / 257.0) - *b as f64).abs() <= 1.0);
    }
    // no temporary files left beside the outputs
    let names: Vec<String> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.contains(".tmp")), "{names:?}");
}

#[test]
fn reads_hdr_and_pfm_too() {
    let d = tempfile::tempdir().unwrap();
    let img = scene(40, 20);
    for ext in ["hdr", "pfm"] {
        let inp = d.path().join(format!("in.{ext}"));
        sharphdr::io::write_radiance(&inp, &img, &Default::default()).unwrap();
        let out = d.path().join(format!("{ext}.png"));
        let o = run(&["tonemap", s(&inp), "-o", s(&out)]);
        assert!(o.status.success(), "{ext}: {}", stderr(&o));
        assert!(mean_u8(&out) > 20.0);
    }
}

#[test]
fn exposure_gamma_and_operator_controls_act() {
    let d = tempfile::tempdir().unwrap();
    let inp = write_exr(d.path(), &scene(96, 48));
    let go = |name: &str, extra: &[&str]| {
        let out = d.path().join(name);
        let mut args = vec!["tonemap", s(&inp), "-o", s(&out)];
        args.extend_from_slice(extra);
        let o = run(&args);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        mean_u8(&out)
    };
    let base = go("base.png", &[]);
    let brighter = go("plus1.png", &["--exposure", "1"]);
    let darker = go("minus1.png", &["--exposure", "-1"]);
    let linear = go("lin.png", &["--gamma", "1"]);
    let reinhard = go("r.png", &["--operator", "reinhard"]);
    let reinhard_up = go("r1.png", &["--operator", "reinhard", "--exposure", "1"]);
    // one stop more or less moves the mean by several codes (a stop is far more than rounding)
    assert!(
        brighter > base + 5.0 && darker < base - 5.0,
        "{darker} {base} {brighter}"
    );
    // a linear encoding is darker than sRGB for every value in (0, 1)
    assert!(linear < base - 5.0, "{linear} vs {base}");
    assert!(reinhard_up > reinhard + 5.0);
    assert!(
        (reinhard - base).abs() > 1.0,
        "the operators gave the same picture"
    );
}

#[test]
fn photographic_operator_is_the_default_and_keeps_window_texture() {
    let img = scene(96, 48);
    assert_eq!(
        Operator::default(),
        Operator::Photographic(tonemap::PhotoParams::default())
    );
    // the window in the photographic operator's highlight shoulder: its 1.5x texture about
    // 25 green codes (the local operator's ~35)
    let local = tonemap::encode_u8(&Operator::default().apply(&img), Encoding::Srgb);
    assert_eq!(local, tonemap::preview(&img));
    let global = tonemap::encode_u8(
        &Operator::Reinhard(ReinhardParams::default()).apply(&img),
        Encoding::Srgb,
    );
    // spread of green codes inside the window (x >= 64)
    let spread = |v: &[u8]| {
        let g: Vec<u8> = (4..44)
            .flat_map(|y| (68..92).map(move |x| (y, x)))
            .map(|(y, x)| v[(y * 96 + x) * 3 + 1])
            .collect();
        *g.iter().max().unwrap() as i32 - *g.iter().min().unwrap() as i32
    };
    assert!(
        spread(&local) > spread(&global) + 10,
        "{} vs {}",
        spread(&local),
        spread(&global)
    );
    let _ = LocalParams::default();
}

#[test]
fn non_finite_pixels_fail_by_default_and_are_cleaned_on_request() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("bad.pfm");
    write_pfm(&inp, 16, 8, |x, y| match (x, y) {
        (3, 2) => [f32::NAN, 1.0, 1.0],
        (5, 6) => [1.0, f32::INFINITY, 1.0],
        _ => [0.5, 0.5, 0.5],
    });
    let out = d.path().join("o.png");
    let o = run(&["tonemap", s(&inp), "-o", s(&out)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("bad.pfm") && e.contains("1 NaN and 1 infinite"),
        "{e}"
    );
    assert!(e.contains("x=3, y=2"), "{e}");
    assert!(e.contains("--nonfinite clean"), "{e}");
    assert!(!out.exists(), "no output on failure");

    let o = run(&["tonemap", s(&inp), "-o", s(&out), "--nonfinite", "clean"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("warning:") && stderr(&o).contains("painted black"));
    let img = image::open(&out).unwrap().into_rgb8();
    assert_eq!(img.get_pixel(3, 2).0, [0, 0, 0]);
    assert!(img.get_pixel(0, 0).0[1] > 50);

    // --quiet silences the warning
    let o = run(&[
        "tonemap",
        s(&inp),
        "-o",
        s(&out),
        "--nonfinite",
        "clean",
        "--quiet",
    ]);
    assert!(o.status.success());
    assert!(stderr(&o).is_empty(), "{}", stderr(&o));
}

#[test]
fn usage_errors_exit_2() {
    let d = tempfile::tempdir().unwrap();
    let inp = write_exr(d.path(), &scene(16, 8));
    let cases: &[(&[&str], &str)] = &[
        (&["-o", "x.bmp"], "expected .png, .jpg or .tif"),
        (&["-o", "x.jpg", "--bits", "16"], "JPEG holds 8 bits only"),
        (&["-o", "x.png", "--bits", "12"], "expected 8 or 16"),
        (&["-o", "x.png", "--gamma", "0"], "--gamma 0"),
        (&["-o", "x.png", "--detail", "9"], "--detail 9"),
        (&["-o", "no/such/dir/x.png"], "does not exist"),
    ];
    for (extra, msg) in cases {
        let mut args = vec!["tonemap", s(&inp)];
        args.extend_from_slice(extra);
        let o = run(&args);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(msg), "{extra:?}: {}", stderr(&o));
    }
    // a missing input is the data's fault: exit 1, naming the file
    let o = run(&["tonemap", "/no/such.exr", "-o", s(&d.path().join("x.png"))]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("/no/such.exr"));
}

#[test]
fn timings_table_and_no_bars_when_stderr_is_not_a_terminal() {
    let d = tempfile::tempdir().unwrap();
    let inp = write_exr(d.path(), &scene(64, 32));
    let out = d.path().join("o.png");
    let o = run(&["tonemap", s(&inp), "-o", s(&out), "--timings"]);
    assert!(o.status.success());
    let e = stderr(&o);
    // stderr is a pipe here: no bar, no carriage returns, but the table
    assert!(
        !e.contains('\r') && !e.contains("[#") && !e.contains("ETA"),
        "{e}"
    );
    for stage in ["stage", "read", "tonemap", "write", "sum", "wall"] {
        assert!(
            e.lines().any(|l| l.starts_with(stage)),
            "{stage} missing: {e}"
        );
    }
    let o = run(&["tonemap", s(&inp), "-o", s(&out)]);
    assert!(stderr(&o).is_empty(), "{}", stderr(&o));
}
