//! Writing HDR results (OpenEXR, Radiance RGBE, PFM) and 8-bit previews (PNG, JPEG),
//! atomically: every writer goes through [`atomic_write`], so a failed or interrupted write
//! never leaves a partial file at the destination.
use crate::error::{Error, Result};
use crate::image::Image;
use crate::progress::Cancel;
use rayon::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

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

/// The extensions [`HdrFormat::from_path`] accepts, for messages.
pub const HDR_EXTENSIONS: &str = ".exr, .hdr, .pfm";

impl HdrFormat {
    /// The format named by `path`'s extension (case-insensitive); [`Error::InvalidParameter`]
    /// naming the path and the allowed list otherwise.
    pub fn from_path(path: &Path) -> Result<Self> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase());
        match ext.as_deref() {
            Some("exr") => Ok(HdrFormat::Exr),
            Some("hdr") => Ok(HdrFormat::Radiance),
            Some("pfm") => Ok(HdrFormat::Pfm),
            _ => Err(Error::InvalidParameter(format!(
                "{}: unknown HDR output format; expected one of {HDR_EXTENSIONS}",
                path.display()
            ))),
        }
    }
}

/// Options for [`write_radiance`].
#[derive(Clone, Debug, Default)]
pub struct WriteOptions {
    /// Write 32-bit float EXR instead of half (default false: half, 11-bit mantissa, range
    /// about 6e-8 to 65504). Ignored by .hdr (always RGBE) and .pfm (always 32-bit).
    pub float32: bool,
    /// Text attributes for formats that carry them (EXR header), e.g. `("software",
    /// "sharphdr 0.1")`, `("exposures", "1/8 1 8")`. Keys `software`, `comments`, `owner` and
    /// `capDate` fill the standard EXR attributes of those names; the first other key becomes
    /// a custom text attribute, and any further ones are written, as `key=value` texts in the
    /// given order, into one text-vector attribute [`METADATA_ATTRIBUTE`] (so that the header's
    /// bytes do not depend on hash-map order). Ignored by .hdr and .pfm.
    pub attributes: Vec<(String, String)>,
    /// EXR compression (lossless); default [`ExrCompression::None`].
    pub compression: ExrCompression,
}

/// Lossless OpenEXR compressions offered by [`write_radiance`].
///
/// Measured writing a 2000x1500 RGB half image (the `big` case's ground truth) on the shared
/// 2-core machine: none 55 ms / 18.0 MB, RLE 124 ms / 16.9 MB, ZIP (16 lines) 1160-1760 ms /
/// 13.5 MB, PIZ 710-1580 ms / 15.0 MB (the `exr` crate deflates at level 4); the big case's
/// merged result, same run: none 45 ms / 18.0 MB, RLE 97 ms / 15.2 MB, ZIP 456 ms / 11.5 MB.
/// RLE costs twice the write for a sixth of the size on a merged hand-held bracket (its noise
/// leaves few runs), so the default is no compression; RLE, ZIP and PIZ stay on offer
/// (`merge --exr-compression`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ExrCompression {
    /// No compression (the default: fastest, largest).
    #[default]
    None,
    /// Run-length encoding.
    Rle,
    /// Deflate over blocks of 16 scan lines (small files, slow to write).
    Zip,
    /// Wavelet + Huffman (small files for noisy images, slow to write).
    Piz,
}

impl ExrCompression {
    fn to_exr(self) -> exr::compression::Compression {
        use exr::compression::Compression as C;
        match self {
            ExrCompression::None => C::Uncompressed,
            ExrCompression::Rle => C::RLE,
            ExrCompression::Zip => C::ZIP16,
            ExrCompression::Piz => C::PIZ,
        }
    }
}

static TMP_COUNTER: AtomicUsize = AtomicUsize::new(0);

