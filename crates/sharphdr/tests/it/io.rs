//! Integration tests of `sharphdr::io`: decoding real and generated frames, EXIF exposure
//! (including hand-built EXIF segments with bad values), every input error, the HDR writers
//! and readers, and atomic writes.
use sharphdr::io::{self, Limits, WriteOptions};
use sharphdr::{Error, Image, Plane, Seconds, TimeSource};
use std::path::{Path, PathBuf};

/// A file or folder of `../shared/data/brackets`; `None` (skipped, or failed under
/// `SHARPHDR_REQUIRE_DATA`) where it is missing.
#[track_caller]
fn data(rel: &str) -> Option<PathBuf> {
    crate::common::need(crate::common::shared_data().join("brackets").join(rel))
}

fn err_text<T: std::fmt::Debug>(r: sharphdr::Result<T>) -> String {
    r.unwrap_err().to_string()
}

// ---------------------------------------------------------------------------------------
// helpers: small generated images

fn rgb8(w: u32, h: u32) -> image::RgbImage {
    image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x * 7 % 256) as u8,
            (y * 5 % 256) as u8,
            ((x + y) % 256) as u8,
        ])
    })
}

fn jpeg_bytes(w: u32, h: u32) -> Vec<u8> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode_image(&rgb8(w, h))
        .unwrap();
    out
}

fn save_png(path: &Path, w: u32, h: u32) {
    rgb8(w, h).save(path).unwrap();
}

/// A minimal little-endian TIFF/EXIF block: IFD0 with only the Exif IFD pointer, and an
/// Exif IFD with the given entries (tag, type, count, value bytes).
fn exif_tiff(entries: &[(u16, u16, u32, Vec<u8>)]) -> Vec<u8> {
    let mut t = Vec::new();
    t.extend_from_slice(b"II*\0");
    t.extend_from_slice(&8u32.to_le_bytes());
    // IFD0: one entry (ExifIFDPointer, LONG)
    let exif_ifd = 8 + 2 + 12 + 4;
    t.extend_from_slice(&1u16.to_le_bytes());
    t.extend_from_slice(&0x8769u16.to_le_bytes());
    t.extend_from_slice(&4u16.to_le_bytes());
    t.extend_from_slice(&1u32.to_le_bytes());
    t.extend_from_slice(&(exif_ifd as u32).to_le_bytes());
    t.extend_from_slice(&0u32.to_le_bytes());
    assert_eq!(t.len(), exif_ifd);
    // Exif IFD, values of more than 4 bytes in a data area after it
    let mut sorted = entries.to_vec();
    sorted.sort_by_key(|e| e.0);
    let mut data_off = exif_ifd + 2 + 12 * sorted.len() + 4;
    let mut area = Vec::new();
    t.extend_from_slice(&(sorted.len() as u16).to_le_bytes());
    for (tag, typ, count, value) in &sorted {
        t.extend_from_slice(&tag.to_le_bytes());
        t.extend_from_slice(&typ.to_le_bytes());
        t.extend_from_slice(&count.to_le_bytes());
        if value.len() <= 4 {
            let mut v = value.clone();
            v.resize(4, 0);
            t.extend_from_slice(&v);
        } else {
            t.extend_from_slice(&(data_off as u32).to_le_bytes());
            area.extend_from_slice(value);
            data_off += value.len();
        }
    }
    t.extend_from_slice(&0u32.to_le_bytes());
    t.extend_from_slice(&area);
    t
}

fn rational(num: u32, den: u32) -> (u16, u32, Vec<u8>) {
    let mut v = num.to_le_bytes().to_vec();
    v.extend_from_slice(&den.to_le_bytes());
    (5, 1, v)
}

fn exposure_time(num: u32, den: u32) -> (u16, u16, u32, Vec<u8>) {
    let (t, c, v) = rational(num, den);
    (0x829A, t, c, v)
}

fn f_number(num: u32, den: u32) -> (u16, u16, u32, Vec<u8>) {
    let (t, c, v) = rational(num, den);
    (0x829D, t, c, v)
}

fn iso(v: u16) -> (u16, u16, u32, Vec<u8>) {
    (0x8827, 3, 1, v.to_le_bytes().to_vec())
}

fn shutter_speed(num: i32, den: i32) -> (u16, u16, u32, Vec<u8>) {
    let mut v = num.to_le_bytes().to_vec();
    v.extend_from_slice(&den.to_le_bytes());
    (0x9201, 10, 1, v)
}

