//! Non-blind deconvolution: the shipped sample bracket (`samples/stilllife`) deblurred with
//! given kernels instead of estimated ones. The kernels (and the motions) are the
//! simulation's truth from `samples/stilllife/truth.json`; a kernels.json written by
//! `sharphdr merge --kernels DIR` would do as well.
//!
//! ```text
//! cargo run --release -p sharphdr --example deblur_kernels [-- OUT.exr]
//! ```
use sharphdr::deblur::Kernel;
use sharphdr::synth::Truth;
use sharphdr::{io, Image, Params, Seconds};
use std::path::{Path, PathBuf};

/// Mean squared horizontal and vertical difference of the green channel: a crude sharpness.
fn gradient_energy(img: &Image) -> f64 {
    let g = &img.channels[1];
    let (w, h) = (g.width(), g.height());
    let mut s = 0.0;
    for y in 0..h - 1 {
        for x in 0..w - 1 {
            let v = g.get(x, y) as f64;
            s += (g.get(x + 1, y) as f64 - v).powi(2) + (g.get(x, y + 1) as f64 - v).powi(2);
        }
    }
    s / (w * h) as f64
}

fn main() -> Result<(), sharphdr::Error> {
    let out = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("stilllife-kernels.exr"));
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../samples/stilllife");
    let truth = Truth::read(&sample.join("truth.json"))?;

    // the truth lists the frames short to long, as the bracket sorts them
    let paths: Vec<PathBuf> = truth.frames.iter().map(|f| sample.join(&f.file)).collect();
    let times: Vec<Seconds> = truth.frames.iter().map(|f| Seconds(f.time)).collect();
    let kernels: Vec<Kernel> = truth
        .frames
        .iter()
        .map(|f| {
            let size = f.kernel.len();
            let taps = f.kernel.iter().flatten().map(|&v| v as f32).collect();
            Kernel::from_taps(size, taps)
        })
        .collect();
    for (f, k) in truth.frames.iter().zip(&kernels) {
        println!("{}: {} s, kernel {}x{}", f.file, f.time, k.size(), k.size());
    }

    let bracket = io::load_bracket(&paths, Some(&times))?;
    let params = Params {
        reference: Some(truth.reference),
        alignment_in: Some(truth.frames.iter().map(|f| f.transform()).collect()),
        kernels_in: Some(kernels),
        ..Params::default()
    };
    let rec = sharphdr::reconstruct(bracket, &params, &mut |_| {})?;
    let classic = rec.classic.as_ref().expect("deblurring ran");
    println!(
        "sharpness (green gradient energy): merge {:.4}, deconvolved {:.4}",
        gradient_energy(classic),
        gradient_energy(&rec.radiance)
    );
    io::write_radiance(&out, &rec.radiance, &io::WriteOptions::default())?;
    println!("wrote {}", out.display());
    Ok(())
}
