//! EXIF for the display images: a small little-endian TIFF/EXIF block (camera, lens, capture
//! time, description, software, optionally exposure) written into a JPEG `APP1` segment or a
//! PNG `eXIf` chunk after encoding.
use sharphdr::io::crc32;
use std::path::Path;

/// What goes into the EXIF block; every field optional.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExifBlock {
    /// Make (IFD0 0x010F).
    pub make: Option<String>,
    /// Model (IFD0 0x0110).
    pub model: Option<String>,
    /// LensModel (Exif 0xA434).
    pub lens: Option<String>,
    /// "YYYY:MM:DD HH:MM:SS": DateTime (IFD0 0x0132) and DateTimeOriginal (Exif 0x9003).
    pub datetime: Option<String>,
    /// ImageDescription (IFD0 0x010E) and UserComment (Exif 0x9286, ASCII).
    pub description: Option<String>,
    /// Software (IFD0 0x0131).
    pub software: Option<String>,
    /// ExposureTime, seconds (Exif 0x829A).
    pub exposure_time: Option<f64>,
    /// FNumber (Exif 0x829D).
    pub f_number: Option<f64>,
    /// ISOSpeedRatings (Exif 0x8827).
    pub iso: Option<u16>,
}

const ASCII: u16 = 2;
const SHORT: u16 = 3;
const LONG: u16 = 4;
const RATIONAL: u16 = 5;
const UNDEFINED: u16 = 7;

struct Entry {
    tag: u16,
    kind: u16,
    count: u32,
    data: Vec<u8>,
    /// `data` is the entry's 4-byte value field taken verbatim from an existing TIFF (its
    /// offsets, if any, point into that file's data, which is kept in place).
    verbatim: bool,
}

fn ascii(tag: u16, s: &str) -> Entry {
    let mut data: Vec<u8> = s.bytes().filter(|&b| b != 0).collect();
    data.push(0);
    Entry {
        tag,
        kind: ASCII,
        count: data.len() as u32,
        data,
        verbatim: false,
    }
}

/// A rational close to `v` (> 0): `1/n` for short times, else a fixed denominator.
fn rational(v: f64) -> (u32, u32) {
    if v > 0.0 && v < 1.0 {
        let n = 1.0 / v;
        if (n - n.round()).abs() < 1e-6 * n {
            return (1, n.round() as u32);
        }
        return ((v * 1e6).round() as u32, 1_000_000);
    }
    ((v * 1e3).round().min(u32::MAX as f64) as u32, 1000)
}

fn rational_entry(tag: u16, v: f64) -> Entry {
    let (n, d) = rational(v);
    let mut data = n.to_le_bytes().to_vec();
    data.extend_from_slice(&d.to_le_bytes());
    Entry {
        tag,
        kind: RATIONAL,
        count: 1,
        data,
        verbatim: false,
    }
}

/// Serialises one IFD placed at byte `offset` of the TIFF block (values over 4 bytes follow
/// the IFD), with next-IFD 0.
fn ifd(mut entries: Vec<Entry>, offset: usize) -> Vec<u8> {
    entries.sort_by_key(|e| e.tag);
    let mut data_off = offset + 2 + 12 * entries.len() + 4;
    let mut head = Vec::new();
    let mut data = Vec::new();
    head.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    for e in &entries {
        head.extend_from_slice(&e.tag.to_le_bytes());
        head.extend_from_slice(&e.kind.to_le_bytes());
        head.extend_from_slice(&e.count.to_le_bytes());
        if e.verbatim || e.data.len() <= 4 {
            let mut v = e.data.clone();
            v.resize(4, 0);
            head.extend_from_slice(&v);
        } else {
            head.extend_from_slice(&(data_off as u32).to_le_bytes());
            data.extend_from_slice(&e.data);
            if e.data.len() % 2 == 1 {
                data.push(0); // word alignment
            }
            data_off = offset + 2 + 12 * entries.len() + 4 + data.len();
        }
    }
    head.extend_from_slice(&0u32.to_le_bytes());
    head.extend_from_slice(&data);
    head
}

impl ExifBlock {
    /// The TIFF block ("II*\0", IFD0, Exif IFD), as stored after "Exif\0\0" in JPEG APP1 and
    /// as the body of a PNG eXIf chunk.
    pub fn to_tiff(&self) -> Vec<u8> {
        let exif_entries = self.entries().1;
        let ifd0_entries = |exif_ptr: u32| {
            let mut v = self.entries().0;
            v.push(exif_pointer(exif_ptr));
            v
        };
        let len0 = ifd(ifd0_entries(0), 8).len();
        let exif_off = 8 + len0;
        let mut out = b"II\x2a\x00".to_vec();
        out.extend_from_slice(&8u32.to_le_bytes());
        out.extend(ifd(ifd0_entries(exif_off as u32), 8));
        out.extend(ifd(exif_entries, exif_off));
        out
    }