/// A 16x16 JPEG with an APP1 EXIF segment holding `entries`.
fn jpeg_with_exif(entries: &[(u16, u16, u32, Vec<u8>)]) -> Vec<u8> {
    let base = jpeg_bytes(16, 16);
    let tiff = exif_tiff(entries);
    let mut out = vec![0xFF, 0xD8, 0xFF, 0xE1];
    out.extend_from_slice(&((2 + 6 + tiff.len()) as u16).to_be_bytes());
    out.extend_from_slice(b"Exif\0\0");
    out.extend_from_slice(&tiff);
    out.extend_from_slice(&base[2..]);
    out
}

// ---------------------------------------------------------------------------------------
// real brackets

#[test]
fn frobisher_jpegs_have_exif_exposure_aperture_iso() {
    let Some(dir) = data("frobisher_001") else {
        return;
    };
    // given out of order: sorting must put them short to long, index keeps the input order
    let paths: Vec<PathBuf> = ["IMG_2602.jpg", "IMG_2600.jpg", "IMG_2601.jpg"]
        .iter()
        .map(|n| dir.join(n))
        .collect();
    let b = io::load_bracket(&paths, None).unwrap();
    assert_eq!(b.len(), 3);
    let times: Vec<f64> = b.frames().iter().map(|f| f.time.0).collect();
    assert_eq!(times, vec![0.125, 1.0, 8.0]);
    assert_eq!(b.exposures(), vec![0.125, 1.0, 8.0]); // same aperture and ISO
    let idx: Vec<usize> = b.frames().iter().map(|f| f.index).collect();
    assert_eq!(idx, vec![1, 2, 0]);
    for f in b.frames() {
        assert_eq!(f.time_source, TimeSource::ExifExposureTime);
        assert_eq!(f.bit_depth, 8);
        let e = f.exif.as_ref().unwrap();
        assert_eq!(e.f_number, Some(8.0));
        assert_eq!(e.iso, Some(100.0));
        assert_eq!(f.codes.n_channels(), 3);
        let max = f
            .codes
            .channel(1)
            .data()
            .iter()
            .fold(0f32, |a, &v| a.max(v));
        assert!(max <= 255.0 && max > 100.0);
    }
    // --times overrides EXIF
    let given = [Seconds(2.0), Seconds(0.5), Seconds(1.0)];
    let b = io::load_bracket(&paths, Some(&given)).unwrap();
    assert_eq!(b.exposures(), vec![0.5, 1.0, 2.0]);
    assert!(b
        .frames()
        .iter()
        .all(|f| f.time_source == TimeSource::Given));
}

#[test]
fn memorial_pngs_have_no_exif_time() {
    let Some(p) = data("memorial/memorial0061.png") else {
        return;
    };
    let e = io::load_frame(&p, None).unwrap_err();
    assert!(matches!(e, Error::Input { .. }));
    let m = e.to_string();
    assert!(
        m.contains("no exposure time in EXIF of memorial0061.png"),
        "{m}"
    );
    assert_eq!(e.remedy(), Some(sharphdr::error::Remedy::GiveTimes));
    let f = io::load_frame(&p, Some(Seconds(0.03125))).unwrap();
    assert_eq!(f.time_source, TimeSource::Given);
    assert_eq!(f.codes.n_channels(), 3);
    let q = data("memorial/memorial0062.png").unwrap();
    let b = io::load_bracket(&[p, q], Some(&[Seconds(1.0), Seconds(0.5)])).unwrap();
    assert_eq!(b.exposures(), vec![0.5, 1.0]);
    assert_eq!(b.frames()[0].index, 1);
}

// ---------------------------------------------------------------------------------------
// generated frames: bit depths and channel layouts

