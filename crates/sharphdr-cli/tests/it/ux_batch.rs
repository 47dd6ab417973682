//! `sharphdr batch`: grouping, keep-going past a bad bracket, the summary, resuming.
use std::path::Path;
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sharphdr"))
}

/// Interleaved 8-bit RGB of a smooth field + texture seen at exposure `t` (gamma 2.2).
fn frame_rgb(w: usize, h: usize, t: f64, seed: f64) -> Vec<u8> {
    let mut v = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let e = 0.02
                * (1.0 + 30.0 * (x as f64 / w as f64))
                * (1.2 + ((x as f64 * 0.7 + seed).sin() * (y as f64 * 0.45).cos()));
            for k in [0.9, 1.0, 0.8] {
                let c = (e * k * t * 8.0).clamp(0.0, 1.0).powf(1.0 / 2.2);
                v.push((c * 255.0).round() as u8);
            }
        }
    }
    v
}

/// Writes a JPEG bracket with EXIF exposure times (sharphdr::synth::write_frame).
fn jpeg_bracket(dir: &Path, prefix: &str, times: &[f64]) {
    for (i, &t) in times.iter().enumerate() {
        let p = dir.join(format!("{prefix}{i}.jpg"));
        sharphdr::synth::write_frame(&p, 64, 48, &frame_rgb(64, 48, t, i as f64), t).unwrap();
    }
}

fn batch(dir: &Path, out: &Path, extra: &[&str]) -> Output {
    bin()
        .arg("batch")
        .arg(dir)
        .arg("-o")
        .arg(out)
        .args(["--no-deblur", "--threads", "2"])
        .args(extra)
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn groups_by_exposure_pattern_keeps_going_and_resumes() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    let out = d.path().join("out");
    std::fs::create_dir(&inp).unwrap();
    let times = [0.25, 1.0, 4.0];
    jpeg_bracket(&inp, "a", &times);
    jpeg_bracket(&inp, "b", &times);
    jpeg_bracket(&inp, "c", &times);
    // c1 is corrupt: its middle is gone (no EXIF time either, so it stays in bracket c)
    let c1 = inp.join("c1.jpg");
    let bytes = std::fs::read(&c1).unwrap();
    std::fs::write(&c1, &bytes[bytes.len() / 2..]).unwrap();

    let o = batch(&inp, &out, &[]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("3 bracket(s): 2 merged, 0 skipped (already complete), 1 failed"),
        "{t}"
    );
    assert!(t.contains("FAILED   c0.exr") && t.contains("c1.jpg"), "{t}");
    for s in ["a0", "b0"] {
        for ext in ["exr", "jpg", "params.toml"] {
            assert!(out.join(format!("{s}.{ext}")).is_file(), "{s}.{ext}: {t}");
        }
    }
    assert!(!out.join("c0.exr").exists());
    let hdr = image::open(out.join("a0.jpg")).unwrap();
    assert_eq!((hdr.width(), hdr.height()), (64, 48));
    let mtime = |p: &Path| std::fs::metadata(p).unwrap().modified().unwrap();
    let before = mtime(&out.join("a0.exr"));

    // second run: the two complete brackets are skipped, the bad one fails again
    let o = batch(&inp, &out, &[]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("0 merged, 2 skipped (already complete), 1 failed"),
        "{t}"
    );
    assert_eq!(
        before,
        mtime(&out.join("a0.exr")),
        "a skipped output was rewritten"
    );

    // without the bad bracket everything is skipped and the run succeeds
    for i in 0..3 {
        std::fs::remove_file(inp.join(format!("c{i}.jpg"))).unwrap();
    }
    let o = batch(&inp, &out, &[]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(0), "{t}");
    assert!(t.contains("2 bracket(s): 0 merged, 2 skipped"), "{t}");

    // an input newer than its output makes the bracket run again
    std::thread::sleep(std::time::Duration::from_millis(20));
    jpeg_bracket(&inp, "b", &times);
    let o = batch(&inp, &out, &[]);
    let t = text(&o);
    assert!(t.contains("1 merged, 1 skipped"), "{t}");
}

