//! Real photographs (`../shared/data`): Debevec's registered memorial frames, whose true motion
//! is zero, scored against his radiance map; the frobisher tripod bracket (the classic path,
//! the library's defaults without deblurring); Levin et al.'s captured shake (the deblurring's
//! kernel), as `../shared/eval/real.py` measures them.

use crate::common;
use sharphdr::score::{score, ScoreParams};
use sharphdr::{io, reconstruct, Params, Seconds, Transform};
use std::path::{Path, PathBuf};

/// `../shared/data` when its memorial stack is there; otherwise [`common::skip`] and `None`.
fn data() -> Option<PathBuf> {
    let d = common::shared_data();
    common::need(d.join("brackets/memorial/exposures.txt"))?;
    Some(d)
}

/// The classic path (no deblurring): what the alignment alone gives.
fn classic() -> Params {
    Params {
        deblur: None,
        ..Params::default()
    }
}

/// The largest displacement of `t` over the corners of a `w` x `h` frame, pixels.
fn worst_motion(t: &Transform, w: usize, h: usize) -> f64 {
    let (s, c) = t.theta_deg.to_radians().sin_cos();
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    [
        (0.0, 0.0),
        (w as f64 - 1.0, 0.0),
        (0.0, h as f64 - 1.0),
        (w as f64 - 1.0, h as f64 - 1.0),
    ]
    .iter()
    .map(|&(x, y)| {
        let (px, py) = (x - cx, y - cy);
        let (qx, qy) = (c * px + s * py + t.dx, -s * px + c * py + t.dy);
        ((qx - px).powi(2) + (qy - py).powi(2)).sqrt()
    })
    .fold(0.0, f64::max)
}

fn memorial(d: &Path, nums: &[u32]) -> (Vec<PathBuf>, Vec<Seconds>) {
    let m = d.join("brackets/memorial");
    let text = std::fs::read_to_string(m.join("exposures.txt")).unwrap();
    let times: std::collections::HashMap<String, f64> = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let mut it = l.split_whitespace();
            (
                it.next().unwrap().to_string(),
                it.next().unwrap().parse().unwrap(),
            )
        })
        .collect();
    nums.iter()
        .map(|n| {
            let f = format!("memorial00{n}.png");
            (m.join(&f), Seconds(times[&f]))
        })
        .unzip()
}

/// Registered frames get no motion (at most 0.5 px at the corners) and score within 0.3 dB
/// PSNR-mu of the unaligned merge against the radiance map. Before the candidates were
/// checked against the identity, frame 0069 was estimated 44 px and 2.5 degrees off and the
/// five-frame merge scored 22.2 dB against the unaligned 39.0.
#[test]
fn memorial_registered_frames_stay_put() {
    let Some(d) = data() else { return };
    let gt = io::read_radiance(&d.join("hdr_gt/memorial.hdr")).unwrap();
    for nums in [&[66u32, 67, 68, 69, 70][..], &[65, 67, 69]] {
        let (paths, times) = memorial(&d, nums);
        let run = |no_align: bool| {
            let b = io::load_bracket(&paths, Some(&times)).unwrap();
            let p = Params {
                no_align,
                ..classic()
            };
            reconstruct(b, &p, &mut |_| {}).unwrap()
        };
        let aligned = run(false);
        let (w, h) = (aligned.radiance.width(), aligned.radiance.height());
        for (i, t) in aligned.alignment.iter().enumerate() {
            let m = worst_motion(t, w, h);
            assert!(
                m <= 0.5,
                "{nums:?} frame {i}: {t:?} moves {m:.2} px (truth 0)"
            );
        }
        // every frame but the reference was checked, and the identity's score reported
        for (i, c) in aligned.alignment_checks.iter().enumerate() {
            assert_eq!(
                c.is_none(),
                i == aligned.reference,
                "{nums:?} frame {i}: {c:?}"
            );
        }
        let a = score(&aligned.radiance, &gt, &ScoreParams::default()).unwrap();
        let u = score(&run(true).radiance, &gt, &ScoreParams::default()).unwrap();
        assert!(
            a.psnr_mu >= u.psnr_mu - 0.3,
            "{nums:?}: PSNR-mu {:.2} aligned, {:.2} unaligned",
            a.psnr_mu,
            u.psnr_mu
        );
    }
}