#[test]
fn sixteen_bit_png_and_tiff_keep_their_precision() {
    let dir = tempfile::tempdir().unwrap();
    let img = image::ImageBuffer::<image::Rgb<u16>, _>::from_fn(20, 10, |x, y| {
        image::Rgb([x as u16 * 3000, y as u16 * 6000 + 1, 65535 - x as u16])
    });
    for name in ["a.png", "a.tif"] {
        let p = dir.path().join(name);
        img.save(&p).unwrap();
        let f = io::load_frame(&p, Some(Seconds(1.0))).unwrap();
        assert_eq!(f.bit_depth, 16, "{name}");
        assert_eq!((f.codes.width(), f.codes.height()), (20, 10));
        for (c, plane) in f.codes.to_image().channels.iter().enumerate() {
            for y in 0..10 {
                for x in 0..20 {
                    let want = img.get_pixel(x, y).0[c] as f32 / 257.0;
                    // exact up to the f32 division
                    assert!((plane.get(x as usize, y as usize) - want).abs() < 1e-4);
                }
            }
        }
    }
    // grey 16-bit TIFF
    let grey = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(9, 9, |x, _| {
        image::Luma([x as u16 * 257])
    });
    let p = dir.path().join("g.tif");
    grey.save(&p).unwrap();
    let f = io::load_frame(&p, Some(Seconds(1.0))).unwrap();
    assert_eq!((f.codes.n_channels(), f.bit_depth), (1, 16));
    assert_eq!(f.codes.channel(0).get(4, 2), 4.0);
}

#[test]
fn alpha_is_dropped_and_grey_stays_grey() {
    let dir = tempfile::tempdir().unwrap();
    let la = image::ImageBuffer::<image::LumaA<u8>, _>::from_fn(8, 8, |x, y| {
        image::LumaA([(x * 10 + y) as u8, 7])
    });
    let p = dir.path().join("la.png");
    la.save(&p).unwrap();
    let f = io::load_frame(&p, Some(Seconds(1.0))).unwrap();
    assert_eq!((f.codes.n_channels(), f.bit_depth), (1, 8));
    assert_eq!(f.codes.channel(0).get(3, 2), 32.0);

    let rgba = image::RgbaImage::from_fn(8, 8, |x, y| image::Rgba([x as u8, y as u8, 200, 9]));
    let p = dir.path().join("rgba.png");
    rgba.save(&p).unwrap();
    let f = io::load_frame(&p, Some(Seconds(1.0))).unwrap();
    assert_eq!(f.codes.n_channels(), 3);
    assert_eq!(
        [
            f.codes.channel(0).get(5, 6),
            f.codes.channel(1).get(5, 6),
            f.codes.channel(2).get(5, 6)
        ],
        [5.0, 6.0, 200.0]
    );
}

// ---------------------------------------------------------------------------------------
// EXIF exposure from hand-built segments

#[test]
fn exif_exposure_time_shutter_speed_and_bad_values() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, entries: &[(u16, u16, u32, Vec<u8>)]| {
        let p = dir.path().join(name);
        std::fs::write(&p, jpeg_with_exif(entries)).unwrap();
        p
    };
    let p = write("t60.jpg", &[exposure_time(1, 60)]);
    let f = io::load_frame(&p, None).unwrap();
    assert_eq!(f.time, Seconds(1.0 / 60.0));
    assert_eq!(f.time_source, TimeSource::ExifExposureTime);

    // ShutterSpeedValue only: APEX 6 -> 1/64 s
    let p = write("ss.jpg", &[shutter_speed(6, 1)]);
    let f = io::load_frame(&p, None).unwrap();
    assert_eq!(f.time, Seconds(1.0 / 64.0));
    assert_eq!(f.time_source, TimeSource::ExifShutterSpeed);

    // ExposureTime wins over ShutterSpeedValue
    let p = write("both.jpg", &[exposure_time(1, 8), shutter_speed(6, 1)]);
    assert_eq!(io::load_frame(&p, None).unwrap().time, Seconds(0.125));

    for (name, entries, why) in [
        (
            "zero.jpg",
            vec![exposure_time(0, 1)],
            "not a positive exposure time",
        ),
        ("den0.jpg", vec![exposure_time(1, 0)], "zero denominator"),
        (
            "huge.jpg",
            vec![exposure_time(1_000_000_000, 1)],
            "longer than 3600",
        ),
        ("ss_den0.jpg", vec![shutter_speed(6, 0)], "zero denominator"),
        (
            "ss_huge.jpg",
            vec![shutter_speed(-30, 1)],
            "longer than 3600",
        ),
    ] {
        let p = write(name, &entries);
        let e = io::load_frame(&p, None).unwrap_err();
        assert!(matches!(e, Error::Input { .. }), "{name}");
        let m = e.to_string();
        assert!(
            m.contains(name)
                && m.contains(why)
                && e.remedy() == Some(sharphdr::error::Remedy::GiveTimes),
            "{name}: {m}"
        );
        // --times overrides the bad EXIF value
        let f = io::load_frame(&p, Some(Seconds(0.5))).unwrap();
        assert_eq!(f.time, Seconds(0.5));
    }

    // no exposure tags at all (only ISO)
    let p = write("none.jpg", &[iso(100)]);
    let e = io::load_frame(&p, None).unwrap_err();
    assert_eq!(e.remedy(), Some(sharphdr::error::Remedy::GiveTimes));
    let m = e.to_string();
    assert!(m.contains("no exposure time in EXIF of none.jpg"), "{m}");
}