#[test]
fn fixed_groups_with_times_for_pngs_and_memory_limit() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    let out = d.path().join("out");
    std::fs::create_dir(&inp).unwrap();
    // PNGs have no EXIF: --times is applied to each group of 3, in name order
    for (i, t) in [0.25, 1.0, 4.0, 0.25, 1.0, 4.0].iter().enumerate() {
        let img = image::RgbImage::from_raw(64, 48, frame_rgb(64, 48, *t, 0.0)).unwrap();
        img.save(inp.join(format!("p{i}.png"))).unwrap();
    }
    // a budget for one bracket (the library's estimate is about 100 MiB for these: its fixed
    // overhead) forces one at a time; the result is the same
    let o = batch(&inp, &out, &["--times", "1/4,1,4", "--max-memory", "150M"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("1 at once"), "{t}");
    assert!(t.contains("2 merged"), "{t}");
    let one = std::fs::read(out.join("p0.exr")).unwrap();
    assert!(out.join("p3.exr").is_file());

    let out2 = d.path().join("out2");
    let o = batch(&inp, &out2, &["--group", "3", "--times", "1/4,1,4"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("2 at once"), "{t}");
    assert_eq!(one, std::fs::read(out2.join("p0.exr")).unwrap());

    // --group disagreeing with --times is a usage error
    let o = batch(&inp, &out2, &["--group", "2", "--times", "1/4,1,4"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}

use crate::metadata;

/// A JPEG with DateTimeOriginal `date` and ExposureTime `t`.
fn dated_jpeg(p: &Path, t: f64, date: &str) {
    use image::ImageEncoder;
    let mut jpg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpg, 95)
        .write_image(
            &frame_rgb(64, 48, t, 0.0),
            64,
            48,
            image::ExtendedColorType::Rgb8,
        )
        .unwrap();
    let block = metadata::ExifBlock {
        datetime: Some(date.into()),
        exposure_time: Some(t),
        ..Default::default()
    };
    std::fs::write(p, metadata::embed_jpeg(&jpg, &block.to_tiff()).unwrap()).unwrap();
}

#[test]
fn capture_time_orders_and_splits_brackets() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    std::fs::create_dir(&inp).unwrap();
    // bracket 1 (names sort last, taken first), then 30 s later bracket 2 with exposures that
    // do not repeat bracket 1's: only the time gap separates them
    dated_jpeg(&inp.join("z0.jpg"), 0.25, "2024:01:02 10:00:00");
    dated_jpeg(&inp.join("z1.jpg"), 1.0, "2024:01:02 10:00:00");
    dated_jpeg(&inp.join("z2.jpg"), 4.0, "2024:01:02 10:00:01");
    dated_jpeg(&inp.join("a0.jpg"), 0.5, "2024:01:02 10:00:30");
    dated_jpeg(&inp.join("a1.jpg"), 2.0, "2024:01:02 10:00:31");
    // --no-align: the test is about grouping, and these frames are one periodic pattern (a
    // period of 14 px in y) that no alignment can register: aligned, the five-frame bracket
    // below came out shifted by whole periods (dy -28, -28, 0, -14, 0 px), and with the short
    // frames chained (align.chain_short) by more, which leaves its 64x48 frames no common
    // area to recover a response from
    let out = d.path().join("out");
    let o = batch(&inp, &out, &["--no-align"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains("ok       z0.exr  (3 frames: z0.jpg z1.jpg z2.jpg)"),
        "{t}"
    );
    assert!(
        t.contains("ok       a0.exr  (2 frames: a0.jpg a1.jpg)"),
        "{t}"
    );
    // a gap allowance above 30 s makes it one bracket of 5, in capture order
    let out2 = d.path().join("out2");
    let o = batch(&inp, &out2, &["--gap", "60", "--no-align"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains("ok       z0.exr  (5 frames: z0.jpg z1.jpg z2.jpg a0.jpg a1.jpg)"),
        "{t}"
    );
}

#[test]
fn shards_together_make_one_run_each_bracket_once() {
    let d = tempfile::tempdir().unwrap();
    let inp = d.path().join("in");
    std::fs::create_dir(&inp).unwrap();
    let times = [0.25, 1.0, 4.0];
    let prefixes = ["a", "b", "c", "d", "e", "f", "g", "h"];
    for p in prefixes {
        jpeg_bracket(&inp, p, &times);
    }
    let all = d.path().join("all");
    let o = batch(&inp, &all, &[]);
    assert!(o.status.success(), "{}", text(&o));

    let sharded = d.path().join("sharded");
    let mut merged_by: Vec<Vec<String>> = Vec::new();
    for k in 1..=3 {
        let o = batch(&inp, &sharded, &["--shard", &format!("{k}/3")]);
        let t = text(&o);
        assert!(o.status.success(), "{t}");
        // nothing the earlier shards wrote is counted (or skipped) again
        assert!(t.contains(" 0 skipped"), "{t}");
        merged_by.push(
            t.lines()
                .filter_map(|l| l.trim().strip_prefix("ok       "))
                .map(|l| l.split_whitespace().next().unwrap().to_string())
                .collect(),
        );
    }
    let mut names: Vec<String> = merged_by.concat();
    names.sort();
    let expected: Vec<String> = prefixes.iter().map(|p| format!("{p}0.exr")).collect();
    assert_eq!(names, expected, "each bracket exactly once: {merged_by:?}");
    assert!(
        merged_by.iter().filter(|m| !m.is_empty()).count() >= 2,
        "8 brackets all in one shard: {merged_by:?}"
    );
    let listing = |dir: &Path| {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(listing(&all), listing(&sharded));
    for p in prefixes {
        for ext in ["exr", "jpg"] {
            let f = format!("{p}0.{ext}");
            assert!(
                std::fs::read(all.join(&f)).unwrap() == std::fs::read(sharded.join(&f)).unwrap(),
                "{f} differs between the sharded and the single run"
            );
        }
    }
    // resumable: a shard run again skips its complete brackets
    let o = batch(&inp, &sharded, &["--shard", "2/3"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains(&format!("0 merged, {} skipped", merged_by[1].len())),
        "{t}"
    );
    for bad in ["0/3", "4/3", "2", "x/3", "1/0"] {
        let o = batch(&inp, &sharded, &["--shard", bad]);
        assert_eq!(o.status.code(), Some(2), "--shard {bad}: {}", text(&o));
        assert!(text(&o).contains("K/N"), "{}", text(&o));
    }
}