/// The frobisher tripod bracket's frames (JPEG, EXIF times), by name.
fn frobisher(d: &Path) -> Vec<PathBuf> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(d.join("brackets/frobisher_001"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .collect();
    paths.sort();
    paths
}

/// A tripod bracket (JPEG, EXIF times): at most 0.3 px of motion at the corners.
#[test]
fn frobisher_tripod_bracket_stays_put() {
    let Some(d) = data() else { return };
    let paths = frobisher(&d);
    let b = io::load_bracket(&paths, None).unwrap();
    let (w, h) = (b.width(), b.height());
    let rec = reconstruct(b, &classic(), &mut |_| {}).unwrap();
    for (i, t) in rec.alignment.iter().enumerate() {
        let m = worst_motion(t, w, h);
        assert!(m <= 0.3, "frame {i}: {t:?} moves {m:.2} px");
    }
}

/// A frame of another scene (frobisher's shortest frame mirrored left to right: the same
/// statistics, none of the structure) is left out of the merge with a warning naming it, and
/// the merge equals the two remaining frames'; with only one other frame it is an error
/// naming both.
#[test]
fn a_frame_of_another_scene_is_left_out() {
    use sharphdr::image::{CodeData, Codes};
    let Some(d) = data() else { return };
    let paths = frobisher(&d);
    let mirrored = |b: &mut sharphdr::Bracket| {
        let f = &mut b.frames_mut()[0];
        let (w, h, c) = (f.codes.width(), f.codes.height(), f.codes.n_channels());
        let CodeData::U8(v) = f.codes.data() else {
            panic!("frobisher is 8-bit")
        };
        let mut m = v.clone();
        for y in 0..h {
            for x in 0..w {
                for k in 0..c {
                    m[(y * w + x) * c + k] = v[(y * w + (w - 1 - x)) * c + k];
                }
            }
        }
        f.codes = Codes::new(w, h, c, CodeData::U8(m));
    };
    let mut b = io::load_bracket(&paths, None).unwrap();
    mirrored(&mut b);
    let short = b.frames()[0].path.clone();
    let rec = reconstruct(b, &classic(), &mut |_| {}).unwrap();
    assert_eq!(rec.excluded, vec![0], "{:?}", rec.alignment_checks);
    assert!(
        rec.warnings
            .iter()
            .any(|w| w.contains(&short.display().to_string()) && w.contains("left out")),
        "{:?}",
        rec.warnings
    );
    assert_eq!(rec.alignment.len(), 3);
    // the same as merging the two other frames, against the same reference
    let two = io::load_bracket(&paths[1..], None).unwrap();
    let p2 = Params {
        reference: Some(0),
        ..classic()
    };
    let rec2 = reconstruct(two, &p2, &mut |_| {}).unwrap();
    assert!(rec2.excluded.is_empty());
    assert!(
        rec.radiance == rec2.radiance,
        "the merge differs from the two frames'"
    );
    // the untouched bracket keeps all three
    let b = io::load_bracket(&paths, None).unwrap();
    assert!(reconstruct(b, &classic(), &mut |_| {})
        .unwrap()
        .excluded
        .is_empty());
    // with one other frame: an error naming both
    let mut b = io::load_bracket(&paths[..2], None).unwrap();
    mirrored(&mut b);
    let e = reconstruct(b, &classic(), &mut |_| {}).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, sharphdr::Error::Bracket(_)), "{e:?}");
    for p in &paths[..2] {
        assert!(msg.contains(&p.display().to_string()), "{msg}");
    }
}

/// Levin et al.'s captured shake (`real/levin2009_captured`): the long frame a real shaken
/// photograph, the short frame its tripod-sharp counterpart 2 stops under (codes / 4,
/// rounded), the response linear, no alignment. The long frame's kernel must be found
/// against the recorded one (NCC >= 0.8); the delta, what the first pass gives where it has no
/// equation, scores about 0.4-0.5 against these kernels.
#[test]
fn levin_captured_shake_is_found_two_stops_under() {
    use sharphdr::deblur::{kernel_ncc, DeblurParams};
    use sharphdr::image::{CodeData, Codes};
    use sharphdr::{Bracket, Frame, ResponseCurve};
    let d = common::shared_data().join("real/levin2009_captured");
    let Some(_) = common::need(d.join("gt/im1.png")) else {
        return;
    };
    for (im, k) in [(1, 3), (2, 6)] {
        let sharp = io::load_frame(&d.join(format!("gt/im{im}.png")), Some(Seconds(0.25))).unwrap();
        let long = io::load_frame(
            &d.join(format!("im{im}_kernel{k}_img.png")),
            Some(Seconds(1.0)),
        )
        .unwrap();
        let c = &sharp.codes;
        let CodeData::U8(v) = c.data() else {
            panic!("8-bit frames")
        };
        let quarter: Vec<u8> = v
            .iter()
            .map(|&z| ((z as f32) / 4.0).round() as u8)
            .collect();
        let codes = Codes::new(c.width(), c.height(), c.n_channels(), CodeData::U8(quarter));
        let short = Frame::from_codes("short", 0, codes, Seconds(0.25));
        let n = long.codes.n_channels();
        let b = Bracket::new(vec![short, long]).unwrap();
        let params = Params {
            no_align: true,
            response_in: Some(ResponseCurve::linear(n)),
            deblur: Some(DeblurParams::default()),
            ..Params::default()
        };
        let rec = reconstruct(b, &params, &mut |_| {}).unwrap();
        let truth = crate::deblur_sim::kernel_txt(&d.join(format!("gt/kernel{k}_conv.txt")));
        let ncc = kernel_ncc(&rec.kernels[1], &truth, 4);
        eprintln!("im{im} kernel{k}: NCC {ncc:.3}");
        assert!(ncc >= 0.8, "im{im} kernel{k}: NCC {ncc}");
    }
}