#[test]
fn aperture_and_iso_give_relative_exposure() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, entries: &[(u16, u16, u32, Vec<u8>)]| {
        let p = dir.path().join(name);
        std::fs::write(&p, jpeg_with_exif(entries)).unwrap();
        p
    };
    let t = 1.0 / 60.0;
    let a = write("a.jpg", &[exposure_time(1, 60), f_number(4, 1), iso(100)]);
    let b = write("b.jpg", &[exposure_time(1, 60), f_number(4, 1), iso(400)]);
    let c = write("c.jpg", &[exposure_time(1, 60), f_number(8, 1), iso(100)]);
    let br = io::load_bracket(&[a.clone(), b.clone(), c.clone()], None).unwrap();
    // sorted: c (f/8: a quarter of the light), a, b (4x the ISO)
    let idx: Vec<usize> = br.frames().iter().map(|f| f.index).collect();
    assert_eq!(idx, vec![2, 0, 1]);
    let e = br.exposures();
    for (got, want) in e.iter().zip([t / 4.0, t, 4.0 * t]) {
        assert!((got / want - 1.0).abs() < 1e-12, "{got} vs {want}");
    }
    // relative to the first given frame's aperture/ISO: starting from b changes the scale
    let br = io::load_bracket(&[b, a, c], None).unwrap();
    let e = br.exposures();
    for (got, want) in e.iter().zip([t / 16.0, t / 4.0, t]) {
        assert!((got / want - 1.0).abs() < 1e-12, "{got} vs {want}");
    }
}

// ---------------------------------------------------------------------------------------
// input errors

#[test]
fn every_input_error_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let t = Some(Seconds(1.0));

    // truncated JPEG: the first half of a real one (or of a generated one)
    let real = crate::common::shared_data().join("brackets/frobisher_001/IMG_2600.jpg");
    let full = std::fs::read(real).unwrap_or_else(|_| jpeg_bytes(256, 256));
    let p = d.join("trunc.jpg");
    std::fs::write(&p, &full[..full.len() / 2]).unwrap();
    let e = io::load_frame(&p, t).unwrap_err();
    assert!(matches!(e, Error::Input { .. }));
    let m = e.to_string();
    assert!(
        m.contains("trunc.jpg") && m.contains("cannot decode JPEG") && m.contains("truncated"),
        "{m}"
    );

    // PNG with a corrupted byte inside the image data chunk
    let p = d.join("corrupt.png");
    save_png(&p, 64, 64);
    let mut b = std::fs::read(&p).unwrap();
    let at = b.windows(4).position(|w| w == b"IDAT").unwrap() + 20;
    b[at] ^= 0x5A;
    std::fs::write(&p, &b).unwrap();
    let m = err_text(io::load_frame(&p, t));
    assert!(
        m.contains("corrupt.png") && m.contains("cannot decode PNG"),
        "{m}"
    );

    // a text file named .jpg
    let p = d.join("notes.jpg");
    std::fs::write(&p, "just some text\n").unwrap();
    let m = err_text(io::load_frame(&p, t));
    assert!(
        m.contains("notes.jpg") && m.contains("is named .jpg but is not a JPEG, PNG or TIFF"),
        "{m}"
    );

    // empty file
    let p = d.join("empty.png");
    std::fs::write(&p, b"").unwrap();
    let m = err_text(io::load_frame(&p, t));
    assert!(
        m.contains("empty.png") && m.contains("file is empty"),
        "{m}"
    );

    // 1x1 and 7x7 images
    for (n, name) in [(1, "one.png"), (7, "seven.png")] {
        let p = d.join(name);
        save_png(&p, n, n);
        let m = err_text(io::load_frame(&p, t));
        assert!(
            m.contains(name)
                && m.contains(&format!("{n}x{n}"))
                && m.contains("smaller than the minimum of 8x8"),
            "{m}"
        );
    }
    // 8x8 is fine
    let p = d.join("eight.png");
    save_png(&p, 8, 8);
    assert!(io::load_frame(&p, t).is_ok());

    // a 0x0 PNG (hand-made IHDR): the decoder refuses it
    let p = d.join("zero.png");
    let mut z = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
    z.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0, 0, 8, 2, 0, 0, 0, 0, 0, 0, 0]);
    std::fs::write(&p, &z).unwrap();
    let m = err_text(io::load_frame(&p, t));
    assert!(m.contains("zero.png") && m.contains("PNG"), "{m}");

    // missing file
    let p = d.join("missing.jpg");
    let e = io::load_frame(&p, t).unwrap_err();
    assert!(matches!(e, Error::Io { .. }));
    assert!(e.to_string().contains("missing.jpg"));

    // above the pixel limit (a small limit stands in for a decompression bomb)
    let p = d.join("big.png");
    save_png(&p, 64, 64);
    let lim = Limits {
        max_pixels: 1000,
        ..Limits::default()
    };
    let m = err_text(io::load_frame_with(&p, t, &lim));
    assert!(
        m.contains("big.png") && m.contains("64x64 = 4096 pixels, above the limit of 1000 pixels"),
        "{m}"
    );
    assert_eq!(Limits::default().max_pixels, io::MAX_PIXELS);
}

