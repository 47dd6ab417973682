//! Decoding frames (JPEG, PNG, TIFF; 8/16-bit; grey/RGB) into [`Frame`]s.
//!
//! A file is read once into memory; its format is recognised by its first bytes (not by its
//! extension), its EXIF parsed from the same bytes, and its pixels decoded by the `image`
//! crate straight into an interleaved buffer that the frame then keeps as its [`Codes`] (8-bit:
//! the decoder's buffer itself, no copy; 16-bit: one conversion to `u16`). Alpha is dropped
//! (grey + alpha gives grey). The EXIF orientation is applied right after decoding
//! ([`crate::io::orient`]): frames are upright, each by its own tag, before their sizes are
//! compared.
//! Size limits ([`Limits`]) are checked from the header, before the pixel buffer exists.
use crate::bracket::{Bracket, Frame, Seconds, TimeSource};
use crate::error::{Error, Result};
use crate::image::{CodeData, Codes, Image};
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

/// Decodes a JPEG, PNG or TIFF held in `bytes` into planar `f32` code values in `[0, 255]`
/// (16-bit divided by 257) and its bit depth (8 or 16). `path` is only used in messages.
/// [`decode_compact`] keeps the decoder's own samples instead (4x or 2x smaller).
pub fn decode_codes(path: &Path, bytes: &[u8], limits: &Limits) -> Result<(Image, u8)> {
    let codes = decode_compact(path, bytes, limits)?;
    let bits = codes.bits();
    Ok((codes.to_image(), bits))
}

/// What a file's header says about its pixels, read before any pixel is decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Channels kept after decoding: 1 (grey) or 3 (RGB); alpha is dropped.
    pub channels: usize,
    /// Bits per sample: 8 or 16.
    pub bits: u8,
}

impl Header {
    /// Bytes the decoded frame holds in memory as [`Codes`] (the decoder's own samples, alpha
    /// dropped).
    pub fn decoded_bytes(&self) -> u64 {
        self.width as u64 * self.height as u64 * self.channels as u64 * (self.bits as u64 / 8)
    }
}

/// Reads the header of the image file at `path` (format from its first bytes) and checks it
/// against `limits`, without decoding pixels: only the first bytes of the file and the
/// format's header are read. Errors name the file; a file that passes may still fail to
/// decode (truncated or corrupt data).
pub fn probe(path: &Path, limits: &Limits) -> Result<Header> {
    use std::io::{BufReader, Read, Seek};
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut head = Vec::with_capacity(8);
    (&mut f)
        .take(8)
        .read_to_end(&mut head)
        .map_err(|e| Error::io(path, e))?;
    let fmt = sniff(path, &head)?;
    f.rewind().map_err(|e| Error::io(path, e))?;
    let r = BufReader::new(f);
    let err = |e| decode_error(path, fmt, e);
    match fmt {
        Format::Jpeg => header_of(
            path,
            &image::codecs::jpeg::JpegDecoder::new(r).map_err(err)?,
            limits,
            fmt,
        ),
        Format::Png => header_of(
            path,
            &image::codecs::png::PngDecoder::new(r).map_err(err)?,
            limits,
            fmt,
        ),
        Format::Tiff => header_of(
            path,
            &image::codecs::tiff::TiffDecoder::new(r).map_err(err)?,
            limits,
            fmt,
        ),
    }
}

/// Decodes a JPEG, PNG or TIFF held in `bytes` into [`Codes`]: the decoder's 8- or 16-bit
/// samples, interleaved, alpha dropped, turned upright by the file's EXIF orientation (the
/// quarter turns hold one more frame buffer while turning). The size limits are checked
/// from the header, before the pixel buffer is allocated. `path` is only used in messages.
pub fn decode_compact(path: &Path, bytes: &[u8], limits: &Limits) -> Result<Codes> {
    let codes = decode_stored(path, bytes, limits)?;
    Ok(crate::io::orient::orient_codes(
        codes,
        orientation_of(bytes),
    ))
}

/// The EXIF orientation of a file's bytes: 1 without EXIF, with unreadable EXIF, or with an
/// invalid value (as [`crate::io::parse_exif`] reads it, so the frame's report agrees).
pub fn orientation_of(bytes: &[u8]) -> u16 {
    parse_exif(bytes)
        .ok()
        .flatten()
        .and_then(|r| r.info.orientation)
        .unwrap_or(1)
}

