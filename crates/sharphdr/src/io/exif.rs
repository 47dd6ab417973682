//! EXIF: exposure time, aperture, ISO, camera and lens.
