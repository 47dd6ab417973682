//! Brackets simulated from the real data in `../shared/data` for the deblurring's tests (and
//! the `measure` example's `deblur-explore`): a real HDR image (StillLife), a gamma 2.2
//! response, real shake kernels (Levin 2009), Poisson-Gaussian noise and 8-bit
//! quantisation, frames already aligned.
#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sharphdr::deblur::{deblur, DeblurInput, DeblurParams, Kernel};
use sharphdr::fft::convolve_same;
use sharphdr::{Image, Plane, ResponseCurve};
use std::path::{Path, PathBuf};

/// The shared data these simulations read: `../shared/data` beside the checkout.
pub fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
}

/// The files the simulations read (all must exist).
pub fn data_files() -> Vec<PathBuf> {
    let d = data_dir();
    let mut v = vec![d.join("hdr_gt/StillLife.exr")];
    v.extend((1..=8).map(|k| d.join(format!("kernels/levin2009/levin09_kernel{k}.txt"))));
    v
}

pub const GAMMA: f64 = 2.2;

pub fn levin(k: usize) -> Kernel {
    kernel_txt(&data_dir().join(format!("kernels/levin2009/levin09_kernel{k}.txt")))
}

/// A kernel stored as text (one row per line, taps separated by spaces), padded to an odd size
/// and centred on its centroid (integer shift), as the evaluation's kernels are.
pub fn kernel_txt(path: &std::path::Path) -> Kernel {
    let text = std::fs::read_to_string(path).expect("kernel text");
    let rows: Vec<Vec<f32>> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    let n = rows
        .len()
        .max(rows.iter().map(|r| r.len()).max().unwrap_or(0));
    let size = n | 1;
    let mut data = vec![0.0f32; size * size];
    for (y, r) in rows.iter().enumerate() {
        for (x, &v) in r.iter().enumerate() {
            data[y * size + x] = v;
        }
    }
    let k = Kernel::from_taps(size, data);
    let (cx, cy) = k.centroid();
    let c = (size / 2) as f64;
    k.shifted((c - cx).round() as isize, (c - cy).round() as isize)
}

/// StillLife, area-downscaled by `factor`, scaled like a metered camera (the middle exposure
/// puts the log-average luminance at 0.18 of full scale).
pub fn scene(factor: usize) -> Image {
    let img = image::open(data_dir().join("hdr_gt/StillLife.exr"))
        .expect("StillLife.exr")
        .into_rgb32f();
    let (w, h) = (
        img.width() as usize / factor,
        img.height() as usize / factor,
    );
    let mut planes = vec![Plane::<f32>::new(w, h); 3];
    for y in 0..h {
        for x in 0..w {
            for (c, plane) in planes.iter_mut().enumerate() {
                let mut s = 0.0f32;
                for v in 0..factor {
                    for u in 0..factor {
                        let p = img.get_pixel((x * factor + u) as u32, (y * factor + v) as u32);
                        s += p.0[c].max(0.0);
                    }
                }
                plane.set(x, y, s / (factor * factor) as f32);
            }
        }
    }
    let e = Image::from_planes(planes);
    let lum = e.luminance();
    let mx = lum.data().iter().cloned().fold(0.0f32, f32::max);
    let logavg = (lum
        .data()
        .iter()
        .map(|&v| (v.max(1e-6 * mx) as f64).ln())
        .sum::<f64>()
        / lum.len() as f64)
        .exp();
    let s = (0.18 / (logavg * TIMES[2])) as f32;
    Image::from_planes(e.channels.iter().map(|p| p.map(|v| v * s)).collect())
}

pub const TIMES: [f64; 5] = [
    1.0 / 512.0,
    1.0 / 256.0,
    1.0 / 128.0,
    1.0 / 64.0,
    1.0 / 32.0,
];

pub fn gamma_curve() -> ResponseCurve {
    let mut t = [0.0; 256];
    let g128 = GAMMA * (128.0f64 / 255.0).ln();
    for (z, v) in t.iter_mut().enumerate() {
        *v = GAMMA * ((z as f64).max(0.5) / 255.0).ln() - g128;
    }
    ResponseCurve { g: vec![t; 3] }
}

/// A simulated bracket: frames (codes), exposures (so that `curve.exposure(Z) / exposure` is
/// the scene radiance), the truth cropped to the frame and a simple hat-weighted merge.
pub struct Sim {
    pub frames: Vec<Image>,
    pub exposures: Vec<f64>,
    pub truth: Image,
    pub merged: Image,
    pub kernels: Vec<Kernel>,
    pub curve: ResponseCurve,
}