/// Writes `path` atomically: `f` writes a temporary file in the same folder
/// (`.<name>.tmp-<pid>-<counter>`), which is renamed over `path` only when `f` succeeds; on
/// failure the temporary file is removed and the error returned, so nothing is ever left
/// half-written. A missing or read-only folder gives [`Error::Io`] naming `path`. (No fsync:
/// this protects against failures of the process, not against power loss.)
pub fn atomic_write(path: &Path, f: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    atomic_write_cancellable(path, &Cancel::default(), f)
}

/// [`atomic_write`] that gives up when `cancel` is cancelled: checked before the temporary
/// file is created and again after `f` wrote it, just before the rename; when cancelled the
/// temporary file is removed and [`Error::Cancelled`] returned, so the destination is either
/// untouched or the whole new file.
pub fn atomic_write_cancellable(
    path: &Path,
    cancel: &Cancel,
    f: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    cancel.check()?;
    let name = path
        .file_name()
        .ok_or_else(|| Error::InvalidParameter(format!("{}: not a file path", path.display())))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        return Err(Error::io(
            path,
            std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("cannot write: folder {} does not exist", dir.display()),
            ),
        ));
    }
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let cleanup = |e: Error| -> Error {
        let _ = std::fs::remove_file(&tmp);
        match e {
            // name the destination, not the temporary file
            Error::Io { path: p, source } if p == tmp => Error::io(path, source),
            e => e,
        }
    };
    f(&tmp).map_err(cleanup)?;
    cancel.check().map_err(cleanup)?;
    std::fs::rename(&tmp, path).map_err(|e| cleanup(Error::io(path, e)))
}