#[test]
fn bracket_level_errors() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.png");
    let b = dir.path().join("b.png");
    save_png(&a, 16, 12);
    save_png(&b, 12, 16);
    let t = [Seconds(1.0), Seconds(2.0)];
    let m = err_text(io::load_bracket(&[a.clone(), b.clone()], Some(&t)));
    assert!(
        m.contains("b.png") && m.contains("12x16, expected 16x12"),
        "{m}"
    );

    // wrong count of times
    let e = io::load_bracket(&[a.clone(), b.clone()], Some(&t[..1])).unwrap_err();
    assert!(e.is_usage());
    assert!(
        e.to_string()
            .contains("1 exposure time(s) given for 2 image(s)"),
        "{e}"
    );

    // one frame only
    let m = err_text(io::load_bracket(std::slice::from_ref(&a), Some(&t[..1])));
    assert!(m.contains("at least 2 frames"), "{m}");

    // a non-positive given time
    let e = io::load_frame(&a, Some(Seconds(0.0))).unwrap_err();
    assert!(e.is_usage() && e.to_string().contains("a.png"));

    // the first failing file in input order is reported, even though decoding is parallel
    let bad = dir.path().join("bad.jpg");
    std::fs::write(&bad, "x").unwrap();
    let missing = dir.path().join("nope.png");
    for _ in 0..5 {
        let m = err_text(io::load_bracket(
            &[a.clone(), bad.clone(), missing.clone()],
            Some(&[Seconds(1.0), Seconds(2.0), Seconds(3.0)]),
        ));
        assert!(m.contains("bad.jpg"), "{m}");
    }
}

// ---------------------------------------------------------------------------------------
// HDR writers and readers

/// An RGB test image spanning six decades, with fine variation.
fn hdr_image(w: usize, h: usize) -> Image {
    let ch = |k: f32| {
        Plane::from_fn(w, h, |x, y| {
            let t = (x + w * y) as f32 / (w * h) as f32;
            1e-3 * (1e6f32).powf(t) * (1.0 + 0.1 * k * ((x * 13 + y * 7) % 10) as f32 / 10.0)
        })
    };
    Image::from_planes(vec![ch(1.0), ch(2.0), ch(3.0)])
}

