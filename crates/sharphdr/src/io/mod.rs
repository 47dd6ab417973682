//! Reading and writing: frames with EXIF, HDR results (OpenEXR, Radiance, PFM), 8-bit
//! previews, exposure-time lists. Every writer is atomic (temporary file + rename).

pub mod decode;
pub mod exif;
pub mod read;
pub mod times;
pub mod write;

pub use decode::{load_bracket, load_frame};
pub use read::read_radiance;
pub use times::parse_times;
pub use write::{atomic_write, write_ldr, write_radiance, HdrFormat, WriteOptions};
