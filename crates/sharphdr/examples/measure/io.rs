//! `io-big CASE` and `io-xcheck DIR`: decode and write timings, files to check by hand.
use sharphdr::io::{self, WriteOptions};
use sharphdr::{Image, Plane, Seconds};
use std::path::{Path, PathBuf};

/// An HDR test image over six decades.
fn hdr_image(w: usize, h: usize) -> Image {
    let ch = |k: f32| {
        Plane::from_fn(w, h, |x, y| {
            let t = (x + w * y) as f32 / (w * h) as f32;
            1e-3 * (1e6f32).powf(t) * (1.0 + 0.1 * k * ((x * 13 + y * 7) % 10) as f32 / 10.0)
        })
    };
    Image::from_planes(vec![ch(1.0), ch(2.0), ch(3.0)])
}

/// Decode and write timings on a five-frame JPEG case such as `bench.py build big`'s
/// `stilllife-2000x1500-shake5` (folder `dir`: frame0.jpg ... frame4.jpg, gt.exr).
pub fn timing_big_decode_and_exr_write(dir: &Path) {
    use std::time::Instant;
    let paths: Vec<PathBuf> = (0..5).map(|i| dir.join(format!("frame{i}.jpg"))).collect();
    let times: Vec<Seconds> = (0..5).map(|i| Seconds(2f64.powi(i))).collect();
    let mut best = f64::MAX;
    let mut bracket = None;
    for _ in 0..3 {
        let t = Instant::now();
        bracket = Some(io::load_bracket(&paths, Some(&times)).unwrap());
        best = best.min(t.elapsed().as_secs_f64());
    }
    let b = bracket.unwrap();
    eprintln!(
        "load_bracket 5 x {}x{}: {:.1} ms (best of 3, {} threads)",
        b.width(),
        b.height(),
        best * 1e3,
        rayon::current_num_threads()
    );
    let t = Instant::now();
    let _ = io::load_frame(&paths[0], Some(Seconds(1.0))).unwrap();
    eprintln!("load_frame 1: {:.1} ms", t.elapsed().as_secs_f64() * 1e3);

    // the case's ground-truth radiance (a real HDR image of that size)
    let img = io::read_radiance(&dir.join("gt.exr")).unwrap();
    assert_eq!((img.width(), img.height()), (b.width(), b.height()));
    let out = tempfile::tempdir().unwrap();
    use exr::compression::Compression as C;
    for (name, c) in [
        ("none", C::Uncompressed),
        ("rle", C::RLE),
        ("zips", C::ZIP1),
        ("zip", C::ZIP16),
        ("piz", C::PIZ),
        ("pxr24", C::PXR24),
    ] {
        for float32 in [false, true] {
            let p = out.path().join(format!("{name}-{float32}.exr"));
            let opts = WriteOptions {
                float32,
                ..Default::default()
            };
            let mut best = f64::MAX;
            for _ in 0..2 {
                let t = Instant::now();
                io::write::write_exr_with(&p, &img, &opts, c).unwrap();
                best = best.min(t.elapsed().as_secs_f64());
            }
            let size = std::fs::metadata(&p).unwrap().len();
            eprintln!(
                "exr {name:6} {}: {:7.1} ms, {:6.2} MB",
                if float32 { "f32 " } else { "half" },
                best * 1e3,
                size as f64 / 1e6
            );
        }
    }
    for name in ["x.exr", "x.hdr", "x.pfm"] {
        let p = out.path().join(name);
        let t = Instant::now();
        io::write_radiance(&p, &img, &WriteOptions::default()).unwrap();
        let w = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let _ = io::read_radiance(&p).unwrap();
        eprintln!(
            "write_radiance {name}: {:.1} ms, read {:.1} ms",
            w * 1e3,
            t.elapsed().as_secs_f64() * 1e3
        );
    }
}

/// Writes sample files into `d` for a manual cross-check with Python (OpenEXR, OpenCV).
pub fn xcheck_write_samples(d: &Path) {
    std::fs::create_dir_all(d).unwrap();
    let img = hdr_image(40, 30);
    let f32o = WriteOptions {
        float32: true,
        ..Default::default()
    };
    io::write_radiance(&d.join("half.exr"), &img, &WriteOptions::default()).unwrap();
    io::write_radiance(&d.join("float.exr"), &img, &f32o).unwrap();
    io::write_radiance(&d.join("a.hdr"), &img, &WriteOptions::default()).unwrap();
    io::write_radiance(&d.join("a.pfm"), &img, &WriteOptions::default()).unwrap();
}