/// [`decode_compact`] without the orientation: the pixels as stored.
fn decode_stored(path: &Path, bytes: &[u8], limits: &Limits) -> Result<Codes> {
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

/// The header's size and pixel layout, checked against `limits`.
fn header_of(path: &Path, dec: &impl ImageDecoder, limits: &Limits, fmt: Format) -> Result<Header> {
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
                "image is {w}x{h} = {} pixels, above the limit of {} pixels (a safeguard \
                 against decompression bombs)",
                w.saturating_mul(h),
                limits.max_pixels
            ),
        ));
    }
    let (channels, bits) = match dec.color_type() {
        ColorType::L8 | ColorType::La8 => (1, 8),
        ColorType::Rgb8 | ColorType::Rgba8 => (3, 8),
        ColorType::L16 | ColorType::La16 => (1, 16),
        ColorType::Rgb16 | ColorType::Rgba16 => (3, 16),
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
    Ok(Header {
        width: w,
        height: h,
        channels,
        bits,
    })
}

fn decode_with(
    path: &Path,
    mut dec: impl ImageDecoder,
    limits: &Limits,
    fmt: Format,
) -> Result<Codes> {
    let hd = header_of(path, &dec, limits, fmt)?;
    let (w, h, n_out) = (hd.width, hd.height, hd.channels);
    let n_in = dec.color_type().channel_count() as usize;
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
    let data = if hd.bits == 8 {
        // the decoder's buffer is kept as it is (alpha squeezed out in place)
        if n_in != n_out {
            drop_alpha(&mut buf, n_in, n_out);
        }
        CodeData::U8(buf)
    } else {
        let bpp = n_in * 2;
        let mut v = Vec::with_capacity(w * h * n_out);
        for px in buf.chunks_exact(bpp) {
            for c in 0..n_out {
                v.push(u16::from_ne_bytes([px[2 * c], px[2 * c + 1]]));
            }
        }
        drop(buf);
        CodeData::U16(v)
    };
    Ok(Codes::new(w, h, n_out, data))
}

/// Keeps the first `n_out` of every `n_in` samples, in place, and shrinks the buffer.
fn drop_alpha(buf: &mut Vec<u8>, n_in: usize, n_out: usize) {
    let px = buf.len() / n_in;
    for i in 0..px {
        for c in 0..n_out {
            buf[i * n_out + c] = buf[i * n_in + c];
        }
    }
    buf.truncate(px * n_out);
    buf.shrink_to_fit();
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
    check_time(path, time)?;
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let codes = decode_compact(path, &bytes, limits)?;
    let meta = frame_meta(path, &bytes, time)?;
    Ok(meta.into_frame(codes))
}

/// A given time must be a positive number.
fn check_time(path: &Path, time: Option<Seconds>) -> Result<()> {
    if let Some(t) = time {
        if !(t.0.is_finite() && t.0 > 0.0) {
            return Err(Error::InvalidParameter(format!(
                "exposure time {} s given for {} is not a positive number",
                t.0,
                path.display()
            )));
        }
    }
    Ok(())
}

/// A frame's file bytes and exposure metadata, before its pixels are decoded.
pub(crate) struct FrameMeta {
    pub(crate) path: PathBuf,
    pub(crate) time: Seconds,
    pub(crate) time_source: TimeSource,
    pub(crate) exif: Option<crate::bracket::ExifInfo>,
}

impl FrameMeta {
    /// The frame of these metadata and decoded `codes` (index 0, exposure = time).
    pub(crate) fn into_frame(self, codes: Codes) -> Frame {
        Frame {
            path: self.path,
            index: 0,
            bit_depth: codes.bits(),
            codes,
            time: self.time,
            time_source: self.time_source,
            exposure: self.time.0,
            exif: self.exif,
        }
    }
}

/// The time (given, else from the EXIF in `bytes`) and EXIF of the file `path`; errors as
/// [`load_frame_with`]'s after decoding.
fn frame_meta(path: &Path, bytes: &[u8], time: Option<Seconds>) -> Result<FrameMeta> {
    let exif = parse_exif(bytes);
    let (time, time_source, exif) = match (time, exif) {
        (Some(t), exif) => (t, TimeSource::Given, exif.ok().flatten().map(|r| r.info)),
        (None, Ok(Some(ExifRecord { info, time }))) => match time {
            ExifTime::Valid(t, src) => (t, src, Some(info)),
            ExifTime::Invalid(why) => {
                return Err(Error::input(
                    path,
                    format!("{why}: {}", crate::error::BAD_TIME),
                ))
            }
            ExifTime::Missing => return Err(no_time(path, "")),
        },
        (None, Ok(None)) => return Err(no_time(path, "")),
        (None, Err(why)) => return Err(no_time(path, &format!(" ({why})"))),
    };
    Ok(FrameMeta {
        path: path.to_path_buf(),
        time,
        time_source,
        exif,
    })
}