/// The uncompressed EXR (the default) is written by sharphdr's own scan-line loop under the
/// exr crate's header: the file is the crate's own writer's, byte for byte, in half and in
/// f32, for RGB and grey, with attributes (including values half rounds, NaN and infinity).
#[test]
fn uncompressed_exr_is_the_exr_crates_bytes() {
    use exr::compression::Compression as C;
    let dir = tempfile::tempdir().unwrap();
    let mut rgb = hdr_image(37, 23);
    rgb.channels[1].data_mut()[5] = f32::NAN;
    rgb.channels[2].data_mut()[7] = f32::INFINITY;
    rgb.channels[0].data_mut()[9] = 1e6; // above half's range
    let grey = Image::from_planes(vec![rgb.channels[1].clone()]);
    for (name, img) in [("rgb", &rgb), ("grey", &grey)] {
        for float32 in [false, true] {
            let opts = WriteOptions {
                float32,
                attributes: vec![
                    ("software".into(), "sharphdr test".into()),
                    ("exposures".into(), "1/8 1 8".into()),
                    ("seed".into(), "7".into()),
                ],
                compression: io::ExrCompression::None,
            };
            let a = dir.path().join(format!("{name}-{float32}-direct.exr"));
            let b = dir.path().join(format!("{name}-{float32}-crate.exr"));
            io::write::write_exr_with(&a, img, &opts, C::Uncompressed).unwrap();
            io::write::write_exr_crate(&b, img, &opts, C::Uncompressed).unwrap();
            let (a, b) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
            assert!(a.len() > 37 * 23 * 3 * 2, "{name} {float32}");
            assert!(a == b, "{name} float32={float32}: the bytes differ");
        }
    }
}

#[test]
fn exr_round_trips_half_and_float_with_attributes() {
    let dir = tempfile::tempdir().unwrap();
    let img = hdr_image(37, 23);
    let opts = WriteOptions {
        float32: false,
        attributes: vec![
            ("software".into(), "sharphdr test".into()),
            ("exposures".into(), "1/8 1 8".into()),
        ],
        compression: io::ExrCompression::Zip,
    };
    let p = dir.path().join("half.exr");
    io::write_radiance(&p, &img, &opts).unwrap();
    let back = io::read_radiance(&p).unwrap();
    assert_eq!(
        (back.width(), back.height(), back.n_channels()),
        (37, 23, 3)
    );
    for (a, b) in img.channels.iter().zip(&back.channels) {
        for (&x, &y) in a.data().iter().zip(b.data()) {
            // half has a 10-bit mantissa: round-to-nearest error <= 2^-11 relative (values
            // here are all in half's normal range, >= 6.1e-5)
            assert!((x - y).abs() <= x * 4.9e-4, "{x} vs {y}");
        }
    }
    // attributes in the header
    let meta = exr::meta::MetaData::read_from_file(&p, false).unwrap();
    let attrs = &meta.headers[0].own_attributes;
    assert_eq!(
        attrs.software_name.as_ref().unwrap().to_string(),
        "sharphdr test"
    );
    let ex = attrs
        .other
        .iter()
        .find(|(k, _)| *k == "exposures")
        .unwrap()
        .1;
    assert!(matches!(ex, exr::meta::attribute::AttributeValue::Text(t) if t == "1/8 1 8"));
    assert!(matches!(
        meta.headers[0].channels.list[0].sample_type,
        exr::meta::attribute::SampleType::F16
    ));

    let p = dir.path().join("float.exr");
    let opts = WriteOptions {
        float32: true,
        ..Default::default()
    };
    io::write_radiance(&p, &img, &opts).unwrap();
    assert_eq!(io::read_radiance(&p).unwrap(), img); // bit-exact
                                                     // every offered compression is lossless
    for c in [
        io::ExrCompression::None,
        io::ExrCompression::Rle,
        io::ExrCompression::Zip,
        io::ExrCompression::Piz,
    ] {
        let o = WriteOptions {
            compression: c,
            ..opts.clone()
        };
        io::write_radiance(&p, &img, &o).unwrap();
        assert_eq!(io::read_radiance(&p).unwrap(), img, "{c:?}");
    }

    // grey images become RGB with the channel repeated
    let grey = Image::from_planes(vec![img.channels[0].clone()]);
    let p = dir.path().join("grey.exr");
    io::write_radiance(&p, &grey, &opts).unwrap();
    let back = io::read_radiance(&p).unwrap();
    for c in 0..3 {
        assert_eq!(back.channels[c], grey.channels[0]);
    }
}

#[test]
fn exr_luminance_only_file_is_read_as_grey_rgb() {
    use exr::prelude::*;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("y.exr");
    let vals: Vec<f32> = (0..64).map(|i| i as f32 * 0.5).collect();
    let ch = AnyChannel::new("Y", FlatSamples::F32(vals.clone()));
    let layer = Layer::new(
        (8, 8),
        LayerAttributes::default(),
        Encoding::UNCOMPRESSED,
        AnyChannels::sort(SmallVec::from_vec(vec![ch])),
    );
    exr::image::Image::from_layer(layer)
        .write()
        .to_file(&p)
        .unwrap();
    let back = io::read_radiance(&p).unwrap();
    assert_eq!(back.n_channels(), 3);
    assert_eq!(back.channels[1].data(), &vals[..]);
}

