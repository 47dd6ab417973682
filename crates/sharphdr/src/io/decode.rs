//! Decoding frames (JPEG, PNG, TIFF; 8/16-bit; grey/RGB) into [`Frame`]s.
//!
//! A file is read once into memory; its format is recognised by its first bytes (not by its
//! extension), its EXIF parsed from the same bytes, and its pixels decoded by the `image`
//! crate straight into an interleaved byte buffer, which is then split into planar `f32` code
//! values in parallel (one pass, no further copies). Alpha is dropped (grey + alpha gives
//! grey). EXIF orientation is ignored: the frames of a bracket share it.
use crate::bracket::{Bracket, Frame, Seconds, TimeSource};
use crate::error::{Error, Result};
use crate::image::{Image, Plane};
use crate::io::exif::{parse_exif, ExifRecord, ExifTime};
use image::{ColorType, ImageDecoder};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// The default largest image accepted, in pixels (width x height): 200 megapixels. Larger
/// images are refused before any pixel is decoded (decompression bombs).
pub const MAX_PIXELS: usize = 200_000_000;

/// The default smallest accepted width and height, in pixels.
pub const MIN_SIDE: usize = 8;

/// Size limits applied while decoding frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Largest accepted `width * height`; default [`MAX_PIXELS`].
    pub max_pixels: usize,
    /// Smallest accepted width and height; default [`MIN_SIDE`] (the alignment pyramid and
    /// the response samples need some room).
    pub min_side: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_pixels: MAX_PIXELS,
            min_side: MIN_SIDE,
        }
    }
}

/// The container formats sharphdr decodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Format {
    Jpeg,
    Png,
    Tiff,
}

impl Format {
    fn name(self) -> &'static str {
        match self {
            Format::Jpeg => "JPEG",
            Format::Png => "PNG",
            Format::Tiff => "TIFF",
        }
    }
}

fn sniff(path: &Path, bytes: &[u8]) -> Result<Format> {
    if bytes.is_empty() {
        return Err(Error::input(
            path,
            "file is empty (expected a JPEG, PNG or TIFF image)",
        ));
    }
    if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        return Ok(Format::Jpeg);
    }
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        return Ok(Format::Png);
    }
    if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") {
        return Ok(Format::Tiff);
    }
    let start: String = bytes
        .iter()
        .take(8)
        .flat_map(|&b| std::ascii::escape_default(b))
        .map(char::from)
        .collect();
    let named = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| format!("is named .{e} but "))
        .unwrap_or_default();
    Err(Error::input(
        path,
        format!("{named}is not a JPEG, PNG or TIFF image (it starts with \"{start}\")"),
    ))
}

/// Whether a JPEG's entropy-coded data reaches an end-of-image marker. The decoder is lenient
/// and fills a truncated file's missing rows with grey; a bracket must not be merged from that.
fn jpeg_is_complete(b: &[u8]) -> bool {
    let mut i = 2; // after SOI
    while i + 4 <= b.len() {
        if b[i] != 0xFF {
            return false;
        }
        let m = b[i + 1];
        match m {
            0xFF => i += 1, // fill byte
            0xD9 => return true,
            0x01 | 0xD0..=0xD7 => i += 2,
            _ => {
                let len = u16::from_be_bytes([b[i + 2], b[i + 3]]) as usize;
                i += 2 + len;
                if m == 0xDA {
                    // entropy-coded data: runs until a marker other than a stuffed 0xFF00
                    // or a restart marker
                    loop {
                        match b.get(i..).and_then(|s| s.iter().position(|&x| x == 0xFF)) {
                            None => return false,
                            Some(p) => i += p,
                        }
                        match b.get(i + 1) {
                            None => return false,
                            Some(0x00) | Some(0xD0..=0xD7) | Some(0xFF) => i += 1,
                            Some(_) => break,
                        }
                    }
                }
            }
        }
    }
    b.get(i..i + 2) == Some(&[0xFF, 0xD9])
}