/// A file's bytes and metadata read, its pixels not yet decoded ([`decode_compact`] of the
/// bytes next): the first half of [`load_frame_with`], which fails on the same files but
/// for a file that is both undecodable and without a usable time (this one then names the
/// time).
pub(crate) fn read_frame_meta(path: &Path, time: Option<Seconds>) -> Result<(Vec<u8>, FrameMeta)> {
    check_time(path, time)?;
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let meta = frame_meta(path, &bytes, time)?;
    Ok((bytes, meta))
}

fn no_time(path: &Path, extra: &str) -> Error {
    Error::input(
        path,
        format!("{} of {}{extra}", crate::error::NO_TIME, file_name(path)),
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
                "{} exposure time(s) given for {} image(s); expected one time per image",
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

/// [`load_bracket_with`] within a memory budget: every file's header is read first
/// ([`probe`], in parallel) and, when `max_memory` is given, the bracket is refused before
/// any pixel is decoded if the pipeline's estimated peak for it
/// ([`crate::pipeline::check_budget`], with `deblur` for the joint deblurring) exceeds it.
/// Header errors are reported in the order of `paths`, as in [`load_bracket_with`].
pub fn load_bracket_within(
    paths: &[PathBuf],
    times: Option<&[Seconds]>,
    limits: &Limits,
    max_memory: Option<u64>,
    deblur: bool,
) -> Result<Bracket> {
    if let (Some(budget), false) = (max_memory, paths.is_empty()) {
        let heads: Vec<Result<Header>> = paths.par_iter().map(|p| probe(p, limits)).collect();
        let heads = heads.into_iter().collect::<Result<Vec<Header>>>()?;
        crate::pipeline::check_budget(&bracket_shape(&heads), deblur, budget)?;
    }
    load_bracket_with(paths, times, limits)
}

/// The shape of a bracket of frames with these (non-empty) headers, for the memory
/// estimate: the largest frame stands for all (frames of different sizes are refused later).
pub(crate) fn bracket_shape(heads: &[Header]) -> crate::pipeline::Shape {
    let big = heads
        .iter()
        .max_by_key(|h| h.decoded_bytes())
        .copied()
        .unwrap_or(heads[0]);
    crate::pipeline::Shape {
        width: big.width,
        height: big.height,
        channels: big.channels,
        bits: big.bits,
        frames: heads.len(),
    }
}

/// Sets each frame's `exposure` from its time, aperture and ISO relative to `frames[0]`.
fn apply_relative_exposure(frames: &mut [Frame]) {
    let e = relative_exposures(
        &frames
            .iter()
            .map(|f| (f.time, f.time_source, f.exif.as_ref()))
            .collect::<Vec<_>>(),
    );
    for (f, e) in frames.iter_mut().zip(e) {
        f.exposure = e;
    }
}

/// The relative exposures of frames of these times, time sources and EXIF (see
/// [`load_bracket`]).
pub(crate) fn relative_exposures(
    frames: &[(Seconds, TimeSource, Option<&crate::bracket::ExifInfo>)],
) -> Vec<f64> {
    relative(frames, true)
}

/// The relative light the frames collected: [`relative_exposures`] without the ISO gain
/// (`time * (f0 / f_number)^2`), what their shot noise scales with.
pub(crate) fn relative_light(
    frames: &[(Seconds, TimeSource, Option<&crate::bracket::ExifInfo>)],
) -> Vec<f64> {
    relative(frames, false)
}

/// [`relative_exposures`], the ISO counted or not.
fn relative(
    frames: &[(Seconds, TimeSource, Option<&crate::bracket::ExifInfo>)],
    with_iso: bool,
) -> Vec<f64> {
    let all_exif = frames.iter().all(|f| f.1 != TimeSource::Given);
    let all = |get: fn(&crate::bracket::ExifInfo) -> Option<f64>| -> Option<Vec<f64>> {
        if !all_exif {
            return None;
        }
        frames.iter().map(|f| f.2.and_then(get)).collect()
    };
    let isos = all(|e| e.iso).filter(|_| with_iso);
    let fnums = all(|e| e.f_number);
    (0..frames.len())
        .map(|i| {
            let mut e = frames[i].0 .0;
            if let Some(iso) = &isos {
                e *= iso[i] / iso[0];
            }
            if let Some(fnum) = &fnums {
                e *= (fnum[0] / fnum[i]).powi(2);
            }
            e
        })
        .collect()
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

    /// A 100-byte PNG whose header declares `w` x `h` RGB pixels (a decompression bomb: the
    /// data is one empty deflate block).
    fn bomb_png(w: u32, h: u32) -> Vec<u8> {
        let mut v = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut chunk = |kind: &[u8], data: &[u8]| {
            v.extend_from_slice(&(data.len() as u32).to_be_bytes());
            let mut body = kind.to_vec();
            body.extend_from_slice(data);
            v.extend_from_slice(&body);
            v.extend_from_slice(&crate::io::crc32(&body).to_be_bytes());
        };
        let mut ihdr = Vec::new();
        ihdr.extend_from_slice(&w.to_be_bytes());
        ihdr.extend_from_slice(&h.to_be_bytes());
        ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
        chunk(b"IHDR", &ihdr);
        chunk(b"IDAT", &[0x78, 0x9C, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]);
        chunk(b"IEND", &[]);
        v
    }

    /// A header declaring 60000 x 60000 pixels (10.8 GB of RGB) is refused from the header,
    /// by both the decoder and the probe, with the limit (a remedy to raise it); a smaller
    /// limit refuses a plausible size too.
    #[test]
    fn decompression_bomb_refused_from_the_header() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("bomb.png");
        std::fs::write(&p, bomb_png(60_000, 60_000)).unwrap();
        let e = decode_compact(&p, &std::fs::read(&p).unwrap(), &Limits::default()).unwrap_err();
        let m = e.to_string();
        assert!(
            m.contains("bomb.png")
                && m.contains("60000x60000 = 3600000000 pixels, above the limit of 200000000")
                && m.contains("decompression bombs")
                && e.remedy() == Some(crate::error::Remedy::RaisePixelLimit),
            "{m}"
        );
        let m = probe(&p, &Limits::default()).unwrap_err().to_string();
        assert!(m.contains("above the limit of 200000000"), "{m}");
        let small = Limits {
            max_pixels: 1_000_000,
            ..Limits::default()
        };
        std::fs::write(&p, bomb_png(2000, 1000)).unwrap();
        let m = probe(&p, &small).unwrap_err().to_string();
        assert!(m.contains("2000x1000 = 2000000 pixels"), "{m}");
        let h = probe(&p, &Limits::default()).unwrap();
        assert_eq!(
            (h.width, h.height, h.channels, h.bits, h.decoded_bytes()),
            (2000, 1000, 3, 8, 6_000_000)
        );
    }

    /// A bracket over the memory budget is refused before decoding, naming the estimate, the
    /// budget (a remedy to raise it); within it, it loads, and the frames keep the decoder's 8-bit
    /// samples (3 bytes per pixel).
    #[test]
    fn bracket_over_the_memory_budget_is_refused_before_decoding() {
        let d = tempfile::tempdir().unwrap();
        let paths: Vec<PathBuf> = (0..3)
            .map(|i| {
                let p = d.path().join(format!("f{i}.png"));
                image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([x as u8, y as u8, i * 60]))
                    .save(&p)
                    .unwrap();
                p
            })
            .collect();
        let t = [Seconds(0.25), Seconds(1.0), Seconds(4.0)];
        let lim = Limits::default();
        let e = load_bracket_within(&paths, Some(&t), &lim, Some(1 << 20), false).unwrap_err();
        let m = e.to_string();
        assert!(
            m.contains("3 frames of 64x48") && m.contains("above the memory budget of 1 MiB"),
            "{m}"
        );
        assert_eq!(
            e.remedy(),
            Some(crate::error::Remedy::RaiseMemoryBudget {
                or_no_deblur: false
            })
        );
        let b = load_bracket_within(&paths, Some(&t), &lim, Some(4 << 30), false).unwrap();
        assert_eq!(b.len(), 3);
        assert!(b.frames().iter().all(|f| f.codes.bytes() == 64 * 48 * 3));
        assert_eq!(b.frames()[2].codes.get(2, 5, 5), 120.0);
        // a header error comes first, in the order of the paths
        let mut bad = paths.clone();
        bad[1] = d.path().join("missing.png");
        let m = load_bracket_within(&bad, Some(&t), &lim, Some(4 << 30), false)
            .unwrap_err()
            .to_string();
        assert!(m.contains("missing.png"), "{m}");
    }
}
