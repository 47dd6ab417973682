//! EXIF orientation: frames stored sideways (a phone's portrait) or mirrored load upright, by
//! both loaders, pixel for pixel as the orientation table says; a portrait bracket merges
//! into an upright result.
use sharphdr::io::{self, orient, Limits};
use sharphdr::pipeline::{load_and_align, AlignRequest};
use sharphdr::progress::Cancel;
use sharphdr::synth::write_frame_oriented;
use sharphdr::{Bracket, Params, Seconds};
use std::path::{Path, PathBuf};

const W: usize = 48;
const H: usize = 32;
const TIMES: [f64; 3] = [0.01, 0.04, 0.16];

/// An upright RGB test scene, no symmetry: a ramp brighter to the right, a dark block in the
/// top-left corner, exposure `t` (JPEG-friendly: smooth, 8x8-aligned edges).
fn upright(t: f64) -> Vec<u8> {
    let mut v = Vec::with_capacity(W * H * 3);
    for y in 0..H {
        for x in 0..W {
            let e = if x < 16 && y < 8 {
                0.3
            } else {
                1.0 + 20.0 * x as f64 / W as f64 + 4.0 * y as f64 / H as f64
            };
            let px = |k: f64| ((e * k * t * 3.0).clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0) as u8;
            v.extend_from_slice(&[px(1.0), px(0.9), px(0.7)]);
        }
    }
    v
}

/// Writes the bracket's frames stored as a camera held by `orient[i]` stores frame `i`.
fn write(dir: &Path, orient: &[u16]) -> Vec<PathBuf> {
    TIMES
        .iter()
        .zip(orient)
        .enumerate()
        .map(|(i, (&t, &o))| {
            let p = dir.join(format!("f{i}.jpg"));
            write_frame_oriented(&p, W, H, &upright(t), t, o).unwrap();
            p
        })
        .collect()
}

/// The file's pixels as stored (the `image` crate applies no orientation), turned by hand
/// by the table of `sharphdr::io::orient` (written out again here).
fn by_hand(path: &Path, o: u16) -> (usize, usize, Vec<u8>) {
    let img = image::open(path).unwrap().to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (ow, oh) = if o >= 5 { (h, w) } else { (w, h) };
    let mut out = Vec::with_capacity(ow * oh * 3);
    for y in 0..oh {
        for x in 0..ow {
            let (sx, sy) = match o {
                1 => (x, y),
                2 => (w - 1 - x, y),
                3 => (w - 1 - x, h - 1 - y),
                4 => (x, h - 1 - y),
                5 => (y, x),
                6 => (y, h - 1 - x),
                7 => (w - 1 - y, h - 1 - x),
                _ => (w - 1 - y, x),
            };
            out.extend_from_slice(&img.get_pixel(sx as u32, sy as u32).0);
        }
    }
    (ow, oh, out)
}

fn codes_u8(b: &Bracket, i: usize) -> Vec<u8> {
    match b.frames()[i].codes.data() {
        sharphdr::image::CodeData::U8(v) => v.clone(),
        _ => panic!("8-bit frames"),
    }
}

fn mean_abs(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&a, &b)| (a as f64 - b as f64).abs())
        .sum::<f64>()
        / a.len() as f64
}

fn both_loaders(paths: &[PathBuf]) -> [Bracket; 2] {
    let plain = io::load_bracket(paths, None).unwrap();
    let overlapped = load_and_align(
        paths,
        None,
        &Limits::default(),
        None,
        false,
        Some(&AlignRequest {
            params: Default::default(),
            reference: None,
        }),
        &Cancel::default(),
    )
    .unwrap();
    assert!(overlapped.alignment.is_some(), "estimated while loading");
    [plain, overlapped.bracket]
}