fn decode_error(path: &Path, fmt: Format, e: image::ImageError) -> Error {
    match e {
        image::ImageError::Limits(l) => Error::input(
            path,
            format!(
                "{} image exceeds the decoder's memory limit ({l})",
                fmt.name()
            ),
        ),
        image::ImageError::Unsupported(u) => Error::input(
            path,
            format!(
                "unsupported {} variant ({u}); expected 8- or 16-bit grey or RGB",
                fmt.name()
            ),
        ),
        e => Error::input(
            path,
            format!("cannot decode {}: {e} (truncated or corrupt?)", fmt.name()),
        ),
    }
}

/// Decodes a JPEG, PNG or TIFF held in `bytes` into code values in `[0, 255]` (16-bit
/// divided by 257) and its bit depth (8 or 16). `path` is only used in messages.
pub fn decode_codes(path: &Path, bytes: &[u8], limits: &Limits) -> Result<(Image, u8)> {
    let fmt = sniff(path, bytes)?;
    if fmt == Format::Jpeg && !jpeg_is_complete(bytes) {
        return Err(Error::input(
            path,
            "cannot decode JPEG: no end-of-image marker after the image data (truncated or corrupt?)",
        ));
    }
    let cursor = std::io::Cursor::new(bytes);
    let err = |e| decode_error(path, fmt, e);
    match fmt {
        Format::Jpeg => decode_with(
            path,
            image::codecs::jpeg::JpegDecoder::new(cursor).map_err(err)?,
            limits,
            fmt,
        ),
        Format::Png => decode_with(
            path,
            image::codecs::png::PngDecoder::new(cursor).map_err(err)?,
            limits,
            fmt,
        ),
        Format::Tiff => decode_with(
            path,
            image::codecs::tiff::TiffDecoder::new(cursor).map_err(err)?,
            limits,
            fmt,
        ),
    }
}

fn decode_with(
    path: &Path,
    mut dec: impl ImageDecoder,
    limits: &Limits,
    fmt: Format,
) -> Result<(Image, u8)> {
    let (w, h) = dec.dimensions();
    let (w, h) = (w as usize, h as usize);
    if w < limits.min_side || h < limits.min_side {
        return Err(Error::input(
            path,
            format!(
                "image is {w}x{h}, smaller than the minimum of {m}x{m} pixels",
                m = limits.min_side
            ),
        ));
    }
    if w.saturating_mul(h) > limits.max_pixels {
        return Err(Error::input(
            path,
            format!(
                "image is {w}x{h} = {} pixels, above the limit of {} pixels",
                w.saturating_mul(h),
                limits.max_pixels
            ),
        ));
    }
    let (n_in, n_out, bits) = match dec.color_type() {
        ColorType::L8 => (1, 1, 8),
        ColorType::La8 => (2, 1, 8),
        ColorType::Rgb8 => (3, 3, 8),
        ColorType::Rgba8 => (4, 3, 8),
        ColorType::L16 => (1, 1, 16),
        ColorType::La16 => (2, 1, 16),
        ColorType::Rgb16 => (3, 3, 16),
        ColorType::Rgba16 => (4, 3, 16),
        other => {
            return Err(Error::input(
                path,
                format!(
                    "{} with {other:?} pixels is not supported; expected 8- or 16-bit grey or RGB",
                    fmt.name()
                ),
            ))
        }
    };
    // the decoder's own allocation limit: the output buffer plus generous working room
    let mut il = image::Limits::default();
    let cap = u32::try_from(limits.max_pixels).unwrap_or(u32::MAX);
    il.max_image_width = Some(cap);
    il.max_image_height = Some(cap);
    il.max_alloc = Some((limits.max_pixels as u64).saturating_mul(16));
    dec.set_limits(il).map_err(|e| decode_error(path, fmt, e))?;

    let total = usize::try_from(dec.total_bytes())
        .map_err(|_| Error::input(path, "image too large for this machine's address space"))?;
    let mut buf = vec![0u8; total];
    dec.read_image(&mut buf)
        .map_err(|e| decode_error(path, fmt, e))?;

    let mut planes: Vec<Vec<f32>> = (0..n_out).map(|_| vec![0f32; w * h]).collect();
    let bpp = n_in * (bits as usize / 8);
    let row_in = w * bpp;
    // one row per task: deterministic (pure element-wise), parallel when a single frame is
    // decoded, harmless when frames are already decoded in parallel
    if bits == 8 {
        let lut: [f32; 256] = std::array::from_fn(|i| i as f32);
        convert(&mut planes, &buf, w, row_in, |src, x, c| {
            lut[src[x * n_in + c] as usize]
        });
    } else {
        convert(&mut planes, &buf, w, row_in, |src, x, c| {
            let o = (x * n_in + c) * 2;
            u16::from_ne_bytes([src[o], src[o + 1]]) as f32 / 257.0
        });
    }
    let planes = planes
        .into_iter()
        .map(|p| Plane::from_vec(w, h, p))
        .collect();
    Ok((Image::from_planes(planes), bits))
}

