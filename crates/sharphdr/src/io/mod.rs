//! Reading and writing: frames with EXIF, HDR results (OpenEXR, Radiance, PFM), 8-bit
//! previews, exposure-time lists. Every writer is atomic (temporary file + rename).

pub mod crc;
pub mod decode;
pub mod exif;
pub mod orient;
pub mod read;
pub mod times;
pub mod write;

pub use crc::crc32;
pub use decode::{
    decode_codes, load_bracket, load_bracket_with, load_frame, load_frame_with, Limits, MAX_PIXELS,
    MIN_SIDE,
};
pub use exif::{parse_exif, ExifRecord, ExifTime, MAX_EXIF_EXPOSURE_S};
pub use read::{count_non_finite, read_radiance};
pub use times::parse_times;
pub use write::{
    atomic_write, write_ldr, write_radiance, ExrCompression, HdrFormat, WriteOptions,
    HDR_EXTENSIONS, JPEG_QUALITY,
};