    /// The IFD0 entries (without the Exif IFD pointer) and the Exif IFD entries.
    fn entries(&self) -> (Vec<Entry>, Vec<Entry>) {
        let mut exif_entries = Vec::new();
        if let Some(t) = self.exposure_time {
            exif_entries.push(rational_entry(0x829A, t));
        }
        if let Some(f) = self.f_number {
            exif_entries.push(rational_entry(0x829D, f));
        }
        if let Some(i) = self.iso {
            exif_entries.push(Entry {
                tag: 0x8827,
                kind: SHORT,
                count: 1,
                data: i.to_le_bytes().to_vec(),
                verbatim: false,
            });
        }
        if let Some(d) = &self.datetime {
            exif_entries.push(ascii(0x9003, d));
        }
        if let Some(d) = &self.description {
            let mut data = b"ASCII\0\0\0".to_vec();
            data.extend(d.bytes());
            exif_entries.push(Entry {
                tag: 0x9286,
                kind: UNDEFINED,
                count: data.len() as u32,
                data,
                verbatim: false,
            });
        }
        if let Some(l) = &self.lens {
            exif_entries.push(ascii(0xA434, l));
        }
        let mut v = Vec::new();
        if let Some(d) = &self.description {
            v.push(ascii(0x010E, d));
        }
        if let Some(m) = &self.make {
            v.push(ascii(0x010F, m));
        }
        if let Some(m) = &self.model {
            v.push(ascii(0x0110, m));
        }
        if let Some(s) = &self.software {
            v.push(ascii(0x0131, s));
        }
        if let Some(d) = &self.datetime {
            v.push(ascii(0x0132, d));
        }
        (v, exif_entries)
    }
}

/// The IFD0 entry pointing at the Exif IFD (tag 0x8769) at byte `offset`.
fn exif_pointer(offset: u32) -> Entry {
    Entry {
        tag: 0x8769,
        kind: LONG,
        count: 1,
        data: offset.to_le_bytes().to_vec(),
        verbatim: false,
    }
}