fn convert(
    planes: &mut [Vec<f32>],
    buf: &[u8],
    w: usize,
    row_in: usize,
    get: impl Fn(&[u8], usize, usize) -> f32 + Sync,
) {
    match planes {
        [g] => g
            .par_chunks_mut(w)
            .zip(buf.par_chunks(row_in))
            .for_each(|(g, src)| {
                for (x, v) in g.iter_mut().enumerate() {
                    *v = get(src, x, 0);
                }
            }),
        [r, g, b] => r
            .par_chunks_mut(w)
            .zip(g.par_chunks_mut(w))
            .zip(b.par_chunks_mut(w))
            .zip(buf.par_chunks(row_in))
            .for_each(|(((r, g), b), src)| {
                for x in 0..w {
                    r[x] = get(src, x, 0);
                    g[x] = get(src, x, 1);
                    b[x] = get(src, x, 2);
                }
            }),
        _ => unreachable!("1 or 3 output channels"),
    }
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

/// Decodes one frame with the default [`Limits`]. `time`, when given, overrides EXIF.
///
/// The frame's `index` is 0 and its `exposure` equals its time; [`load_bracket`] sets both
/// for a whole bracket.
pub fn load_frame(path: &Path, time: Option<Seconds>) -> Result<Frame> {
    load_frame_with(path, time, &Limits::default())
}

/// [`load_frame`] with explicit size limits.
pub fn load_frame_with(path: &Path, time: Option<Seconds>, limits: &Limits) -> Result<Frame> {
    if let Some(t) = time {
        if !(t.0.is_finite() && t.0 > 0.0) {
            return Err(Error::InvalidParameter(format!(
                "exposure time {} s given for {} is not a positive number",
                t.0,
                path.display()
            )));
        }
    }
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let (codes, bit_depth) = decode_codes(path, &bytes, limits)?;
    let exif = parse_exif(&bytes);
    let (time, time_source, exif) = match (time, exif) {
        (Some(t), exif) => (t, TimeSource::Given, exif.ok().flatten().map(|r| r.info)),
        (None, Ok(Some(ExifRecord { info, time }))) => match time {
            ExifTime::Valid(t, src) => (t, src, Some(info)),
            ExifTime::Invalid(why) => {
                return Err(Error::input(path, format!("{why}; pass --times")))
            }
            ExifTime::Missing => return Err(no_time(path, "")),
        },
        (None, Ok(None)) => return Err(no_time(path, "")),
        (None, Err(why)) => return Err(no_time(path, &format!(" ({why})"))),
    };
    Ok(Frame {
        path: path.to_path_buf(),
        index: 0,
        codes,
        bit_depth,
        time,
        time_source,
        exposure: time.0,
        exif,
    })
}

fn no_time(path: &Path, extra: &str) -> Error {
    Error::input(
        path,
        format!(
            "no exposure time in EXIF of {}; pass --times{extra}",
            file_name(path)
        ),
    )
}

/// Decodes every frame (in parallel), applies `times` (which override EXIF, in the order of
/// `paths`), validates and sorts them into a [`Bracket`].
///
/// Relative exposures: `time * (iso / iso0) * (f0 / f_number)^2` against the first frame of
/// `paths`, where every frame's EXIF has the aperture (resp. ISO); a factor is left out where
/// any frame lacks it. With `times`, the given values are the exposures (aperture and ISO
/// are not applied). The first failing file in the order of `paths` gives the error.
pub fn load_bracket(paths: &[PathBuf], times: Option<&[Seconds]>) -> Result<Bracket> {
    load_bracket_with(paths, times, &Limits::default())
}

/// [`load_bracket`] with explicit size limits.
pub fn load_bracket_with(
    paths: &[PathBuf],
    times: Option<&[Seconds]>,
    limits: &Limits,
) -> Result<Bracket> {
    if let Some(t) = times {
        if t.len() != paths.len() {
            return Err(Error::InvalidParameter(format!(
                "--times has {} value(s) but {} image(s) were given; expected one time per image",
                t.len(),
                paths.len()
            )));
        }
    }
    let results: Vec<Result<Frame>> = paths
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let mut f = load_frame_with(p, times.map(|t| t[i]), limits)?;
            f.index = i;
            Ok(f)
        })
        .collect();
    let mut frames = results.into_iter().collect::<Result<Vec<Frame>>>()?;
    apply_relative_exposure(&mut frames);
    Bracket::new(frames)
}