/// Creates `tmp` and runs `body` on a buffered writer, flushing at the end.
fn with_file(tmp: &Path, body: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result<()> {
    let file = std::fs::File::create(tmp).map_err(|e| Error::io(tmp, e))?;
    let mut w = std::io::BufWriter::with_capacity(1 << 20, file);
    body(&mut w).map_err(|e| Error::io(tmp, e))?;
    w.flush().map_err(|e| Error::io(tmp, e))
}

/// R, G, B planes of `img` (a grey image gives its one plane three times).
fn rgb_planes(img: &Image) -> [&[f32]; 3] {
    let c = &img.channels;
    if c.len() >= 3 {
        [c[0].data(), c[1].data(), c[2].data()]
    } else {
        [c[0].data(), c[0].data(), c[0].data()]
    }
}

/// Writes a radiance image; the format comes from the extension (.exr, .hdr, .pfm, any
/// case). Grey images are written as RGB with the channel repeated (EXR, HDR) or as a grey
/// `Pf` map (PFM). Values are written as they are, except in .hdr, which cannot hold
/// negative or non-finite values (negatives and NaN become 0, +inf the largest RGBE value).
pub fn write_radiance(path: &Path, img: &Image, opts: &WriteOptions) -> Result<()> {
    write_radiance_cancellable(path, img, opts, &Cancel::default())
}

/// [`write_radiance`] through [`atomic_write_cancellable`]: when `cancel` is cancelled before
/// the rename, nothing is written and [`Error::Cancelled`] is returned.
pub fn write_radiance_cancellable(
    path: &Path,
    img: &Image,
    opts: &WriteOptions,
    cancel: &Cancel,
) -> Result<()> {
    let fmt = HdrFormat::from_path(path)?;
    if img.width() == 0 || img.height() == 0 {
        return Err(Error::InvalidParameter(format!(
            "{}: cannot write an empty {}x{} image",
            path.display(),
            img.width(),
            img.height()
        )));
    }
    atomic_write_cancellable(path, cancel, |tmp| match fmt {
        HdrFormat::Exr => write_exr(tmp, img, opts),
        HdrFormat::Radiance => with_file(tmp, |w| write_rgbe(w, img)),
        HdrFormat::Pfm => with_file(tmp, |w| write_pfm(w, img)),
    })
}

fn exr_text(s: &str) -> exr::meta::attribute::Text {
    exr::meta::attribute::Text::from_slice_unchecked(s.as_bytes())
}

fn write_exr(tmp: &Path, img: &Image, opts: &WriteOptions) -> Result<()> {
    write_exr_with(tmp, img, opts, opts.compression.to_exr())
}

/// Name of the EXR text-vector attribute holding the custom attributes after the first (see
/// [`WriteOptions::attributes`]).
pub const METADATA_ATTRIBUTE: &str = "sharphdrMetadata";

/// EXR writer with a chosen compression (public for benchmarks).
#[doc(hidden)]
pub fn write_exr_with(
    tmp: &Path,
    img: &Image,
    opts: &WriteOptions,
    compression: exr::compression::Compression,
) -> Result<()> {
    write_exr_impl(tmp, img, opts, compression, false)
}

/// [`write_exr_with`] entirely through the exr crate's image writer, also when uncompressed
/// (public for the test that the direct uncompressed path writes the same bytes).
#[doc(hidden)]
pub fn write_exr_crate(
    tmp: &Path,
    img: &Image,
    opts: &WriteOptions,
    compression: exr::compression::Compression,
) -> Result<()> {
    write_exr_impl(tmp, img, opts, compression, true)
}

fn write_exr_impl(
    tmp: &Path,
    img: &Image,
    opts: &WriteOptions,
    compression: exr::compression::Compression,
    crate_path: bool,
) -> Result<()> {
    use exr::image::{AnyChannel, AnyChannels, Encoding, FlatSamples, Layer};
    use exr::meta::attribute::AttributeValue;
    use exr::meta::header::LayerAttributes;
    use half::slice::HalfFloatSliceExt;

    let (w, h) = (img.width(), img.height());
    let planes = rgb_planes(img);
    // the direct uncompressed path below takes only the header from this image: its
    // channels carry no samples then
    let direct = compression == exr::compression::Compression::Uncompressed && !crate_path;
    let samples = |p: &[f32]| -> FlatSamples {
        if direct {
            if opts.float32 {
                FlatSamples::F32(Vec::new())
            } else {
                FlatSamples::F16(Vec::new())
            }
        } else if opts.float32 {
            FlatSamples::F32(p.to_vec())
        } else {
            let mut v = vec![half::f16::ZERO; p.len()];
            v.convert_from_f32_slice(p);
            FlatSamples::F16(v)
        }
    };
    let list: Vec<(&str, &[f32])> = vec![("R", planes[0]), ("G", planes[1]), ("B", planes[2])];
    let converted: Vec<AnyChannel<FlatSamples>> = list
        .par_iter()
        .map(|(n, p)| AnyChannel::new(*n, samples(p)))
        .collect();
    let channels = AnyChannels::sort(converted.into_iter().collect());

    let mut attrs = LayerAttributes::default();
    // the exr crate keeps custom attributes in hash maps (random iteration order): to write
    // the same bytes every run, the first custom attribute goes into the layer's map and the
    // others, as "key=value" texts in the order given, into one text-vector attribute
    // `sharphdrMetadata` in the image's map (written after the layer's)
    let mut packed: Vec<exr::meta::attribute::Text> = Vec::new();
    for (k, v) in &opts.attributes {
        match k.as_str() {
            "software" => attrs.software_name = Some(exr_text(v)),
            "comments" => attrs.comments = Some(exr_text(v)),
            "owner" => attrs.owner = Some(exr_text(v)),
            "capDate" => attrs.capture_date = Some(exr_text(v)),
            _ if attrs.other.is_empty() => {
                attrs
                    .other
                    .insert(exr_text(k), AttributeValue::Text(exr_text(v)));
            }
            _ => packed.push(exr_text(&format!("{k}={v}"))),
        }
    }
    let encoding = Encoding {
        compression,
        blocks: exr::image::Blocks::ScanLines,
        line_order: exr::meta::attribute::LineOrder::Increasing,
    };
    let layer = Layer::new((w, h), attrs, encoding, channels);
    let mut image = exr::image::Image::from_layer(layer);
    if !packed.is_empty() {
        image.attributes.other.insert(
            exr_text(METADATA_ATTRIBUTE),
            AttributeValue::TextVector(packed),
        );
    }
    let exr_err = |e: exr::error::Error| match e {
        exr::error::Error::Io(io) => Error::io(tmp, io),
        e => Error::io(
            tmp,
            std::io::Error::other(format!("cannot write OpenEXR: {e}")),
        ),
    };
    use exr::image::write::WritableImage;
    if direct {
        // the header from the crate (the same bytes as its own writer), the scan lines made
        // here: one line per chunk, the channels in the header's (alphabetical) order, each
        // row's samples little-endian; the crate's generic block path spent ~20 of its ~30 ms
        // on the big case packing these bytes sample by sample
        let headers = image.write().infer_meta_data();
        let order: Vec<usize> = headers[0]
            .channels
            .list
            .iter()
            .map(|c| match c.name.to_string().as_str() {
                "R" => 0,
                "G" => 1,
                _ => 2,
            })
            .collect();
        let bytes_per = if opts.float32 { 4 } else { 2 };
        let file = std::fs::File::create(tmp).map_err(|e| Error::io(tmp, e))?;
        let writer = std::io::BufWriter::with_capacity(1 << 20, file);
        return exr::block::write(writer, headers, true, |_, cw| {
            use exr::block::chunk::{Chunk, CompressedBlock, CompressedScanLineBlock};
            use exr::block::writer::ChunksWriter;
            let mut h16 = vec![half::f16::ZERO; w];
            for y in 0..h {
                let mut px = Vec::with_capacity(3 * w * bytes_per);
                for &c in &order {
                    let row = &planes[c][y * w..(y + 1) * w];
                    if opts.float32 {
                        px.extend(row.iter().flat_map(|v| v.to_le_bytes()));
                    } else {
                        h16.convert_from_f32_slice(row);
                        px.extend(h16.iter().flat_map(|v| v.to_le_bytes()));
                    }
                }
                let block = CompressedScanLineBlock {
                    y_coordinate: y as i32,
                    compressed_pixels_le: px,
                };
                cw.write_chunk(
                    y,
                    Chunk {
                        layer_index: 0,
                        compressed_block: CompressedBlock::ScanLine(block),
                    },
                )?;
            }
            Ok(())
        })
        .map_err(exr_err);
    }
    image.write().to_file(tmp).map_err(exr_err)
}

/// Largest value an RGBE pixel holds here (mantissa 255, exponent 127).
const RGBE_MAX: f32 = 1.69e38;

/// One pixel as RGBE (Ward's convention: mantissas `floor(x * 256 / 2^e)`, `e` the exponent
/// of the largest component, `v = m * 2^e` with `m` in `[0.5, 1)`).
#[inline]
pub(crate) fn to_rgbe(r: f32, g: f32, b: f32) -> [u8; 4] {
    let clean = |x: f32| if x > 0.0 { x.min(RGBE_MAX) } else { 0.0 }; // NaN -> 0
    let (r, g, b) = (clean(r), clean(g), clean(b));
    let v = r.max(g).max(b);
    if v < 1e-32 {
        return [0, 0, 0, 0];
    }
    // exponent e with v / 2^e in [0.5, 1): from the float's bits (v is normal here)
    let mut e = ((v.to_bits() >> 23) & 0xFF) as i32 - 126;
    let mut scale = 256.0 * (-(e as f32)).exp2();
    if v * scale >= 256.0 {
        e += 1;
        scale *= 0.5;
    }
    let q = |x: f32| ((x * scale) as u32).min(255) as u8;
    [q(r), q(g), q(b), (e + 128) as u8]
}

/// Radiance RLE of one channel of one scan line (Greg Ward's `rgbe.c` scheme: runs of 4 or
/// more equal bytes as `128 + n, byte`, other bytes as `n, bytes...`).
fn rle_channel(data: &[u8], out: &mut Vec<u8>) {
    const MIN_RUN: usize = 4;
    let n = data.len();
    let mut cur = 0;
    while cur < n {
        let mut beg = cur;
        let mut run = 0;
        let mut old_run = 0;
        while run < MIN_RUN && beg < n {
            beg += run;
            old_run = run;
            run = 1;
            while beg + run < n && run < 127 && data[beg] == data[beg + run] {
                run += 1;
            }
        }
        if old_run > 1 && old_run == beg - cur {
            out.push(128 + old_run as u8);
            out.push(data[cur]);
            cur = beg;
        }
        while cur < beg {
            let k = (beg - cur).min(128);
            out.push(k as u8);
            out.extend_from_slice(&data[cur..cur + k]);
            cur += k;
        }
        if run >= MIN_RUN {
            out.push(128 + run as u8);
            out.push(data[beg]);
            cur += run;
        }
    }
}

fn write_rgbe(w: &mut dyn Write, img: &Image) -> std::io::Result<()> {
    let (width, height) = (img.width(), img.height());
    let [r, g, b] = rgb_planes(img);
    write!(
        w,
        "#?RADIANCE\n# written by sharphdr\nFORMAT=32-bit_rle_rgbe\n\n-Y {height} +X {width}\n"
    )?;
    let rle = (8..32768).contains(&width);
    // rows encoded in parallel, written in order
    let rows: Vec<Vec<u8>> = (0..height)
        .into_par_iter()
        .map(|y| {
            let s = y * width..(y + 1) * width;
            let px: Vec<[u8; 4]> = r[s.clone()]
                .iter()
                .zip(&g[s.clone()])
                .zip(&b[s])
                .map(|((&r, &g), &b)| to_rgbe(r, g, b))
                .collect();
            if !rle {
                return px.concat();
            }
            let mut out = Vec::with_capacity(width * 4 + 8);
            out.extend_from_slice(&[2, 2, (width >> 8) as u8, (width & 0xFF) as u8]);
            let mut ch = vec![0u8; width];
            for c in 0..4 {
                for (d, p) in ch.iter_mut().zip(&px) {
                    *d = p[c];
                }
                rle_channel(&ch, &mut out);
            }
            out
        })
        .collect();
    for row in rows {
        w.write_all(&row)?;
    }
    Ok(())
}

fn write_pfm(w: &mut dyn Write, img: &Image) -> std::io::Result<()> {
    let (width, height) = (img.width(), img.height());
    let grey = img.n_channels() < 3;
    write!(
        w,
        "{}\n{width} {height}\n-1.0\n",
        if grey { "Pf" } else { "PF" }
    )?;
    let [r, g, b] = rgb_planes(img);
    let mut row = Vec::with_capacity(width * 12);
    for y in (0..height).rev() {
        row.clear();
        let s = y * width..(y + 1) * width;
        if grey {
            for &v in &r[s] {
                row.extend_from_slice(&v.to_le_bytes());
            }
        } else {
            for ((&r, &g), &b) in r[s.clone()].iter().zip(&g[s.clone()]).zip(&b[s]) {
                row.extend_from_slice(&r.to_le_bytes());
                row.extend_from_slice(&g.to_le_bytes());
                row.extend_from_slice(&b.to_le_bytes());
            }
        }
        w.write_all(&row)?;
    }
    Ok(())
}

/// JPEG quality of [`write_ldr`] previews (1-100).
pub const JPEG_QUALITY: u8 = 92;

/// Writes an 8-bit RGB image (interleaved, `width * height * 3` bytes) as PNG or JPEG
/// (quality [`JPEG_QUALITY`]) by extension (`.png`, `.jpg`, `.jpeg`, any case), atomically.
pub fn write_ldr(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    use image::ImageEncoder;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase());
    let png = match ext.as_deref() {
        Some("png") => true,
        Some("jpg") | Some("jpeg") => false,
        _ => {
            return Err(Error::InvalidParameter(format!(
                "{}: unknown preview format; expected one of .png, .jpg, .jpeg",
                path.display()
            )))
        }
    };
    if width == 0 || height == 0 || rgb.len() != width * height * 3 {
        return Err(Error::InvalidParameter(format!(
            "{}: {} bytes do not make a {width}x{height} RGB image (expected {})",
            path.display(),
            rgb.len(),
            width * height * 3
        )));
    }
    let (w32, h32) = match (u32::try_from(width), u32::try_from(height)) {
        (Ok(w), Ok(h)) => (w, h),
        _ => {
            return Err(Error::InvalidParameter(format!(
                "{}: {width}x{height} is too large",
                path.display()
            )))
        }
    };
    atomic_write(path, |tmp| {
        let file = std::fs::File::create(tmp).map_err(|e| Error::io(tmp, e))?;
        let mut out = std::io::BufWriter::new(file);
        let res =
            if png {
                image::codecs::png::PngEncoder::new_with_quality(
                    &mut out,
                    image::codecs::png::CompressionType::Fast,
                    image::codecs::png::FilterType::Adaptive,
                )
                .write_image(rgb, w32, h32, image::ExtendedColorType::Rgb8)
            } else {
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, JPEG_QUALITY)
                    .write_image(rgb, w32, h32, image::ExtendedColorType::Rgb8)
            };
        res.map_err(|e| match e {
            image::ImageError::IoError(io) => Error::io(tmp, io),
            e => Error::io(tmp, std::io::Error::other(e.to_string())),
        })?;
        out.flush().map_err(|e| Error::io(tmp, e))
    })
}

