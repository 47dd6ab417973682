//! Metadata: the preview (JPEG and PNG) and `tonemap` outputs (PNG, JPEG, TIFF) carry the reference frame's camera, lens and capture
//! time plus the merged exposure range (read back with kamadak-exif); the EXR header carries
//! the exposure times and the software name (read back with the `exr` crate).
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::metadata;

fn frame_rgb(w: usize, h: usize, t: f64) -> Vec<u8> {
    let mut v = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let e = 0.02
                * (1.0 + 30.0 * (x as f64 / w as f64))
                * (1.2 + ((x as f64 * 0.7).sin() * (y as f64 * 0.45).cos()));
            for k in [0.9, 1.0, 0.8] {
                let c = (e * k * t * 8.0).clamp(0.0, 1.0).powf(1.0 / 2.2);
                v.push((c * 255.0).round() as u8);
            }
        }
    }
    v
}

/// JPEG frames with Make/Model/Lens/DateTimeOriginal and ExposureTime; frame i is taken at
/// second i, so the reference (the middle exposure) has "...:01".
fn camera_bracket(dir: &Path, times: &[f64]) -> Vec<PathBuf> {
    use image::ImageEncoder;
    times
        .iter()
        .enumerate()
        .map(|(i, &t)| {
            let mut jpg = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpg, 95)
                .write_image(
                    &frame_rgb(64, 48, t),
                    64,
                    48,
                    image::ExtendedColorType::Rgb8,
                )
                .unwrap();
            let block = metadata::ExifBlock {
                make: Some("TestCam".into()),
                model: Some("Model X".into()),
                lens: Some("50mm f/1.8".into()),
                datetime: Some(format!("2024:05:06 07:08:{:02}", i)),
                exposure_time: Some(t),
                f_number: Some(8.0),
                iso: Some(100),
                ..Default::default()
            };
            let out = metadata::embed_jpeg(&jpg, &block.to_tiff()).unwrap();
            let p = dir.join(format!("f{i}.jpg"));
            std::fs::write(&p, out).unwrap();
            p
        })
        .collect()
}

fn read_exif(p: &Path) -> exif::Exif {
    let f = std::fs::File::open(p).unwrap();
    exif::Reader::new()
        .read_from_container(&mut std::io::BufReader::new(f))
        .unwrap_or_else(|e| panic!("{}: no readable EXIF: {e}", p.display()))
}

fn text(e: &exif::Exif, tag: exif::Tag) -> String {
    let f = e
        .get_field(tag, exif::In::PRIMARY)
        .unwrap_or_else(|| panic!("{tag} missing"));
    match &f.value {
        exif::Value::Ascii(v) => String::from_utf8_lossy(&v[0]).into_owned(),
        exif::Value::Undefined(v, _) => String::from_utf8_lossy(v).into_owned(),
        other => panic!("{tag}: unexpected {other:?}"),
    }
}

