//! Criterion benchmarks, one group per stage of the classic pipeline, on a bracket simulated
//! from a procedural radiance image (no files needed): 5 frames of 1000x750 RGB, one stop
//! apart, sRGB curve, camera shake growing with exposure, rigid motion.
//!
//! `cargo bench -p sharphdr --bench stages`. The end-to-end comparison against OpenCV is
//! `scripts/bench_vs_opencv.py` (same run, ratio printed).

use criterion::{criterion_group, criterion_main, Criterion};
use sharphdr::image::{Image, Plane};
use sharphdr::synth::{self, SimParams};
use sharphdr::{align, merge, response};

fn scene(w: usize, h: usize) -> Image {
    let p = |k: f32| {
        Plane::from_fn(w, h, |x, y| {
            let (xf, yf) = (x as f32 / w as f32, y as f32 / h as f32);
            let base = 0.05 + 2.0 * xf * xf;
            let tex = 1.0 + 0.5 * ((x as f32 * 0.21).sin() * (y as f32 * 0.13).cos());
            let spot = if (xf - 0.7).hypot(yf - 0.3) < 0.05 {
                40.0
            } else {
                0.0
            };
            (base * tex + spot) * k
        })
    };
    Image::from_planes(vec![p(0.9), p(1.0), p(0.8)])
}

fn bench(c: &mut Criterion) {
    let gt = scene(1000, 750);
    let sim = synth::simulate(
        &gt,
        &SimParams {
            kernels: synth::shake_kernels(&[1.0, 2.0, 4.0, 7.0, 11.0], 7),
            seed: 7,
            ..Default::default()
        },
    )
    .expect("simulate");
    let (w, h) = (sim.width, sim.height);
    let frames: Vec<Image> = sim.frames.iter().map(|f| f.to_image(w, h)).collect();
    let exposures = sim.times.clone();
    let reference = frames.len() / 2;
    let params = align::AlignParams::default();

    let mut g = c.benchmark_group("align");
    g.sample_size(10);
    g.bench_function("estimate one frame", |b| {
        b.iter(|| {
            align::estimate(
                frames[reference].guide_channel(),
                frames[4].guide_channel(),
                &params,
            )
            .unwrap()
        })
    });
    let t = align::estimate(
        frames[reference].guide_channel(),
        frames[4].guide_channel(),
        &params,
    )
    .unwrap();
    g.bench_function("warp one frame", |b| b.iter(|| align::warp(&frames[4], &t)));
    g.finish();

    let valid: Vec<Plane<u8>> = (0..frames.len())
        .map(|_| Plane::filled(w, h, 1u8))
        .collect();
    let mut g = c.benchmark_group("response");
    g.sample_size(10);
    let rp = response::ResponseParams::default();
    g.bench_function("recover", |b| {
        b.iter(|| response::recover(&frames, &valid, &exposures, reference, &rp).unwrap())
    });
    g.finish();
    let curve = response::recover(&frames, &valid, &exposures, reference, &rp).unwrap();

    let mut g = c.benchmark_group("merge");
    g.sample_size(10);
    g.bench_function("merge 5 frames", |b| {
        b.iter(|| merge::merge(&frames, &valid, &exposures, &curve).unwrap())
    });
    g.finish();
    let merged = merge::merge(&frames, &valid, &exposures, &curve).unwrap();

    let dir = std::env::temp_dir().join(format!("sharphdr-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut g = c.benchmark_group("write");
    g.sample_size(10);
    for ext in ["exr", "hdr", "pfm"] {
        let path = dir.join(format!("out.{ext}"));
        g.bench_function(ext, |b| {
            b.iter(|| {
                sharphdr::io::write_radiance(&path, &merged.radiance, &Default::default()).unwrap()
            })
        });
    }
    g.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, bench);
criterion_main!(benches);