pub fn simulate(kernels: Vec<Kernel>, noise: bool, seed: u64) -> Sim {
    let full = scene(4);
    let m = 16; // margin so the blur sees real scene content at the borders
    let (fw, fh) = (full.width(), full.height());
    let (w, h) = (fw - 2 * m, fh - 2 * m);
    let crop = |p: &Plane<f32>| Plane::from_fn(w, h, |x, y| p.get(x + m, y + m));
    let truth = Image::from_planes(full.channels.iter().map(crop).collect());
    let curve = gamma_curve();
    let c0 = (255.0f64 / 128.0).powf(GAMMA); // exposure(255)
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut frames = Vec::new();
    for (i, k) in kernels.iter().enumerate() {
        let mut planes = Vec::new();
        for c in 0..3 {
            let b = convolve_same(&full.channels[c], k.data(), k.size());
            let b = crop(&b);
            let z = b.map(|v| v);
            let mut z = z;
            for v in z.data_mut() {
                let mut x = *v as f64 * TIMES[i];
                if noise {
                    let sd = (x.clamp(0.0, 1.0) / 6000.0 + (0.4f64 / 255.0).powi(2)).sqrt();
                    // Box-Muller, seeded
                    let (u1, u2): (f64, f64) = (rng.gen_range(1e-12..1.0), rng.gen());
                    x += sd * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                }
                let code = (255.0 * x.clamp(0.0, 1.0).powf(1.0 / GAMMA)).round();
                *v = code as f32;
            }
            planes.push(z);
        }
        frames.push(Image::from_planes(planes));
    }
    let exposures: Vec<f64> = TIMES.iter().map(|t| t * c0).collect();
    // hat-weighted merge (the classic initial E)
    let mut merged = Image::new(w, h, 3);
    for c in 0..3 {
        for y in 0..h {
            for x in 0..w {
                let (mut num, mut den) = (0.0f64, 0.0f64);
                for (i, f) in frames.iter().enumerate() {
                    let z = f.channels[c].get(x, y) as f64;
                    let wt = if z <= 2.0 || z >= 253.0 {
                        0.0
                    } else {
                        z.min(255.0 - z) * TIMES[i]
                    };
                    num += wt * curve.exposure(c, z as f32) as f64 / exposures[i];
                    den += wt;
                }
                let v = if den > 0.0 {
                    num / den
                } else if frames[0].channels[c].get(x, y) >= 128.0 {
                    curve.exposure(c, 255.0) as f64 / exposures[0]
                } else {
                    curve.exposure(c, 0.0) as f64 / exposures[4]
                };
                merged.channels[c].set(x, y, v as f32);
            }
        }
    }
    Sim {
        frames,
        exposures,
        truth,
        merged,
        kernels,
        curve,
    }
}

/// RMSE of log2 luminance against the truth over pixels at least `border` from the edge whose
/// truth lies in the range the bracket measures (not clipped in every frame), and the mu-law
/// PSNR (mu = 5000, peak = that range's top) of the evaluation.
pub fn errors(img: &Image, truth: &Image, border: usize) -> (f64, f64) {
    let (a, t) = (img.luminance(), truth.luminance());
    let (w, h) = (a.width(), a.height());
    let peak = 1.0 / TIMES[0]; // full scale of the shortest frame
    let lo = 2.0 / 255.0 / TIMES[4];
    let mu = 5000.0f64;
    let (mut s, mut n, mut se) = (0.0f64, 0usize, 0.0f64);
    for y in border..h - border {
        for x in border..w - border {
            let tv = t.get(x, y) as f64;
            if tv > peak || tv < lo {
                continue;
            }
            let av = (a.get(x, y) as f64).max(1e-9);
            s += (av.log2() - tv.log2()).powi(2);
            let m = |v: f64| (1.0 + mu * (v / peak).clamp(0.0, 1.0)).ln() / (1.0 + mu).ln();
            se += (m(av) - m(tv)).powi(2);
            n += 1;
        }
    }
    (
        (s / n as f64).sqrt(),
        10.0 * (1.0 / (se / n as f64)).log10(),
    )
}

/// [`errors`] at the best whole-pixel registration within one pixel (the best PSNR-mu), as the
/// evaluation's scorer registers (by up to 4 px). A blind result's geometry is fixed by the
/// estimated reference kernel's centroid rounded to a whole pixel, and the truth's kernels
/// are centred only to the nearest pixel (`levin`), so the two can differ by one pixel that
/// says nothing about the deblurring (here it cost 4.5 dB PSNR-mu unregistered).
pub fn errors_registered(img: &Image, truth: &Image, border: usize) -> (f64, f64) {
    let mut best = (f64::NAN, f64::MIN);
    for dy in -1isize..=1 {
        for dx in -1isize..=1 {
            let moved = Image::from_planes(
                img.channels
                    .iter()
                    .map(|p| {
                        Plane::from_fn(p.width(), p.height(), |x, y| {
                            let sx = (x as isize + dx).clamp(0, p.width() as isize - 1);
                            let sy = (y as isize + dy).clamp(0, p.height() as isize - 1);
                            p.get(sx as usize, sy as usize)
                        })
                    })
                    .collect(),
            );
            let e = errors(&moved, truth, border);
            if e.1 > best.1 {
                best = e;
            }
        }
    }
    best
}

/// Every pixel of every frame valid (the simulated frames are aligned).
pub fn all_valid(sim: &Sim) -> Vec<Plane<u8>> {
    let (w, h) = (sim.truth.width(), sim.truth.height());
    vec![Plane::filled(w, h, 1u8); sim.frames.len()]
}

/// The deblurring's input for a simulated bracket, the middle frame the reference.
pub fn input<'a>(sim: &'a Sim, valid: &'a [Plane<u8>]) -> DeblurInput<'a> {
    DeblurInput {
        frames: &sim.frames,
        valid,
        exposures: &sim.exposures,
        light: &sim.exposures,
        curve: &sim.curve,
        initial: &sim.merged,
        reference: 2,
        cancel: None,
    }
}

pub fn run(sim: &Sim, params: &DeblurParams) -> sharphdr::deblur::DeblurOutput {
    let valid = all_valid(sim);
    let input = input(sim, &valid);
    deblur(&input, params, &mut |_| {}).expect("deblur")
}