/// All eight orientations: the frames load upright (W x H) through both loaders, equal to
/// the stored pixels turned by hand, close to the upright scene (JPEG error only) and far
/// from it when the tag is ignored; each frame reports its orientation.
#[test]
fn every_orientation_loads_upright_through_both_loaders() {
    let d = tempfile::tempdir().unwrap();
    for o in 1..=8u16 {
        let dir = d.path().join(format!("o{o}"));
        std::fs::create_dir_all(&dir).unwrap();
        let paths = write(&dir, &[o; 3]);
        let (sw, sh) = image::image_dimensions(&paths[0]).unwrap();
        assert_eq!(
            (sw as usize, sh as usize),
            if orient::swaps_sides(o) {
                (H, W)
            } else {
                (W, H)
            },
            "stored sideways for o {o}"
        );
        for b in both_loaders(&paths) {
            assert_eq!((b.width(), b.height()), (W, H), "o {o}");
            for (i, f) in b.frames().iter().enumerate() {
                assert_eq!(f.orientation(), o);
                let (hw, hh, hand) = by_hand(&f.path, o);
                assert_eq!((hw, hh), (W, H));
                let got = codes_u8(&b, i);
                assert_eq!(got, hand, "o {o} frame {i}: the table, pixel for pixel");
                let truth = upright(TIMES[i]);
                let near = mean_abs(&got, &truth);
                assert!(near < 2.0, "o {o} frame {i}: {near} codes from upright");
                if o != 1 {
                    // ignoring the tag would be far off (where the sizes even match)
                    let stored = image::open(&f.path).unwrap().to_rgb8().into_raw();
                    if !orient::swaps_sides(o) {
                        assert!(mean_abs(&stored, &truth) > 10.0 * near.max(0.5));
                    }
                }
            }
        }
    }
}

/// Frames of one bracket held differently (landscape, portrait both ways, upside down) are
/// each turned upright before their sizes are compared; a frame of another size still fails,
/// naming the orientations.
#[test]
fn mixed_orientations_are_turned_before_the_size_check() {
    let d = tempfile::tempdir().unwrap();
    let paths = write(d.path(), &[6, 1, 8]);
    for b in both_loaders(&paths) {
        assert_eq!((b.width(), b.height()), (W, H));
        let o: Vec<u16> = b.frames().iter().map(|f| f.orientation()).collect();
        assert_eq!(o, [6, 1, 8]);
        for (i, &t) in TIMES.iter().enumerate().take(3) {
            assert!(mean_abs(&codes_u8(&b, i), &upright(t)) < 2.0);
        }
    }
    // a frame whose stored size matches but whose upright size does not
    let odd = d.path().join("odd.jpg");
    let mut rgb = Vec::new();
    for _ in 0..W * H {
        rgb.extend_from_slice(&[90, 90, 90]);
    }
    // stored H x W and upright H x W: not the bracket's W x H
    write_frame_oriented(&odd, H, W, &rgb, 1.0, 1).unwrap();
    let m = io::load_bracket(&[paths[0].clone(), odd], None)
        .unwrap_err()
        .to_string();
    assert!(
        m.contains("frame is 32x48, expected 48x32") && m.contains("EXIF orientation 1 and 6"),
        "{m}"
    );
}

/// A portrait bracket (orientation 6, as a phone stores it) merges into an upright result:
/// W x H, and the same radiance as the bracket stored upright, up to the JPEG error of
/// differently laid out blocks (measured ~1 % in log radiance; the tolerance is 5x that).
#[test]
fn a_portrait_bracket_merges_upright() {
    let d = tempfile::tempdir().unwrap();
    let (d1, d6) = (d.path().join("o1"), d.path().join("o6"));
    std::fs::create_dir_all(&d1).unwrap();
    std::fs::create_dir_all(&d6).unwrap();
    let params = Params {
        no_align: true,
        response_in: Some(sharphdr::ResponseCurve::linear(3)),
        deblur: None,
        ..Params::default()
    };
    let merge = |dir: &Path, o: u16| {
        let b = io::load_bracket(&write(dir, &[o; 3]), Some(&TIMES.map(Seconds))).unwrap();
        sharphdr::reconstruct(b, &params, &mut |_| {})
            .unwrap()
            .radiance
    };
    let (a, b) = (merge(&d1, 1), merge(&d6, 6));
    assert_eq!((b.width(), b.height()), (W, H));
    let g = |img: &sharphdr::Image| img.luminance().data().to_vec();
    let (ga, gb) = (g(&a), g(&b));
    let err = ga
        .iter()
        .zip(&gb)
        .map(|(&x, &y)| ((x.max(1e-6) / y.max(1e-6)).ln()).abs() as f64)
        .sum::<f64>()
        / ga.len() as f64;
    assert!(err < 0.05, "mean |log ratio| {err}");
    // the dark block is in the top-left corner of the result
    let at = |x: usize, y: usize| gb[y * W + x];
    assert!(at(2, 2) * 3.0 < at(20, 2), "{} vs {}", at(2, 2), at(20, 2));
}
