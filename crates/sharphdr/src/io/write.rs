//! Writing HDR results and 8-bit previews, atomically.
use crate::error::Result;
use crate::image::Image;
use std::path::Path;

/// HDR file formats, chosen by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HdrFormat {
    /// OpenEXR (`.exr`), half float unless [`WriteOptions::float32`].
    Exr,
    /// Radiance RGBE (`.hdr`).
    Radiance,
    /// Portable float map (`.pfm`).
    Pfm,
}

/// Options for [`write_radiance`].
#[derive(Clone, Debug, Default)]
pub struct WriteOptions {
    /// Write 32-bit float EXR instead of half.
    pub float32: bool,
    /// Text attributes for formats that carry them (EXR header).
    pub attributes: Vec<(String, String)>,
}

/// Writes `path` atomically: `f` writes a temporary file in the same folder, which is renamed
/// over `path` only when `f` succeeds; on failure nothing is left behind.
pub fn atomic_write(path: &Path, f: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let _ = (path, f);
    todo!("io helper")
}

/// Writes a radiance image; the format comes from the extension (.exr, .hdr, .pfm).
pub fn write_radiance(path: &Path, img: &Image, opts: &WriteOptions) -> Result<()> {
    let _ = (path, img, opts);
    todo!("io helper")
}

/// Writes an 8-bit RGB image (interleaved, `width * height * 3` bytes) as PNG or JPEG by
/// extension.
pub fn write_ldr(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    let _ = (path, width, height, rgb);
    todo!("io helper")
}
