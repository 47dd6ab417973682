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