#[test]
fn preview_and_exr_carry_camera_and_exposure_metadata() {
    let d = tempfile::tempdir().unwrap();
    let f = camera_bracket(d.path(), &[1.0 / 512.0, 1.0 / 128.0, 1.0 / 32.0]);
    // the frames' times come from the EXIF written above (no --times)
    for ext in ["jpg", "png"] {
        let out = d.path().join(format!("out-{ext}.exr"));
        let prev = d.path().join(format!("prev.{ext}"));
        let o = Command::new(env!("CARGO_BIN_EXE_sharphdr"))
            .arg("merge")
            .args(&f)
            .arg("-o")
            .arg(&out)
            .arg("--preview")
            .arg(&prev)
            .args(["--no-deblur", "--no-align", "--quiet"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // still an image of the right size
        let im = image::open(&prev).unwrap();
        assert_eq!((im.width(), im.height()), (64, 48));
        let e = read_exif(&prev);
        assert_eq!(text(&e, exif::Tag::Make), "TestCam");
        assert_eq!(text(&e, exif::Tag::Model), "Model X");
        assert_eq!(text(&e, exif::Tag::LensModel), "50mm f/1.8");
        assert_eq!(
            text(&e, exif::Tag::DateTimeOriginal),
            "2024:05:06 07:08:01",
            "the reference (middle exposure) frame's capture time"
        );
        let want = "sharphdr merge of 3 frames, 1/512 s - 1/32 s";
        assert_eq!(text(&e, exif::Tag::ImageDescription), want);
        assert!(text(&e, exif::Tag::UserComment).ends_with(want));
        assert!(text(&e, exif::Tag::Software).starts_with("sharphdr "));

        // EXR header: software name and exposure times
        let meta = exr::meta::MetaData::read_from_file(&out, false).unwrap();
        let attrs = &meta.headers[0].own_attributes;
        let sw = attrs.software_name.as_ref().expect("software attribute");
        assert!(sw.to_string().starts_with("sharphdr "), "{sw}");
        let times = attrs
            .other
            .iter()
            .find(|(k, _)| *k == "exposureTimes")
            .map(|(_, v)| format!("{v:?}"))
            .expect("exposureTimes attribute");
        for t in ["0.001953125", "0.0078125", "0.03125"] {
            assert!(times.contains(t), "{times}");
        }
    }
}

#[test]
fn tonemap_outputs_carry_the_exr_camera_metadata() {
    let d = tempfile::tempdir().unwrap();
    let f = camera_bracket(d.path(), &[1.0 / 512.0, 1.0 / 128.0, 1.0 / 32.0]);
    let out = d.path().join("out.exr");
    let o = Command::new(env!("CARGO_BIN_EXE_sharphdr"))
        .arg("merge")
        .args(&f)
        .arg("-o")
        .arg(&out)
        .args(["--no-align", "--quiet"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // the EXR records the reference frame's camera, lens and capture time
    let meta = exr::meta::MetaData::read_from_file(&out, false).unwrap();
    let attrs = &meta.headers[0].own_attributes;
    assert_eq!(
        attrs
            .capture_date
            .as_ref()
            .map(|t| t.to_string())
            .as_deref(),
        Some("2024:05:06 07:08:01")
    );
    for (ext, bits) in [("tif", 16u8), ("tif", 8), ("png", 16), ("jpg", 8)] {
        let tm = d.path().join(format!("tm{bits}.{ext}"));
        let o = Command::new(env!("CARGO_BIN_EXE_sharphdr"))
            .arg("tonemap")
            .arg(&out)
            .arg("-o")
            .arg(&tm)
            .args(["--bits", &bits.to_string(), "--quiet"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // still a decodable image of the right size and depth after the EXIF went in
        let im = image::open(&tm).unwrap_or_else(|e| panic!("{}: {e}", tm.display()));
        assert_eq!((im.width(), im.height()), (64, 48), "{}", tm.display());
        let depth16 = matches!(im, image::DynamicImage::ImageRgb16(_));
        assert_eq!(depth16, bits == 16, "{}", tm.display());
        let e = read_exif(&tm);
        assert_eq!(text(&e, exif::Tag::Make), "TestCam", "{}", tm.display());
        assert_eq!(text(&e, exif::Tag::Model), "Model X");
        assert_eq!(text(&e, exif::Tag::LensModel), "50mm f/1.8");
        assert_eq!(text(&e, exif::Tag::DateTimeOriginal), "2024:05:06 07:08:01");
        assert_eq!(
            text(&e, exif::Tag::ImageDescription),
            "sharphdr merge of 3 frames, 1/512 s - 1/32 s"
        );
        assert!(text(&e, exif::Tag::Software).contains("tone-mapped by sharphdr"));
    }
    // an HDR without such attributes (PFM) still gets the software tag
    let pfm = d.path().join("out.pfm");
    let o = Command::new(env!("CARGO_BIN_EXE_sharphdr"))
        .arg("merge")
        .args(&f)
        .arg("-o")
        .arg(&pfm)
        .args(["--no-align", "--quiet"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let tm = d.path().join("pfm.tif");
    let o = Command::new(env!("CARGO_BIN_EXE_sharphdr"))
        .arg("tonemap")
        .arg(&pfm)
        .arg("-o")
        .arg(&tm)
        .arg("--quiet")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let e = read_exif(&tm);
    assert!(text(&e, exif::Tag::Software).starts_with("sharphdr "));
    assert!(e.get_field(exif::Tag::Make, exif::In::PRIMARY).is_none());
}
