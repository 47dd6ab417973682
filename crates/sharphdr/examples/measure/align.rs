//! `align-big CASE`: alignment timings of a large case.
use sharphdr::align::{self, AlignParams, Transform};
use sharphdr::{Image, Plane};
use std::path::Path;

fn green(path: &Path) -> Plane<f32> {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8();
    let (w, h) = img.dimensions();
    Plane::from_vec(
        w as usize,
        h as usize,
        img.pixels().map(|p| p[1] as f32).collect(),
    )
}

/// Alignment time of a five-frame case such as `bench.py build big`'s
/// `stilllife-2000x1500-shake5` (folder `case`: frames and truth.json), the four estimates
/// in parallel as the pipeline runs them.
pub fn big_case_timing(case: &Path) {
    use rayon::prelude::*;
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(case.join("truth.json")).unwrap()).unwrap();
    let frames = truth["frames"].as_array().unwrap();
    let r = truth["reference"].as_u64().unwrap() as usize;
    let planes: Vec<_> = frames
        .iter()
        .map(|f| green(&case.join(f["file"].as_str().unwrap())))
        .collect();
    let t0 = std::time::Instant::now();
    let est: Vec<_> = (0..frames.len())
        .into_par_iter()
        .map(|i| {
            if i == r {
                Transform::default()
            } else {
                align::estimate(&planes[r], &planes[i], &AlignParams::default()).unwrap()
            }
        })
        .collect();
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    for (i, t) in est.iter().enumerate() {
        let f = &frames[i];
        eprintln!(
            "frame {i}: estimate {:.2} {:.2} {:.3}  truth {:.2} {:.2} {:.3}",
            t.dx,
            t.dy,
            t.theta_deg,
            f["dx"].as_f64().unwrap(),
            f["dy"].as_f64().unwrap(),
            f["theta_deg"].as_f64().unwrap()
        );
    }
    let img = Image::from_planes(vec![
        planes[0].clone(),
        planes[1].clone(),
        planes[3].clone(),
    ]);
    let t1 = std::time::Instant::now();
    let _ = align::warp(&img, &est[0]);
    let wms = t1.elapsed().as_secs_f64() * 1e3;
    eprintln!("big case: estimate of 4 frames {ms:.0} ms, warp of one RGB frame {wms:.0} ms");
}
