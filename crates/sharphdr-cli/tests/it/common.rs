//! Helpers shared by the CLI integration tests.
#![allow(dead_code)]
use std::path::{Path, PathBuf};
use std::process::Command;

/// The binary under test.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sharphdr"))
}

/// A small synthetic bracket (smooth field + texture, gamma 2.2) as PNGs.
pub fn write_bracket(dir: &Path, times: &[f64], w: u32, h: u32) -> Vec<PathBuf> {
    times
        .iter()
        .enumerate()
        .map(|(i, &t)| {
            let img = image::RgbImage::from_fn(w, h, |x, y| {
                let e = 0.02
                    * (1.0 + 30.0 * (x as f64 / w as f64))
                    * (1.2 + ((x as f64 * 0.7).sin() * (y as f64 * 0.45).cos()));
                let px = |k: f64| {
                    let v = (e * k * t * 8.0).clamp(0.0, 1.0).powf(1.0 / 2.2);
                    (v * 255.0).round() as u8
                };
                image::Rgb([px(0.9), px(1.0), px(0.8)])
            });
            let p = dir.join(format!("f{i}.png"));
            img.save(&p).unwrap();
            p
        })
        .collect()
}
