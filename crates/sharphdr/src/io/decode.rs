//! Decoding frames (JPEG, PNG, TIFF; 8/16-bit; grey/RGB) into [`Frame`]s.
use crate::bracket::{Bracket, Frame, Seconds};
use crate::error::Result;
use std::path::Path;

/// Decodes one frame. `time`, when given, overrides EXIF.
pub fn load_frame(path: &Path, time: Option<Seconds>) -> Result<Frame> {
    let _ = (path, time);
    todo!("io helper")
}

/// Decodes every frame (in parallel), applies `times` (which override EXIF, in the order of
/// `paths`), validates and sorts them into a [`Bracket`].
pub fn load_bracket(paths: &[std::path::PathBuf], times: Option<&[Seconds]>) -> Result<Bracket> {
    let _ = (paths, times);
    todo!("io helper")
}
