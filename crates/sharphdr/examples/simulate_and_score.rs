//! Simulates a hand-held bracket (camera shake, motion, noise, a camera response) from a
//! ground-truth HDR image, reconstructs it with the classic merge and with the joint
//! deblurring, and scores both against the truth (PSNR-mu, SSIM-mu, log2 RMSE), as
//! `sharphdr simulate`, `merge` and `score` do.
//!
//! ```text
//! cargo run --release -p sharphdr --example simulate_and_score [-- GT.exr]
//! ```
//!
//! Without GT a procedural scene is used (nothing outside the crate is needed); with it, the
//! image is scaled down to 400 px on its longer side.
use sharphdr::image::Codes;
use sharphdr::score::{self, ScoreParams};
use sharphdr::synth::{self, SimParams};
use sharphdr::{io, Bracket, Frame, Image, Params, Plane, Seconds};

/// Blocks of radiance over three decades with soft shading, and a bright disc.
fn procedural_scene(w: usize, h: usize) -> Image {
    let planes = [1.0f32, 0.9, 0.7]
        .iter()
        .map(|&k| {
            Plane::from_fn(w, h, |x, y| {
                let block = ((x / 40) * 7 + (y / 40) * 3) % 9;
                let base = 10f32.powf(block as f32 * 0.375 - 1.5);
                let shade = 1.0 + 0.3 * (x as f32 * 0.05).sin() * (y as f32 * 0.07).cos();
                let (dx, dy) = (x as f32 - 0.7 * w as f32, y as f32 - 0.3 * h as f32);
                let disc = if dx * dx + dy * dy < 100.0 { 20.0 } else { 0.0 };
                k * (base * shade + disc)
            })
        })
        .collect();
    Image::from_planes(planes)
}

fn main() -> Result<(), sharphdr::Error> {
    let (gt, max_side) = match std::env::args().nth(1) {
        Some(p) => (io::read_radiance(std::path::Path::new(&p))?, Some(400)),
        None => (procedural_scene(320, 240), None),
    };
    let params = SimParams {
        frames: 5,
        stops: 1.5,
        // shake growing with the exposure, 1 to 9 px, seeded
        kernels: synth::shake_kernels(&[1.0, 3.0, 5.0, 7.0, 9.0], 7),
        max_shift_px: 4.0,
        max_theta_deg: 0.3,
        seed: 7,
        max_side,
        ..SimParams::default()
    };
    let sim = synth::simulate(&gt, &params)?;
    println!(
        "simulated {} frames of {}x{}",
        sim.frames.len(),
        sim.width,
        sim.height
    );
    let bracket = || {
        let frames = sim
            .frames
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let codes = Codes::from_image(&f.to_image(sim.width, sim.height), 8);
                Frame::from_codes(format!("frame{i}"), i, codes, Seconds(f.time))
            })
            .collect();
        Bracket::new(frames)
    };
    let scoring = ScoreParams {
        lum_range: Some(score::measurable_range(&sim.truth)),
        ..ScoreParams::default()
    };
    for (name, params) in [
        (
            "classic merge",
            Params {
                deblur: None,
                ..Params::default()
            },
        ),
        ("deblurred (default)", Params::default()),
    ] {
        let rec = sharphdr::reconstruct(bracket()?, &params, &mut |_| {})?;
        let s = score::score(&rec.radiance, &sim.gt, &scoring)?;
        println!(
            "{name:>20}: PSNR-mu {:.2} dB, SSIM-mu {:.3}, log2 RMSE {:.3} stops{}",
            s.psnr_mu,
            s.ssim_mu,
            s.log2_rmse,
            match rec.deblur_check {
                Some((_, true)) => " (deblurring rejected by its guard: the merge)",
                _ => "",
            }
        );
    }
    Ok(())
}