#[test]
fn radiance_hdr_round_trips_within_rgbe_precision() {
    let dir = tempfile::tempdir().unwrap();
    // wide enough for RLE scan lines, with flat runs (RLE runs) and varied pixels
    let mut img = hdr_image(300, 7);
    for x in 0..100 {
        for c in 0..3 {
            img.channels[c].set(x, 3, 2.5);
        }
    }
    img.channels[0].set(5, 5, 0.0);
    for (w, name) in [(300, "a.hdr"), (5, "narrow.hdr")] {
        let im = if w == 300 {
            img.clone()
        } else {
            hdr_image(5, 9) // narrower than 8: flat scan lines
        };
        let p = dir.path().join(name);
        io::write_radiance(&p, &im, &WriteOptions::default()).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let head = String::from_utf8_lossy(&bytes[..80]);
        assert!(head.starts_with("#?RADIANCE\n"), "{head}");
        assert!(head.contains("FORMAT=32-bit_rle_rgbe\n\n"), "{head}");
        assert!(
            head.contains(&format!("-Y {} +X {}\n", im.height(), im.width())),
            "{head}"
        );
        let back = io::read_radiance(&p).unwrap();
        assert_eq!((back.width(), back.height()), (im.width(), im.height()));
        for i in 0..im.width() * im.height() {
            let max = (0..3)
                .map(|c| im.channels[c].data()[i])
                .fold(0f32, f32::max);
            for c in 0..3 {
                let (x, y) = (im.channels[c].data()[i], back.channels[c].data()[i]);
                // RGBE: 8-bit mantissas on the largest component's exponent; floor on write,
                // +0.5 on read, so the error is below one step, 2^e/256 <= max/128
                assert!((x - y).abs() <= max / 128.0, "{x} vs {y} (max {max})");
            }
        }
    }
}

#[test]
fn pfm_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let mut img = hdr_image(11, 6);
    img.channels[2].set(3, 4, -7.25); // PFM keeps negatives
    let p = dir.path().join("a.PFM");
    io::write_radiance(&p, &img, &WriteOptions::default()).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    assert!(bytes.starts_with(b"PF\n11 6\n-1.0\n"));
    // first stored row is the bottom one (little-endian)
    let first = f32::from_le_bytes(bytes[13..17].try_into().unwrap());
    assert_eq!(first, img.channels[0].get(0, 5));
    assert_eq!(io::read_radiance(&p).unwrap(), img);
}

#[test]
fn non_finite_values_are_read_back_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let mut img = hdr_image(8, 8);
    img.channels[0].set(1, 1, f32::NAN);
    img.channels[1].set(2, 2, f32::INFINITY);
    for name in ["a.pfm", "a.exr"] {
        let p = dir.path().join(name);
        io::write_radiance(&p, &img, &WriteOptions::default()).unwrap();
        let back = io::read_radiance(&p).unwrap();
        assert_eq!(io::count_non_finite(&back), 2, "{name}");
    }
}

#[test]
fn writer_and_reader_errors() {
    let dir = tempfile::tempdir().unwrap();
    let img = hdr_image(8, 8);
    let p = dir.path().join("out.tiff");
    let e = io::write_radiance(&p, &img, &WriteOptions::default()).unwrap_err();
    assert!(e.is_usage());
    let m = e.to_string();
    assert!(
        m.contains("out.tiff") && m.contains(".exr, .hdr, .pfm"),
        "{m}"
    );
    assert!(!p.exists());

    // a folder that does not exist
    let p = dir.path().join("no/such/dir/out.exr");
    let e = io::write_radiance(&p, &img, &WriteOptions::default()).unwrap_err();
    assert!(matches!(e, Error::Io { .. }));
    assert!(e.to_string().contains("no/such/dir/out.exr"), "{e}");

    // reading garbage
    for name in ["bad.exr", "bad.hdr", "bad.pfm"] {
        let p = dir.path().join(name);
        std::fs::write(&p, "garbage, not an image").unwrap();
        let e = io::read_radiance(&p).unwrap_err();
        assert!(matches!(e, Error::Input { .. }), "{name}");
        assert!(e.to_string().contains(name));
    }
    // truncated EXR
    let p = dir.path().join("t.exr");
    io::write_radiance(&p, &hdr_image(64, 64), &WriteOptions::default()).unwrap();
    let b = std::fs::read(&p).unwrap();
    std::fs::write(&p, &b[..b.len() / 2]).unwrap();
    let m = err_text(io::read_radiance(&p));
    assert!(m.contains("t.exr") && m.contains("OpenEXR"), "{m}");
}