/// A minimal EXIF APP1 segment (little-endian TIFF): ExposureTime `t` seconds, FNumber 8,
/// ISO 100, so that readers find the exposure without `--times`; and, unless 1, the
/// Orientation tag `orientation`.
fn exif_app1(t: f64, orientation: u16) -> Vec<u8> {
    let (num, den): (u32, u32) = if t < 1.0 && ((1.0 / t) - (1.0 / t).round()).abs() < 1e-9 / t {
        (1, (1.0 / t).round() as u32)
    } else {
        (
            (t * 1e6).round().clamp(1.0, u32::MAX as f64) as u32,
            1_000_000,
        )
    };
    let mut tiff: Vec<u8> = Vec::with_capacity(96);
    let u16le = |v: &mut Vec<u8>, x: u16| v.extend_from_slice(&x.to_le_bytes());
    let u32le = |v: &mut Vec<u8>, x: u32| v.extend_from_slice(&x.to_le_bytes());
    tiff.extend_from_slice(b"II*\0");
    u32le(&mut tiff, 8);
    // IFD0 at 8: the Orientation (where not 1), the Exif IFD pointer
    let ifd0: u32 = if orientation == 1 { 1 } else { 2 };
    let exif_ifd = 8 + 2 + 12 * ifd0 + 4;
    u16le(&mut tiff, ifd0 as u16);
    if orientation != 1 {
        u16le(&mut tiff, 0x0112);
        u16le(&mut tiff, 3); // SHORT, in the value field
        u32le(&mut tiff, 1);
        u32le(&mut tiff, orientation as u32);
    }
    u16le(&mut tiff, 0x8769);
    u16le(&mut tiff, 4); // LONG
    u32le(&mut tiff, 1);
    u32le(&mut tiff, exif_ifd);
    u32le(&mut tiff, 0);
    // the Exif IFD: three entries, then the two rationals after it
    let rationals = exif_ifd + 2 + 12 * 3 + 4;
    u16le(&mut tiff, 3);
    for (tag, typ, val) in [
        (0x829A, 5u16, rationals),
        (0x829D, 5, rationals + 8),
        (0x8827, 3, 100),
    ] {
        u16le(&mut tiff, tag);
        u16le(&mut tiff, typ);
        u32le(&mut tiff, 1);
        u32le(&mut tiff, val);
    }
    u32le(&mut tiff, 0);
    u32le(&mut tiff, num);
    u32le(&mut tiff, den);
    u32le(&mut tiff, 8);
    u32le(&mut tiff, 1);
    let mut seg = vec![0xFF, 0xE1];
    seg.extend_from_slice(&((2 + 6 + tiff.len()) as u16).to_be_bytes());
    seg.extend_from_slice(b"Exif\0\0");
    seg.extend_from_slice(&tiff);
    seg
}