/// Adds the block to a little-endian TIFF image file (as the `image` crate writes them): the
/// file's bytes stay where they are; an Exif IFD and a new IFD0 (the old entries, verbatim,
/// plus the block's IFD0 tags that the file lacks and the Exif IFD pointer) are appended and
/// the header is pointed at the new IFD0. Only the first image of the file is touched.
pub fn embed_tiff(tiff: &[u8], block: &ExifBlock) -> Result<Vec<u8>, String> {
    let u16_at = |o: usize| -> Result<u16, String> {
        tiff.get(o..o + 2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .ok_or_else(|| "truncated TIFF".to_string())
    };
    let u32_at = |o: usize| -> Result<u32, String> {
        tiff.get(o..o + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .ok_or_else(|| "truncated TIFF".to_string())
    };
    if tiff.len() < 8 || &tiff[..4] != b"II\x2a\x00" {
        return Err("not a little-endian TIFF".into());
    }
    let ifd0 = u32_at(4)? as usize;
    let n = u16_at(ifd0)? as usize;
    let next = u32_at(ifd0 + 2 + 12 * n)?;
    if next != 0 {
        return Err("multi-image TIFF: cannot add EXIF".into());
    }
    let mut entries = Vec::with_capacity(n + 8);
    for i in 0..n {
        let o = ifd0 + 2 + 12 * i;
        let tag = u16_at(o)?;
        if tag == 0x8769 {
            continue; // replaced below
        }
        entries.push(Entry {
            tag,
            kind: u16_at(o + 2)?,
            count: u32_at(o + 4)?,
            data: tiff[o + 8..o + 12].to_vec(),
            verbatim: true,
        });
    }
    let (new0, exif) = block.entries();
    for e in new0 {
        if !entries.iter().any(|x| x.tag == e.tag) {
            entries.push(e);
        }
    }
    let mut out = tiff.to_vec();
    if out.len() % 2 == 1 {
        out.push(0);
    }
    let exif_off = out.len();
    out.extend(ifd(exif, exif_off));
    if out.len() % 2 == 1 {
        out.push(0);
    }
    let new_ifd0 = out.len();
    entries.push(exif_pointer(exif_off as u32));
    out.extend(ifd(entries, new_ifd0));
    if out.len() > u32::MAX as usize {
        return Err("TIFF too large for EXIF offsets".into());
    }
    out[4..8].copy_from_slice(&(new_ifd0 as u32).to_le_bytes());
    Ok(out)
}

/// Inserts an EXIF APP1 segment into a JPEG (after SOI and a JFIF APP0 if present; any
/// existing EXIF APP1 is removed).
pub fn embed_jpeg(jpeg: &[u8], tiff: &[u8]) -> Result<Vec<u8>, String> {
    if jpeg.len() < 4 || jpeg[0] != 0xFF || jpeg[1] != 0xD8 {
        return Err("not a JPEG (no SOI marker)".into());
    }
    if tiff.len() + 8 > 0xFFFF {
        return Err(format!("EXIF block of {} bytes is too large", tiff.len()));
    }
    let mut pos = 2;
    let mut insert_at = 2;
    let mut out = Vec::with_capacity(jpeg.len() + tiff.len() + 10);
    out.extend_from_slice(&jpeg[..2]);
    // walk the APPn segments: keep APP0 first, drop old Exif APP1
    while pos + 4 <= jpeg.len() && jpeg[pos] == 0xFF && (0xE0..=0xEF).contains(&jpeg[pos + 1]) {
        let len = u16::from_be_bytes([jpeg[pos + 2], jpeg[pos + 3]]) as usize;
        let end = pos + 2 + len;
        if end > jpeg.len() || len < 2 {
            return Err("truncated APP segment".into());
        }
        let seg = &jpeg[pos..end];
        let is_exif = jpeg[pos + 1] == 0xE1 && seg.get(4..10) == Some(b"Exif\0\0");
        if !is_exif {
            out.extend_from_slice(seg);
            if jpeg[pos + 1] == 0xE0 {
                insert_at = out.len();
            }
        }
        pos = end;
    }
    let mut app1 = vec![0xFF, 0xE1];
    app1.extend_from_slice(&((2 + 6 + tiff.len()) as u16).to_be_bytes());
    app1.extend_from_slice(b"Exif\0\0");
    app1.extend_from_slice(tiff);
    out.splice(insert_at..insert_at, app1);
    out.extend_from_slice(&jpeg[pos..]);
    Ok(out)
}

/// Inserts an `eXIf` chunk into a PNG right after IHDR (any existing eXIf is removed).
pub fn embed_png(png: &[u8], tiff: &[u8]) -> Result<Vec<u8>, String> {
    const SIG: &[u8] = b"\x89PNG\r\n\x1a\n";
    if !png.starts_with(SIG) {
        return Err("not a PNG (bad signature)".into());
    }
    let mut out = SIG.to_vec();
    let mut pos = 8;
    while pos + 12 <= png.len() {
        let len = u32::from_be_bytes(png[pos..pos + 4].try_into().unwrap()) as usize;
        let end = pos + 12 + len;
        if end > png.len() {
            return Err("truncated PNG chunk".into());
        }
        let kind = &png[pos + 4..pos + 8];
        if kind != b"eXIf" {
            out.extend_from_slice(&png[pos..end]);
        }
        if kind == b"IHDR" {
            out.extend_from_slice(&(tiff.len() as u32).to_be_bytes());
            let mut body = b"eXIf".to_vec();
            body.extend_from_slice(tiff);
            out.extend_from_slice(&body);
            out.extend_from_slice(&crc32(&body).to_be_bytes());
        }
        pos = end;
    }
    Ok(out)
}

/// Adds the block to a written .jpg/.jpeg/.png/.tif/.tiff file, atomically.
pub fn embed_file(path: &Path, block: &ExifBlock) -> sharphdr::Result<()> {
    let bytes = std::fs::read(path).map_err(|e| sharphdr::Error::io(path, e))?;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    let tiff = block.to_tiff();
    let out = match ext.as_str() {
        "jpg" | "jpeg" => embed_jpeg(&bytes, &tiff),
        "png" => embed_png(&bytes, &tiff),
        "tif" | "tiff" => embed_tiff(&bytes, block),
        _ => Err(format!("cannot add EXIF to .{ext} files")),
    }
    .map_err(|m| sharphdr::Error::io(path, std::io::Error::other(m)))?;
    sharphdr::io::atomic_write(path, |tmp| {
        std::fs::write(tmp, &out).map_err(|e| sharphdr::Error::io(tmp, e))
    })
}

/// An exposure time for people: "1/512 s", "0.3 s", "4 s".
pub fn format_time(t: f64) -> String {
    if t > 0.0 && t < 1.0 {
        let n = 1.0 / t;
        if (n - n.round()).abs() < 0.02 * n {
            return format!("1/{} s", n.round());
        }
    }
    format!("{} s", (t * 1e4).round() / 1e4)
}

/// "sharphdr merge of N frames, 1/512 s - 1/32 s" (`times` in seconds, any order).
pub fn describe(times: &[f64]) -> String {
    let lo = times.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = times.iter().cloned().fold(0.0, f64::max);
    format!(
        "sharphdr merge of {} frames, {} - {}",
        times.len(),
        format_time(lo),
        format_time(hi)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_read_like_a_camera() {
        assert_eq!(format_time(1.0 / 512.0), "1/512 s");
        assert_eq!(format_time(4.0), "4 s");
        assert_eq!(format_time(0.3), "0.3 s");
        assert_eq!(
            describe(&[1.0 / 32.0, 1.0 / 512.0, 1.0 / 128.0]),
            "sharphdr merge of 3 frames, 1/512 s - 1/32 s"
        );
    }
}
