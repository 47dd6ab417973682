//! Writing kernels for inspection: `kernel-<i>.png` and `kernels.json`.

use super::Kernel;
use crate::error::{Error, Result};
use std::path::Path;

/// Enlargement factor of the kernel PNGs (nearest neighbour), so a 31-tap kernel is 248 px.
const ENLARGE: usize = 8;

/// Writes, into `dir` (created if missing), one `kernel-<i>.png` per kernel (grey, 8-bit,
/// scaled so that its largest tap is white, enlarged 8x nearest-neighbour) and `kernels.json`
/// with, per frame, its index, exposure, size, centroid (x, y in taps) and raw taps
/// (row-major). Every file is written atomically.
pub fn write_kernels(dir: &Path, kernels: &[Kernel], exposures: &[f64]) -> Result<()> {
    if kernels.len() != exposures.len() {
        return Err(Error::InvalidParameter(format!(
            "{} kernels but {} exposures (expected one exposure per kernel)",
            kernels.len(),
            exposures.len()
        )));
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut entries = Vec::new();
    for (i, k) in kernels.iter().enumerate() {
        let n = k.size();
        let max = k.data().iter().cloned().fold(0.0f32, f32::max).max(1e-30);
        let side = n * ENLARGE;
        let mut px = vec![0u8; side * side];
        for y in 0..side {
            for x in 0..side {
                let v = k.get(x / ENLARGE, y / ENLARGE) / max;
                px[y * side + x] = (v * 255.0).round().clamp(0.0, 255.0) as u8;
            }
        }
        let path = dir.join(format!("kernel-{i}.png"));
        crate::io::atomic_write(&path, |tmp| {
            image::save_buffer_with_format(
                tmp,
                &px,
                side as u32,
                side as u32,
                image::ExtendedColorType::L8,
                image::ImageFormat::Png,
            )
            .map_err(|e| Error::io(tmp, std::io::Error::other(e.to_string())))
        })?;
        let (cx, cy) = k.centroid();
        entries.push(serde_json::json!({
            "frame": i,
            "exposure": exposures[i],
            "size": n,
            "centroid": [cx, cy],
            "taps": k.data(),
        }));
    }
    let text = serde_json::to_string_pretty(&serde_json::json!({ "kernels": entries }))
        .map_err(|e| Error::Numerical(format!("kernels.json: {e}")))?;
    let path = dir.join("kernels.json");
    crate::io::atomic_write(&path, |tmp| {
        std::fs::write(tmp, text.as_bytes()).map_err(|e| Error::io(tmp, e))
    })
}