/// Writes a simulated frame (interleaved 8-bit RGB) atomically: `.png` (best compression) or
/// `.jpg`/`.jpeg` (quality 95, with an EXIF block holding the exposure time `time` seconds,
/// FNumber 8 and ISO 100).
pub fn write_frame(path: &Path, width: usize, height: usize, rgb: &[u8], time: f64) -> Result<()> {
    write_frame_oriented(path, width, height, rgb, time, 1)
}

/// [`write_frame`] of an upright frame stored as a camera held on its side stores it: the
/// pixels turned by the inverse of EXIF orientation `orientation` (1 to 8, see
/// [`crate::io::orient`]) and tagged with it, so that readers applying the tag see `rgb`
/// upright. The tag needs EXIF: other than 1 only for `.jpg`/`.jpeg`.
pub fn write_frame_oriented(
    path: &Path,
    width: usize,
    height: usize,
    rgb: &[u8],
    time: f64,
    orientation: u16,
) -> Result<()> {
    use image::ImageEncoder;
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    if rgb.len() != width * height * 3 {
        return Err(Error::InvalidParameter(format!(
            "{}: {} bytes do not make a {width}x{height} RGB image",
            path.display(),
            rgb.len()
        )));
    }
    if !crate::io::orient::is_valid(orientation) {
        return Err(Error::InvalidParameter(format!(
            "orientation {orientation}: expected an EXIF orientation from 1 to 8"
        )));
    }
    if orientation != 1 && ext == "png" {
        return Err(Error::InvalidParameter(format!(
            "{}: an orientation other than 1 needs EXIF; expected a .jpg frame",
            path.display()
        )));
    }
    let inv = crate::io::orient::inverse(orientation);
    let stored;
    let rgb = if inv == 1 {
        rgb
    } else {
        stored = crate::io::orient::orient_samples(rgb.to_vec(), width, height, 3, inv);
        &stored[..]
    };
    let (width, height) = if crate::io::orient::swaps_sides(inv) {
        (height, width)
    } else {
        (width, height)
    };
    let mut buf: Vec<u8> = Vec::new();
    let res = match ext.as_str() {
        "png" => image::codecs::png::PngEncoder::new_with_quality(
            &mut buf,
            image::codecs::png::CompressionType::Best,
            image::codecs::png::FilterType::Adaptive,
        )
        .write_image(
            rgb,
            width as u32,
            height as u32,
            image::ExtendedColorType::Rgb8,
        ),
        "jpg" | "jpeg" => image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 95)
            .write_image(
                rgb,
                width as u32,
                height as u32,
                image::ExtendedColorType::Rgb8,
            ),
        _ => {
            return Err(Error::InvalidParameter(format!(
                "{}: unknown frame format; expected .png or .jpg",
                path.display()
            )))
        }
    };
    res.map_err(|e| Error::io(path, std::io::Error::other(e.to_string())))?;
    if ext != "png" && buf.len() > 2 {
        let app1 = exif_app1(time, orientation);
        buf.splice(2..2, app1);
    }
    crate::io::atomic_write(path, |tmp| {
        std::fs::write(tmp, &buf).map_err(|e| Error::io(tmp, e))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exr_header_bytes_do_not_depend_on_hash_order() {
        // custom attributes live in hash maps with per-instance random order in the exr
        // crate: several of them, written 8 times, must give one file
        let img = Image::from_planes(vec![crate::image::Plane::filled(8, 4, 0.5f32); 3]);
        let opts = WriteOptions {
            attributes: [
                "exposureTimes",
                "cameraMake",
                "cameraModel",
                "lensModel",
                "other",
            ]
            .iter()
            .map(|k| (k.to_string(), format!("value of {k}")))
            .collect(),
            ..WriteOptions::default()
        };
        let d = tempfile::tempdir().unwrap();
        let mut files = Vec::new();
        for i in 0..8 {
            let p = d.path().join(format!("a{i}.exr"));
            write_radiance(&p, &img, &opts).unwrap();
            files.push(std::fs::read(&p).unwrap());
        }
        assert!(files.windows(2).all(|w| w[0] == w[1]));
        // and the packed attributes read back
        let meta = exr::meta::MetaData::read_from_file(d.path().join("a0.exr"), false).unwrap();
        let other = &meta.headers[0].own_attributes.other;
        assert!(other.contains_key(&exr::meta::attribute::Text::from("exposureTimes")));
        match other.get(&exr::meta::attribute::Text::from(METADATA_ATTRIBUTE)) {
            Some(exr::meta::attribute::AttributeValue::TextVector(v)) => {
                let v: Vec<String> = v.iter().map(|t| t.to_string()).collect();
                assert_eq!(v[0], "cameraMake=value of cameraMake");
                assert_eq!(v.len(), 4);
            }
            other => panic!("packed attribute missing: {other:?}"),
        }
    }

    #[test]
    fn rgbe_matches_wards_definition() {
        // 1.0 = 0.5 * 2^1: mantissa 128, exponent 129
        assert_eq!(to_rgbe(1.0, 0.5, 0.0), [128, 64, 0, 129]);
        assert_eq!(to_rgbe(0.0, 0.0, 0.0), [0, 0, 0, 0]);
        assert_eq!(to_rgbe(-1.0, f32::NAN, 0.0), [0, 0, 0, 0]);
        // just below a power of two stays in the lower exponent
        let p = to_rgbe(0.999_999, 0.0, 0.0);
        assert_eq!((p[0], p[3]), (255, 128));
        let p = to_rgbe(f32::INFINITY, 0.0, 0.0);
        assert_eq!(p[3], 255);
    }

    fn unrle(mut d: &[u8], n: usize) -> Vec<u8> {
        let mut out = Vec::new();
        while out.len() < n {
            let c = d[0] as usize;
            if c > 128 {
                out.extend_from_slice(&vec![d[1]; c - 128]);
                d = &d[2..];
            } else {
                out.extend_from_slice(&d[1..1 + c]);
                d = &d[1 + c..];
            }
        }
        assert!(d.is_empty());
        out
    }

    #[test]
    fn rle_round_trips() {
        let mut data: Vec<u8> = (0..300u32).map(|i| (i * 7 % 13) as u8).collect();
        data.extend_from_slice(&[5; 400]);
        data.extend([1, 1, 2, 2, 2, 3, 3, 3, 3, 9]);
        for n in [1, 2, 3, 4, 5, 127, 128, 129, data.len()] {
            let mut out = Vec::new();
            rle_channel(&data[..n], &mut out);
            assert_eq!(unrle(&out, n), &data[..n], "n = {n}");
        }
    }

    #[test]
    fn cancelled_write_leaves_nothing() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.pfm");
        let img = Image::new(4, 3, 3);
        let cancel = Cancel::new();
        // cancelled while the temporary file is being written: no destination, no temp file
        let r = write_radiance_cancellable(&p, &img, &WriteOptions::default(), &cancel);
        assert!(r.is_ok() && p.exists());
        std::fs::remove_file(&p).unwrap();
        let r = atomic_write_cancellable(&p, &cancel, |tmp| {
            std::fs::write(tmp, b"partial").unwrap();
            cancel.cancel();
            Ok(())
        });
        assert!(matches!(r, Err(Error::Cancelled)), "{r:?}");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0);
        // already cancelled: nothing is attempted
        let r = write_radiance_cancellable(&p, &img, &WriteOptions::default(), &cancel);
        assert!(matches!(r, Err(Error::Cancelled)));
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0);
    }

    #[test]
    fn format_from_extension() {
        assert_eq!(
            HdrFormat::from_path(Path::new("a.EXR")).unwrap(),
            HdrFormat::Exr
        );
        let e = HdrFormat::from_path(Path::new("out/a.tif")).unwrap_err();
        assert!(e.is_usage());
        let m = e.to_string();
        assert!(
            m.contains("out/a.tif") && m.contains(".exr, .hdr, .pfm"),
            "{m}"
        );
    }
}
