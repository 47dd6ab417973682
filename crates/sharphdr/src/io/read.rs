//! Reading HDR images (OpenEXR, Radiance .hdr, PFM) into linear [`Image`]s.
use crate::error::Result;
use crate::image::Image;
use std::path::Path;

/// Reads an RGB radiance image, chosen by extension.
pub fn read_radiance(path: &Path) -> Result<Image> {
    let _ = path;
    todo!("io helper")
}