/// Sets each frame's `exposure` from its time, aperture and ISO relative to `frames[0]`.
fn apply_relative_exposure(frames: &mut [Frame]) {
    let all_exif = frames.iter().all(|f| f.time_source != TimeSource::Given);
    let all = |get: fn(&crate::bracket::ExifInfo) -> Option<f64>| -> Option<Vec<f64>> {
        if !all_exif {
            return None;
        }
        frames
            .iter()
            .map(|f| f.exif.as_ref().and_then(get))
            .collect()
    };
    let isos = all(|e| e.iso);
    let fnums = all(|e| e.f_number);
    for (i, f) in frames.iter_mut().enumerate() {
        let mut e = f.time.0;
        if let Some(iso) = &isos {
            e *= iso[i] / iso[0];
        }
        if let Some(fnum) = &fnums {
            e *= (fnum[0] / fnum[i]).powi(2);
        }
        f.exposure = e;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sniff_recognises_and_refuses() {
        let p = Path::new("x.jpg");
        assert_eq!(sniff(p, b"\xFF\xD8\xFF\xE0").unwrap(), Format::Jpeg);
        assert_eq!(sniff(p, b"II*\0rest").unwrap(), Format::Tiff);
        let m = sniff(p, b"hello world").unwrap_err().to_string();
        assert!(m.contains("named .jpg but is not a JPEG"), "{m}");
        let m = sniff(p, b"").unwrap_err().to_string();
        assert!(m.contains("empty"), "{m}");
    }

    #[test]
    fn jpeg_completeness_scan() {
        // SOI, APP0 (len 4), SOS (len 2), data with a stuffed FF00 and a restart marker, EOI
        let good = [
            0xFF, 0xD8, 0xFF, 0xE0, 0, 4, 1, 2, 0xFF, 0xDA, 0, 2, 9, 0xFF, 0, 7, 0xFF, 0xD0, 3,
            0xFF, 0xD9,
        ];
        assert!(jpeg_is_complete(&good));
        assert!(!jpeg_is_complete(&good[..good.len() - 2]));
        assert!(!jpeg_is_complete(&good[..10]));
    }
}
