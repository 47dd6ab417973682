//! The bad-input table of issue 5: one row per hostile input, each run through the real
//! binary. Every row checks the exit code (1: the data's fault, 2: the command line's), that
//! the FIRST line of stderr names the file and the problem, that nothing panicked, and that
//! the output folder is still empty afterwards (no output, no params file, no stray
//! temporary file).
//!
//! The inputs are made here, in Rust, so that the test needs nothing outside the crate: EXIF
//! blocks with kamadak-exif's writer spliced into JPEG APP1 segments, 0x0 images as
//! hand-built PNG and TIFF headers, non-finite HDR images as hand-written PFMs.

use crate::common::{bin, write_bracket};

use std::path::{Path, PathBuf};

/// One row of the table.
struct Case {
    /// What the row is about (issue 5's words).
    name: &'static str,
    /// Command-line arguments after `sharphdr`.
    args: Vec<String>,
    /// Expected exit code: 1 bad data, 2 usage.
    code: i32,
    /// Substrings the first line of stderr must all contain (file names and the problem).
    says: Vec<String>,
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// `merge FILES... EXTRA...` as owned strings.
fn merge(files: &[&Path], extra: &[&str]) -> Vec<String> {
    let mut a = vec!["merge".to_string()];
    a.extend(files.iter().map(|p| s(p)));
    a.extend(extra.iter().map(|x| x.to_string()));
    a
}

fn strs(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

/// A complete 8-bit RGB JPEG of the given size (flat grey with a ramp).
fn jpeg_bytes(w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let v = (40 + (x * 3 + y) % 160) as u8;
        image::Rgb([v, v, v])
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}

/// A JPEG whose APP1 segment holds an EXIF block with exactly these fields (written with
/// kamadak-exif's writer, the library that sharphdr reads EXIF with).
fn jpeg_with_exif(path: &Path, fields: &[exif::Field]) {
    let mut w = exif::experimental::Writer::new();
    for f in fields {
        w.push_field(f);
    }
    let mut blob = std::io::Cursor::new(Vec::new());
    w.write(&mut blob, false).unwrap();
    let blob = blob.into_inner();
    let jpeg = jpeg_bytes(64, 48);
    let mut out = jpeg[..2].to_vec(); // SOI
    out.extend_from_slice(&[0xFF, 0xE1]);
    out.extend_from_slice(&((blob.len() + 8) as u16).to_be_bytes());
    out.extend_from_slice(b"Exif\0\0");
    out.extend_from_slice(&blob);
    out.extend_from_slice(&jpeg[2..]);
    std::fs::write(path, out).unwrap();
}

fn exposure_time(v: exif::Value) -> exif::Field {
    exif::Field {
        tag: exif::Tag::ExposureTime,
        ifd_num: exif::In::PRIMARY,
        value: v,
    }
}

fn rational(num: u32, denom: u32) -> exif::Value {
    exif::Value::Rational(vec![exif::Rational { num, denom }])
}

fn png_chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let mut body = kind.to_vec();
    body.extend_from_slice(data);
    out.extend_from_slice(&body);
    out.extend_from_slice(&sharphdr::io::crc32(&body).to_be_bytes());
}

/// A PNG whose (correctly checksummed) header claims 0x0 pixels, followed by an empty IDAT.
fn png_0x0() -> Vec<u8> {
    let mut b = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&0u32.to_be_bytes());
    ihdr.extend_from_slice(&0u32.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]); // 8-bit RGB, deflate, no filter, no interlace
    png_chunk(&mut b, b"IHDR", &ihdr);
    png_chunk(
        &mut b,
        b"IDAT",
        &[0x78, 0x9C, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    );
    png_chunk(&mut b, b"IEND", &[]);
    b
}

