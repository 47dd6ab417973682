//! Display previews of radiance.
use crate::image::Image;

/// A tone-mapped 8-bit sRGB preview, interleaved RGB.
pub fn preview(radiance: &Image) -> Vec<u8> {
    let _ = radiance;
    todo!()
}
