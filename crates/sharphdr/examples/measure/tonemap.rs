//! `tonemap-look DEV OUT`: the tone-mapping operators side by side on the evaluation scenes.
use sharphdr::tonemap::{self, ReinhardParams};
use sharphdr::{Image, Plane};
use std::path::Path;

fn read_exr_image_crate(path: &Path) -> Image {
    let img = image::open(path).unwrap().into_rgb32f();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut ch: Vec<Vec<f32>> = (0..3).map(|_| Vec::with_capacity(w * h)).collect();
    for p in img.pixels() {
        for (c, v) in ch.iter_mut().zip(p.0) {
            c.push(v);
        }
    }
    Image::from_planes(ch.into_iter().map(|d| Plane::from_vec(w, h, d)).collect())
}

/// Writes the global (left) and local (right) operators' results on the evaluation scenes of
/// `dev` (their `*-static5/gt.exr`) to `out`, to look at by hand.
pub fn look_at_eval_scenes(dev: &Path, out: &Path) {
    std::fs::create_dir_all(out).unwrap();
    for s in [
        "Desk",
        "Grace_Cathedral",
        "MtTamWest",
        "StillLife",
        "memorial",
    ] {
        let img = read_exr_image_crate(&dev.join(format!("{s}-static5/gt.exr")));
        let (w, h) = (img.width() as u32, img.height() as u32);
        let l = tonemap::preview(&img);
        let r = tonemap::reinhard(&img, &ReinhardParams::default());
        let mut both = image::RgbImage::new(w * 2, h);
        for y in 0..h {
            for x in 0..w {
                let i = ((y * w + x) * 3) as usize;
                both.put_pixel(x, y, image::Rgb([r[i], r[i + 1], r[i + 2]]));
                both.put_pixel(x + w, y, image::Rgb([l[i], l[i + 1], l[i + 2]]));
            }
        }
        both.save(out.join(format!("{s}.png"))).unwrap();
    }
}

/// Times the default preview on a 24 MP image (6000 x 4000): `src` (an .exr, tiled up to that
/// size by nearest neighbour) or a synthetic scene of a lamp-lit room with a window; prints the
/// median of 5 runs per thread count (1, 2, all) and whether the outputs are equal.
pub fn preview_speed(src: Option<&Path>) {
    let (w, h) = (6000usize, 4000usize);
    let img = match src {
        Some(p) => {
            let s = read_exr_image_crate(p);
            let (sw, sh) = (s.width(), s.height());
            Image::from_planes(
                (0..3)
                    .map(|c| Plane::from_fn(w, h, |x, y| s.channels[c].get(x * sw / w, y * sh / h)))
                    .collect(),
            )
        }
        None => Image::from_planes(
            (0..3)
                .map(|c| {
                    Plane::from_fn(w, h, |x, y| {
                        let tex = 1.0 + 0.3 * ((x as f32 * 0.05).sin() * (y as f32 * 0.03).cos());
                        let window = if x > 4000 && y < 2000 { 300.0 } else { 1.0 };
                        let dx = x as f32 - 1500.0;
                        let dy = y as f32 - 2500.0;
                        let lamp = 2000.0 / (1.0 + (dx * dx + dy * dy) / 400.0);
                        (0.2 + 0.1 * c as f32) * tex * window + lamp
                    })
                })
                .collect(),
        ),
    };
    let mut outputs = Vec::new();
    let all = std::thread::available_parallelism().map_or(1, |n| n.get());
    for threads in [1, 2, all] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut ms = Vec::new();
        let mut out = Vec::new();
        for _ in 0..5 {
            let t0 = std::time::Instant::now();
            out = pool.install(|| tonemap::preview(&img));
            ms.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        ms.sort_by(f64::total_cmp);
        println!(
            "preview {w}x{h} ({} MP) on {threads} thread(s): median {:.0} ms (min {:.0}, max {:.0})",
            w * h / 1_000_000,
            ms[2],
            ms[0],
            ms[4]
        );
        outputs.push(out);
    }
    println!(
        "outputs equal across thread counts: {}",
        outputs.windows(2).all(|p| p[0] == p[1])
    );
    // the two halves on all threads: the operator, the sRGB encoding
    let t0 = std::time::Instant::now();
    let lin = tonemap::Operator::default().apply(&img);
    let t1 = std::time::Instant::now();
    let _ = tonemap::encode_u8(&lin, tonemap::Encoding::Srgb);
    println!(
        "operator {:.0} ms, sRGB encoding {:.0} ms",
        (t1 - t0).as_secs_f64() * 1e3,
        t1.elapsed().as_secs_f64() * 1e3
    );
}