/// A little-endian TIFF with one IFD claiming a 0x0 8-bit grey image.
fn tiff_0x0() -> Vec<u8> {
    let mut b = b"II*\0".to_vec();
    b.extend_from_slice(&8u32.to_le_bytes());
    let entries: [(u16, u16, u32, u32); 8] = [
        (256, 4, 1, 0), // ImageWidth
        (257, 4, 1, 0), // ImageLength
        (258, 3, 1, 8), // BitsPerSample
        (259, 3, 1, 1), // Compression: none
        (262, 3, 1, 1), // PhotometricInterpretation: black is zero
        (273, 4, 1, 0), // StripOffsets
        (278, 4, 1, 0), // RowsPerStrip
        (279, 4, 1, 0), // StripByteCounts
    ];
    b.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    for (tag, kind, count, value) in entries {
        b.extend_from_slice(&tag.to_le_bytes());
        b.extend_from_slice(&kind.to_le_bytes());
        b.extend_from_slice(&count.to_le_bytes());
        b.extend_from_slice(&value.to_le_bytes());
    }
    b.extend_from_slice(&0u32.to_le_bytes());
    b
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

/// Whether this process can write into a folder without write permission (root, or
/// CAP_DAC_OVERRIDE), in which case a read-only folder does not stop a write.
fn permissions_ignored(dir: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    let probe = dir.join("probe");
    std::fs::create_dir(&probe).unwrap();
    std::fs::set_permissions(&probe, std::fs::Permissions::from_mode(0o555)).unwrap();
    let ignored = std::fs::write(probe.join("x"), b"x").is_ok();
    std::fs::set_permissions(&probe, std::fs::Permissions::from_mode(0o755)).unwrap();
    std::fs::remove_dir_all(&probe).unwrap();
    ignored
}

/// Everything left in a folder (names), for the "nothing written" check.
fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|r| {
            r.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn bad_input_table() {
    use std::os::unix::fs::PermissionsExt;
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    // inputs live in `in/`, outputs go to `out/`, which must stay empty after every row
    let inp = dir.join("in");
    let outdir = dir.join("out");
    std::fs::create_dir_all(&inp).unwrap();
    std::fs::create_dir_all(&outdir).unwrap();
    let good = write_bracket(&inp, &[0.25, 1.0, 4.0], 64, 48);
    let (g0, g1, g2) = (good[0].as_path(), good[1].as_path(), good[2].as_path());
    // another scene: stripes of another period and direction, beside a frame of the synthetic
    // bracket (large enough for the alignment check to measure: 160 x 120)
    let scene_dir = dir.join("scene");
    std::fs::create_dir_all(&scene_dir).unwrap();
    let first = write_bracket(&scene_dir, &[0.25], 160, 120).remove(0);
    let scene2 = scene_dir.join("stripes.png");
    image::RgbImage::from_fn(160, 120, |x, y| {
        let v = (128.0 + 70.0 * ((x as f64 - 2.0 * y as f64) / 5.0).sin()) as u8;
        image::Rgb([v, v, v])
    })
    .save(&scene2)
    .unwrap();
    let out = outdir.join("out.exr");
    let o = s(&out);
    let mk = |name: &str, bytes: &[u8]| -> PathBuf {
        let p = inp.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };

    // ---- broken files ----
    let missing = inp.join("missing.png");
    let empty = mk("empty.png", b"");
    let text = mk("text.jpg", b"this is not a JPEG file at all\n");
    let jpeg = jpeg_bytes(64, 48);
    let trunc = mk("trunc.jpg", &jpeg[..jpeg.len() / 2]);
    let png = std::fs::read(g1).unwrap();
    // flip bytes in the middle of the image data: the chunk's CRC no longer matches
    let mut corrupt = png.clone();
    let k = corrupt.len() / 2;
    corrupt[k] ^= 0xff;
    corrupt[k + 1] ^= 0x55;
    let corrupt_png = mk("corrupt.png", &corrupt);
    let zero_png = mk("zero.png", &png_0x0());
    let zero_tif = mk("zero.tif", &tiff_0x0());
    let tiny = inp.join("tiny.png");
    image::RgbImage::new(1, 1).save(&tiny).unwrap();

    // ---- brackets that do not fit together ----
    let sub = dir.join("sub");
    std::fs::create_dir_all(&sub).unwrap();
    let other = inp.join("other.png");
    std::fs::rename(&write_bracket(&sub, &[2.0], 32, 32)[0], &other).unwrap();
    let deep = inp.join("deep16.png");
    image::ImageBuffer::<image::Rgb<u16>, _>::from_fn(64, 48, |x, y| {
        image::Rgb([(x * 900 + y * 300) as u16; 3])
    })
    .save(&deep)
    .unwrap();
    let noexif = inp.join("noexif.png");
    std::fs::rename(&write_bracket(&sub, &[1.0], 64, 48)[0], &noexif).unwrap();

    // ---- EXIF exposure times that cannot be right ----
    // ExposureTime is an unsigned RATIONAL, so a negative value cannot be written as one;
    // "negative" is an ExposureTime stored as SRATIONAL -1/30 (a type-confused writer), which
    // the reader accepts as a number and then refuses as non-positive. NaN is 0/0. A
    // ShutterSpeedValue of -40 APEX means 2^40 s; both it and 1e9 s exceed the accepted
    // maximum of 1 hour (sharphdr::io::MAX_EXIF_EXPOSURE_S).
    let exif_file = |name: &str, f: exif::Field| -> PathBuf {
        let p = inp.join(name);
        jpeg_with_exif(&p, &[f]);
        p
    };
    let exif_ok = exif_file("exif_ok.jpg", exposure_time(rational(1, 30)));
    let exif_zero = exif_file("exif_zero.jpg", exposure_time(rational(0, 1)));
    let exif_neg = exif_file(
        "exif_neg.jpg",
        exposure_time(exif::Value::SRational(vec![exif::SRational {
            num: -1,
            denom: 30,
        }])),
    );
    let exif_nan = exif_file("exif_nan.jpg", exposure_time(rational(0, 0)));
    let exif_div0 = exif_file("exif_div0.jpg", exposure_time(rational(1, 0)));
    let exif_huge = exif_file("exif_huge.jpg", exposure_time(rational(1_000_000_000, 1)));
    let exif_apex = exif_file(
        "exif_apex.jpg",
        exif::Field {
            tag: exif::Tag::ShutterSpeedValue,
            ifd_num: exif::In::PRIMARY,
            value: exif::Value::SRational(vec![exif::SRational { num: -40, denom: 1 }]),
        },
    );

    // ---- outputs that cannot be written ----
    let nodir = dir.join("no/such/folder/out.exr");
    let a_file = mk("plainfile", b"x");
    let file_as_dir = a_file.join("out.exr");
    let ro = dir.join("readonly");
    std::fs::create_dir(&ro).unwrap();
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o555)).unwrap();
    // As root a mode-0555 folder accepts writes; then /proc stands in for a read-only
    // folder: it exists, is a folder, and refuses new files for every user.
    let root = permissions_ignored(dir);
    let ro_dir = if root {
        PathBuf::from("/proc")
    } else {
        ro.clone()
    };
    let ro_out = ro_dir.join("sharphdr-bad-input-test.exr");

    // ---- HDR images with non-finite pixels (96x64: large enough for score's margins) ----
    let nan_pfm = inp.join("nan.pfm");
    write_pfm(&nan_pfm, 96, 64, |x, y| match (x, y) {
        (3, 2) | (4, 2) => [f32::NAN, 1.0, 1.0],
        _ => [0.5, 0.5, 0.5],
    });
    let inf_pfm = inp.join("inf.pfm");
    write_pfm(&inf_pfm, 96, 64, |x, _| {
        if x == 7 {
            [1.0, f32::INFINITY, 1.0]
        } else {
            [0.5, 0.5, 0.5]
        }
    });
    let fine_pfm = inp.join("fine.pfm");
    write_pfm(&fine_pfm, 96, 64, |_, _| [0.5, 0.5, 0.5]);
    let png_out = s(&outdir.join("out.png"));

    let t3 = ["--times", "1/4,1,4", "-o", o.as_str()];
    let deblur = |extra: &[&str]| -> Vec<String> {
        let mut a = merge(&[g0, g1, g2], &t3);
        a.extend(strs(&["--method", "default"]));
        a.extend(strs(extra));
        a
    };
    #[rustfmt::skip]
    let cases = vec![
        Case { name: "missing file", args: merge(&[&missing, g1, g2], &t3), code: 1,
               says: vec![s(&missing), "No such file".into()] },
        Case { name: "empty file", args: merge(&[&empty, g1, g2], &t3), code: 1,
               says: vec![s(&empty), "empty".into()] },
        Case { name: "truncated JPEG", args: merge(&[g0, &trunc, g2], &t3), code: 1,
               says: vec![s(&trunc), "cannot decode JPEG".into()] },
        Case { name: "PNG with a corrupt chunk", args: merge(&[g0, &corrupt_png, g2], &t3), code: 1,
               says: vec![s(&corrupt_png), "PNG".into()] },
        Case { name: "text file named .jpg", args: merge(&[&text, g1, g2], &t3), code: 1,
               says: vec![s(&text), "not a JPEG".into()] },
        Case { name: "0x0 PNG", args: merge(&[g0, &zero_png, g2], &t3), code: 1,
               // the PNG decoder refuses the header itself (before sharphdr's size check)
               says: vec![s(&zero_png), "Invalid image dimensions".into()] },
        Case { name: "0x0 TIFF", args: merge(&[g0, &zero_tif, g2], &t3), code: 1,
               says: vec![s(&zero_tif), "0x0".into()] },
        Case { name: "1x1 image", args: merge(&[g0, &tiny, g2], &t3), code: 1,
               says: vec![s(&tiny), "1x1".into()] },
        Case { name: "frames of different sizes", args: merge(&[g0, g1, &other], &t3), code: 1,
               says: vec![s(&other), "32x32".into(), "64x48".into()] },
        Case { name: "mixed 8- and 16-bit frames", args: merge(&[g0, g1, &deep], &t3), code: 1,
               says: vec![s(&deep), "16-bit".into(), "8-bit".into(), s(g0)] },
        Case { name: "one frame", args: merge(&[g0], &["--times", "1", "-o", &o]), code: 1,
               says: vec!["at least 2 frames".into(), s(g0)] },
        Case { name: "two frames with the same exposure",
               args: merge(&[g0, g1, g2], &["--times", "1,1,4", "-o", &o]), code: 1,
               says: vec!["same exposure".into(), s(g0), s(g1)] },
        Case { name: "no exposure time in EXIF", args: merge(&[&noexif, &exif_ok], &["-o", &o]), code: 1,
               says: vec![s(&noexif), "no exposure time in EXIF".into(), "--times".into()] },
        Case { name: "EXIF exposure time 0", args: merge(&[&exif_zero, &exif_ok], &["-o", &o]), code: 1,
               says: vec![s(&exif_zero), "ExposureTime 0 s".into(), "not a positive".into()] },
        Case { name: "EXIF exposure time negative", args: merge(&[&exif_ok, &exif_neg], &["-o", &o]), code: 1,
               says: vec![s(&exif_neg), "ExposureTime -0.033".into(), "not a positive".into()] },
        Case { name: "EXIF exposure time NaN (0/0)", args: merge(&[&exif_nan, &exif_ok], &["-o", &o]), code: 1,
               says: vec![s(&exif_nan), "0/0".into(), "zero denominator".into()] },
        Case { name: "EXIF exposure time 1/0", args: merge(&[&exif_div0, &exif_ok], &["-o", &o]), code: 1,
               says: vec![s(&exif_div0), "1/0".into(), "zero denominator".into()] },
        Case { name: "EXIF exposure time 1e9 s", args: merge(&[&exif_huge, &exif_ok], &["-o", &o]), code: 1,
               says: vec![s(&exif_huge), "1000000000 s".into(), "longer than 3600 s".into()] },
        Case { name: "EXIF ShutterSpeedValue -40 (2^40 s)", args: merge(&[&exif_apex, &exif_ok], &["-o", &o]), code: 1,
               says: vec![s(&exif_apex), "ShutterSpeedValue -40".into(), "longer than".into()] },
        Case { name: "--times too few", args: merge(&[g0, g1, g2], &["--times", "1/4,1", "-o", &o]), code: 2,
               says: strs(&["--times", "2 value(s) for 3 image(s)"]) },
        Case { name: "--times too many", args: merge(&[g0, g1, g2], &["--times", "1/4,1,4,8", "-o", &o]), code: 2,
               says: strs(&["--times", "4 value(s) for 3 image(s)"]) },
        Case { name: "--times zero", args: merge(&[g0, g1, g2], &["--times", "0,1,4", "-o", &o]), code: 2,
               says: strs(&["--times: item 1", "not positive"]) },
        Case { name: "--times negative", args: merge(&[g0, g1, g2], &["--times", "1/4,-1,4", "-o", &o]), code: 2,
               says: strs(&["--times: item 2", "not positive"]) },
        Case { name: "--times unparsable", args: merge(&[g0, g1, g2], &["--times", "1/4,abc,4", "-o", &o]), code: 2,
               says: strs(&["--times: item 2", "abc", "not a number"]) },
        Case { name: "--times zero denominator", args: merge(&[g0, g1, g2], &["--times", "1/0,1,4", "-o", &o]), code: 2,
               says: strs(&["--times: item 1", "zero denominator"]) },
        Case { name: "frame over the pixel limit",
               args: merge(&[g0, g1, g2], &["--times", "1/4,1,4", "-o", &o, "--max-pixels", "1000"]), code: 1,
               says: vec![s(g0), "above the limit of 1000 pixels".into(), "raise it with --max-pixels".into()] },
        Case { name: "bracket over the memory budget",
               args: merge(&[g0, g1, g2], &["--times", "1/4,1,4", "-o", &o, "--max-memory", "1M"]), code: 1,
               says: strs(&["above the memory budget of 1 MiB", "with --max-memory"]) },
        Case { name: "--reference out of range",
               args: merge(&[g0, g1, g2], &["--times", "1/4,1,4", "-o", &o, "--reference", "3"]), code: 2,
               says: strs(&["--reference 3", "0..2"]) },
        Case { name: "--kernel-size even", args: deblur(&["--kernel-size", "30"]), code: 2,
               says: strs(&["--kernel-size 30", "odd"]) },
        Case { name: "--kernel-size larger than the image", args: deblur(&["--kernel-size", "51"]), code: 2,
               says: strs(&["--kernel-size 51", "64x48", "at most 47"]) },
        Case { name: "output folder does not exist",
               args: merge(&[g0, g1, g2], &["--times", "1/4,1,4", "-o", &s(&nodir)]), code: 2,
               says: vec![s(&nodir), "does not exist".into()] },
        Case { name: "output folder is a file",
               args: merge(&[g0, g1, g2], &["--times", "1/4,1,4", "-o", &s(&file_as_dir)]), code: 2,
               says: vec![s(&file_as_dir), "not a folder".into()] },
        Case { name: "output folder is read-only",
               args: merge(&[g0, g1, g2], &["--times", "1/4,1,4", "-o", &s(&ro_out), "--no-align"]), code: 1,
               says: vec![s(&ro_out)] },
        Case { name: "output extension it cannot write",
               args: merge(&[g0, g1, g2], &["--times", "1/4,1,4", "-o", &s(&outdir.join("out.tiff"))]), code: 2,
               says: strs(&["out.tiff", "exr, hdr, pfm"]) },
        Case { name: "preview extension it cannot write",
               args: merge(&[g0, g1, g2], &["--times", "1/4,1,4", "-o", &o, "--preview", &s(&outdir.join("p.bmp"))]), code: 2,
               says: strs(&["p.bmp", "png, jpg"]) },
        Case { name: "tonemap: HDR with NaN pixels", args: strs(&["tonemap", &s(&nan_pfm), "-o", &png_out]), code: 1,
               says: vec![s(&nan_pfm), "2 NaN".into()] },
        Case { name: "tonemap: HDR with infinite pixels", args: strs(&["tonemap", &s(&inf_pfm), "-o", &png_out]), code: 1,
               says: vec![s(&inf_pfm), "64 infinite".into()] },
        Case { name: "tonemap: output extension it cannot write",
               args: strs(&["tonemap", &s(&fine_pfm), "-o", &s(&outdir.join("o.gif"))]), code: 2,
               says: strs(&["o.gif", ".png, .jpg or .tif"]) },
        Case { name: "score: result with NaN pixels", args: strs(&["score", &s(&nan_pfm), &s(&fine_pfm)]), code: 1,
               says: vec![s(&nan_pfm), "2 NaN".into()] },
        Case { name: "score: ground truth with infinite pixels", args: strs(&["score", &s(&fine_pfm), &s(&inf_pfm)]), code: 1,
               says: vec![s(&inf_pfm), "64 infinite".into()] },
        Case { name: "a frame no motion aligns with the other (another scene)",
               args: merge(&[&first, &scene2], &["--times", "1/4,4", "-o", &o]), code: 1,
               says: vec![s(&scene2), s(&first), "with confidence".into()] },
        Case { name: "no subcommand", args: vec![], code: 2, says: vec![] },
        Case { name: "unknown flag", args: merge(&[g0, g1], &["--bogus", "-o", &o]), code: 2,
               says: strs(&["--bogus"]) },
    ];

    let mut failures = vec![];
    for case in &cases {
        let r = bin().args(&case.args).output().unwrap();
        let stderr = String::from_utf8_lossy(&r.stderr);
        let line = stderr.lines().next().unwrap_or("");
        let code = r.status.code().unwrap_or(-1);
        let mut why = vec![];
        if code != case.code {
            why.push(format!("exit {code}, expected {}", case.code));
        }
        for sub in &case.says {
            if !line.contains(sub.as_str()) {
                why.push(format!("first line lacks {sub:?}"));
            }
        }
        if stderr.contains("panicked") {
            why.push("panicked".into());
        }
        if case.args.first().map(String::as_str) == Some("score") && !r.stdout.is_empty() {
            why.push("score printed a result".into());
        }
        for folder in [&outdir, &ro, &inp] {
            let left: Vec<String> = entries(folder)
                .into_iter()
                .filter(|n| folder != &inp || n.contains(".tmp") || n.contains(".params"))
                .collect();
            if !left.is_empty() {
                why.push(format!("left behind in {}: {left:?}", folder.display()));
                for n in left {
                    let _ = std::fs::remove_file(folder.join(n));
                }
            }
        }
        if ro_out.exists() {
            why.push(format!("{} exists", ro_out.display()));
        }
        if !why.is_empty() {
            failures.push(format!(
                "{}: {} (stderr: {line})",
                case.name,
                why.join("; ")
            ));
        }
    }
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o755)).unwrap();
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}
