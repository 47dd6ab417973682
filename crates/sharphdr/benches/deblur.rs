//! Criterion benchmarks of the deblurring's building blocks: the real 2-D FFT at the sizes
//! the deblur uses (the kernel-estimation crop's grid and the full-resolution grid of a
//! 2000x1500 frame).
//!
//! `cargo bench -p sharphdr --bench deblur`.

use criterion::{criterion_group, criterion_main, Criterion};
use sharphdr::fft::Fft2;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("fft");
    g.sample_size(10);
    for (w, h) in [(450usize, 450usize), (2048, 1536)] {
        let fft = Fft2::new(w, h);
        let x: Vec<f32> = (0..w * h)
            .map(|i| ((i * 7919) % 1000) as f32 * 1e-3)
            .collect();
        let mut s = fft.new_spectrum();
        let mut y = vec![0.0f32; w * h];
        g.bench_function(format!("forward+inverse {w}x{h}"), |b| {
            b.iter(|| {
                fft.forward(&x, &mut s);
                fft.inverse(&mut s, &mut y);
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