// ---------------------------------------------------------------------------------------
// previews and atomic writes

#[test]
fn ldr_previews_png_and_jpeg() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (24usize, 10usize);
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
    let p = dir.path().join("p.png");
    io::write_ldr(&p, w, h, &rgb).unwrap();
    let back = image::open(&p).unwrap().to_rgb8();
    assert_eq!(back.as_raw(), &rgb); // PNG is lossless
    let p = dir.path().join("p.JPG");
    io::write_ldr(&p, w, h, &rgb).unwrap();
    let back = image::open(&p).unwrap().to_rgb8();
    assert_eq!(back.dimensions(), (24, 10));

    let e = io::write_ldr(&dir.path().join("x.png"), w, h, &rgb[1..]).unwrap_err();
    assert!(e.is_usage());
    let e = io::write_ldr(&dir.path().join("x.gif"), w, h, &rgb).unwrap_err();
    assert!(e.is_usage() && e.to_string().contains("x.gif"));
    // nothing but the two previews in the folder
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
}

fn entries(d: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn atomic_write_leaves_nothing_behind_on_failure() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("out.txt");

    // the closure writes part of the file, then fails
    let e = io::atomic_write(&p, |tmp| {
        std::fs::write(tmp, "half").unwrap();
        Err(Error::Numerical("boom".into()))
    })
    .unwrap_err();
    assert_eq!(e.to_string(), "boom");
    assert!(entries(dir.path()).is_empty(), "{:?}", entries(dir.path()));

    // success, then a failing overwrite keeps the old content
    io::atomic_write(&p, |tmp| {
        std::fs::write(tmp, "v1").map_err(|e| Error::io(tmp, e))
    })
    .unwrap();
    let _ = io::atomic_write(&p, |tmp| {
        std::fs::write(tmp, "v2-partial").unwrap();
        Err(Error::Numerical("fail".into()))
    });
    assert_eq!(std::fs::read_to_string(&p).unwrap(), "v1");
    assert_eq!(entries(dir.path()), vec!["out.txt".to_string()]);
    io::atomic_write(&p, |tmp| {
        std::fs::write(tmp, "v3").map_err(|e| Error::io(tmp, e))
    })
    .unwrap();
    assert_eq!(std::fs::read_to_string(&p).unwrap(), "v3");

    // an I/O error inside names the destination, not the temporary file
    let e = io::atomic_write(&p, |tmp| {
        Err(Error::io(tmp, std::io::Error::other("disk full")))
    })
    .unwrap_err();
    assert_eq!(e.to_string(), format!("{}: disk full", p.display()));

    // a folder that does not exist: the closure never runs, nothing is created
    let q = dir.path().join("missing").join("out.txt");
    let mut ran = false;
    let e = io::atomic_write(&q, |_| {
        ran = true;
        Ok(())
    })
    .unwrap_err();
    assert!(!ran);
    assert!(matches!(e, Error::Io { .. }));
    assert!(e.to_string().contains("does not exist"), "{e}");
    assert!(!dir.path().join("missing").exists());
}

#[cfg(unix)]
#[test]
fn read_only_folder_gives_io_error_naming_the_path() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let ro = dir.path().join("ro");
    std::fs::create_dir(&ro).unwrap();
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o555)).unwrap();
    if std::fs::write(ro.join("probe"), "x").is_ok() {
        // running as root: permissions are not enforced, nothing to test
        let _ = std::fs::remove_file(ro.join("probe"));
        return;
    }
    let p = ro.join("out.exr");
    let e = io::write_radiance(&p, &hdr_image(8, 8), &WriteOptions::default()).unwrap_err();
    assert!(matches!(e, Error::Io { .. }));
    assert!(e.to_string().contains("ro/out.exr"), "{e}");
    assert!(entries(&ro).is_empty());
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o755)).unwrap();
}
