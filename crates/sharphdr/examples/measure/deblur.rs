//! `deblur-explore`: the deblurring's errors on a simulated bracket for a few prior weights.
use crate::sim::*;
use sharphdr::deblur::{kernel_ncc, DeblurParams, Kernel};

/// Non-blind (and with `BLIND` set, blind) deblurring errors of a simulated bracket against
/// prior weights: `KORD` the Levin kernels of frames 1-4 (default 5,3,2,1), `LAMS` the
/// weights (default 0.001,0.003,0.01).
pub fn explore() {
    let ord: Vec<usize> = std::env::var("KORD")
        .unwrap_or("5,3,2,1".into())
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    let mut kernels = vec![Kernel::delta(1)];
    kernels.extend(ord.iter().map(|&k| levin(k)));
    let sim = simulate(kernels, true, 2);
    let valid = all_valid(&sim);
    let input = input(&sim, &valid);
    for (i, f) in sim.frames.iter().enumerate() {
        let g = f.channels[1].data();
        let lo = g.iter().filter(|&&v| v <= 2.0).count() as f64 / g.len() as f64;
        let hi = g.iter().filter(|&&v| v >= 252.0).count() as f64 / g.len() as f64;
        eprintln!("frame {i}: dark {lo:.3} clipped {hi:.3}");
    }
    let (l0, p0) = errors(&sim.merged, &sim.truth, 16);
    eprintln!("merge: log2 {l0:.4} psnr {p0:.2}");
    let lams: Vec<f64> = std::env::var("LAMS")
        .unwrap_or("0.001,0.003,0.01".into())
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    for &lam in &lams {
        let params = DeblurParams {
            prior_weight: lam,
            ..Default::default()
        };
        let out = sharphdr::deblur::deconvolve(&input, &sim.kernels, &params).unwrap();
        let (l1, p1) = errors(&out, &sim.truth, 16);
        eprintln!("non-blind lam {lam}: log2 {l1:.4} psnr {p1:.2}");
        if std::env::var("BLIND").is_ok() {
            let out = run(&sim, &params);
            let (l1, p1) = errors(&out.radiance, &sim.truth, 16);
            let nccs: Vec<String> = (0..5)
                .map(|i| format!("{:.3}", kernel_ncc(&out.kernels[i], &sim.kernels[i], 3)))
                .collect();
            eprintln!("   blind lam {lam}: log2 {l1:.4} psnr {p1:.2} nccs {nccs:?}");
            for r in &out.iterations {
                eprintln!("     {r:?}");
            }
        }
    }
}
