//! Reading HDR images (OpenEXR, Radiance .hdr, PFM) into linear RGB [`Image`]s.
//!
//! Values are returned as stored, NaN and infinities included; [`count_non_finite`] lets
//! callers decide what to do with them.
use crate::error::{Error, Result};
use crate::image::{Image, Plane};
use crate::io::decode::MAX_PIXELS;
use crate::io::write::{HdrFormat, HDR_EXTENSIONS};
use std::path::Path;

/// Reads an RGB radiance image, chosen by extension (`.exr`, `.hdr`, `.pfm`, any case).
///
/// - OpenEXR: the first valid layer's `R`, `G`, `B` channels (also `<layer>.R` etc.), or a
///   luminance `Y` channel repeated three times; half, float or uint samples; the data
///   window's size (its origin is ignored).
/// - Radiance: RGBE, flat or RLE (via the `image` crate's decoder).
/// - PFM: `PF` (RGB) or `Pf` (grey, repeated), either byte order, rows bottom to top.
///
/// Errors name the file and what was expected; images above [`MAX_PIXELS`] are refused, from
/// the header alone (before any pixel is allocated), and so are OpenEXR layers holding more
/// than 8 samples per pixel on average over their channels.
pub fn read_radiance(path: &Path) -> Result<Image> {
    format_of(path)?; // before any I/O: a usage error
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    read_radiance_bytes(path, &bytes, MAX_PIXELS)
}

/// [`read_radiance`] on a file's bytes already in memory: the format is chosen by the
/// extension of `path` (which otherwise only names the file in messages), and images above
/// `max_pixels` (width x height; [`read_radiance`] uses [`MAX_PIXELS`]) are refused before
/// their pixels are decoded.
pub fn read_radiance_bytes(path: &Path, bytes: &[u8], max_pixels: usize) -> Result<Image> {
    let fmt = format_of(path)?;
    if bytes.is_empty() {
        return Err(Error::input(path, "file is empty"));
    }
    match fmt {
        HdrFormat::Exr => read_exr(path, bytes, max_pixels),
        HdrFormat::Radiance => read_rgbe(path, bytes, max_pixels),
        HdrFormat::Pfm => read_pfm(path, bytes, max_pixels),
    }
}

fn format_of(path: &Path) -> Result<HdrFormat> {
    HdrFormat::from_path(path).map_err(|_| {
        Error::InvalidParameter(format!(
            "{}: unknown HDR format; expected one of {HDR_EXTENSIONS}",
            path.display()
        ))
    })
}

/// Number of NaN or infinite values over all channels of `img`.
pub fn count_non_finite(img: &Image) -> usize {
    img.channels
        .iter()
        .map(|p| p.data().iter().filter(|v| !v.is_finite()).count())
        .sum()
}

fn check_size(path: &Path, w: usize, h: usize, max_pixels: usize) -> Result<()> {
    if w == 0 || h == 0 {
        return Err(Error::input(path, format!("image is {w}x{h}, empty")));
    }
    if w.saturating_mul(h) > max_pixels {
        return Err(Error::input(
            path,
            format!("image is {w}x{h}, above the limit of {max_pixels} pixels"),
        ));
    }
    Ok(())
}

fn rgb_from(w: usize, h: usize, r: Vec<f32>, g: Vec<f32>, b: Vec<f32>) -> Image {
    Image::from_planes(vec![
        Plane::from_vec(w, h, r),
        Plane::from_vec(w, h, g),
        Plane::from_vec(w, h, b),
    ])
}

/// The most samples per pixel (over all channels of a layer) an OpenEXR file may hold, on
/// average, within the pixel limit: RGBA plus as many extra channels.
const EXR_SAMPLES_PER_PIXEL: usize = 8;

fn read_exr(path: &Path, bytes: &[u8], max_pixels: usize) -> Result<Image> {
    use exr::image::FlatSamples;
    use exr::prelude::ReadChannels;
    use exr::prelude::ReadLayers;
    use half::slice::HalfFloatSliceExt;

    // Refuse oversized layers from the header alone: the decoder allocates every channel of
    // the whole data window before it reads a single block (a 3 KB file can ask for 16 GB).
    let meta = exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(bytes), false)
        .map_err(|e| {
            Error::input(
                path,
                format!("cannot read OpenEXR header: {e} (truncated or corrupt?)"),
            )
        })?;
    for header in &meta.headers {
        let (w, h) = (header.layer_size.width(), header.layer_size.height());
        check_size(path, w, h, max_pixels)?;
        let n = header.channels.list.len();
        if w * h * n > EXR_SAMPLES_PER_PIXEL.saturating_mul(max_pixels) {
            return Err(Error::input(
                path,
                format!(
                    "OpenEXR layer is {w}x{h} with {n} channels, above the limit of \
                     {EXR_SAMPLES_PER_PIXEL} x {max_pixels} samples"
                ),
            ));
        }
    }
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(std::io::Cursor::new(bytes))
        .map_err(|e| {
            Error::input(
                path,
                format!("cannot read OpenEXR: {e} (truncated or corrupt?)"),
            )
        })?;
    let layer = image.layer_data;
    let (w, h) = (layer.size.width(), layer.size.height());
    check_size(path, w, h, max_pixels)?;
    let list = layer.channel_data.list;
    let names: Vec<String> = list.iter().map(|c| c.name.to_string()).collect();
    let find = |want: &str| {
        list.iter().position(|c| {
            let n = c.name.to_string();
            n == want || n.rsplit('.').next() == Some(want)
        })
    };
    let to_f32 = |i: usize| -> Result<Vec<f32>> {
        let c = &list[i];
        if c.sampling.x() != 1 || c.sampling.y() != 1 {
            return Err(Error::input(
                path,
                format!(
                    "OpenEXR channel {} is subsampled; expected full resolution",
                    c.name
                ),
            ));
        }
        Ok(match &c.sample_data {
            FlatSamples::F16(v) => {
                let mut out = vec![0f32; v.len()];
                v.convert_to_f32_slice(&mut out);
                out
            }
            FlatSamples::F32(v) => v.clone(),
            FlatSamples::U32(v) => v.iter().map(|&x| x as f32).collect(),
        })
    };
    match (find("R"), find("G"), find("B"), find("Y")) {
        (Some(r), Some(g), Some(b), _) => Ok(rgb_from(w, h, to_f32(r)?, to_f32(g)?, to_f32(b)?)),
        (_, _, _, Some(y)) => {
            let y = to_f32(y)?;
            Ok(rgb_from(w, h, y.clone(), y.clone(), y))
        }
        _ => Err(Error::input(
            path,
            format!(
                "OpenEXR has channels [{}]; expected R, G, B or Y",
                names.join(", ")
            ),
        )),
    }
}

fn read_rgbe(path: &Path, bytes: &[u8], max_pixels: usize) -> Result<Image> {
    use image::ImageDecoder;
    let bad = |e: image::ImageError| {
        Error::input(
            path,
            format!("cannot decode Radiance HDR: {e} (truncated or corrupt?)"),
        )
    };
    let dec = image::codecs::hdr::HdrDecoder::new(std::io::Cursor::new(bytes)).map_err(bad)?;
    let (w, h) = dec.dimensions();
    let (w, h) = (w as usize, h as usize);
    check_size(path, w, h, max_pixels)?;
    let mut buf = vec![0u8; w * h * 12];
    dec.read_image(&mut buf).map_err(bad)?;
    let mut ch = [vec![0f32; w * h], vec![0f32; w * h], vec![0f32; w * h]];
    for (i, px) in buf.chunks_exact(12).enumerate() {
        for (c, plane) in ch.iter_mut().enumerate() {
            let o = c * 4;
            plane[i] = f32::from_ne_bytes([px[o], px[o + 1], px[o + 2], px[o + 3]]);
        }
    }
    let [r, g, b] = ch;
    Ok(rgb_from(w, h, r, g, b))
}

fn read_pfm(path: &Path, bytes: &[u8], max_pixels: usize) -> Result<Image> {
    let bad = |why: &str| Error::input(path, format!("not a valid PFM file: {why}"));
    // header: three whitespace-separated tokens (type, "w h", scale), one whitespace byte,
    // then the raster
    let mut pos = 0;
    let mut token = || -> Option<&[u8]> {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        (pos > start).then(|| &bytes[start..pos])
    };
    let kind = token().ok_or_else(|| bad("no header"))?;
    let n = match kind {
        b"PF" => 3,
        b"Pf" => 1,
        _ => return Err(bad("expected \"PF\" or \"Pf\" at the start")),
    };
    let num = |t: Option<&[u8]>, what: &str| -> Result<f64> {
        t.and_then(|t| std::str::from_utf8(t).ok())
            .and_then(|s| s.parse::<f64>().ok())
            .ok_or_else(|| bad(&format!("expected the {what}")))
    };
    let w = num(token(), "width")?;
    let h = num(token(), "height")?;
    let scale = num(token(), "scale")?;
    if !(w >= 1.0 && h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0 && w * h <= 1e12) {
        return Err(bad("width and height must be positive integers"));
    }
    if scale == 0.0 || !scale.is_finite() {
        return Err(bad("scale must be a non-zero number"));
    }
    let (w, h) = (w as usize, h as usize);
    check_size(path, w, h, max_pixels)?;
    let data = &bytes[(pos + 1).min(bytes.len())..];
    let need = w * h * n * 4;
    if data.len() < need {
        return Err(Error::input(
            path,
            format!(
                "PFM raster has {} bytes, expected {need} for {w}x{h}x{n} floats (truncated?)",
                data.len()
            ),
        ));
    }
    let little = scale < 0.0;
    let mut ch: Vec<Vec<f32>> = (0..n).map(|_| vec![0f32; w * h]).collect();
    for (k, v) in data[..need].chunks_exact(4).enumerate() {
        let b = [v[0], v[1], v[2], v[3]];
        let x = if little {
            f32::from_le_bytes(b)
        } else {
            f32::from_be_bytes(b)
        };
        let (pix, c) = (k / n, k % n);
        let (row, col) = (pix / w, pix % w);
        ch[c][(h - 1 - row) * w + col] = x;
    }
    if n == 1 {
        let y = ch.pop().unwrap_or_default();
        Ok(rgb_from(w, h, y.clone(), y.clone(), y))
    } else {
        let b = ch.pop().unwrap_or_default();
        let g = ch.pop().unwrap_or_default();
        let r = ch.pop().unwrap_or_default();
        Ok(rgb_from(w, h, r, g, b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pfm_big_endian_and_grey() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.pfm");
        // 2x1 grey, big-endian (positive scale), one row
        let mut b = b"Pf\n2 1\n1.0\n".to_vec();
        b.extend_from_slice(&1.5f32.to_be_bytes());
        b.extend_from_slice(&(-2.0f32).to_be_bytes());
        std::fs::write(&p, &b).unwrap();
        let img = read_radiance(&p).unwrap();
        assert_eq!(img.n_channels(), 3);
        assert_eq!(img.channels[2].data(), &[1.5, -2.0]);
        // truncated raster
        std::fs::write(&p, &b[..b.len() - 1]).unwrap();
        let m = read_radiance(&p).unwrap_err().to_string();
        assert!(m.contains("truncated"), "{m}");
    }

    #[test]
    fn non_finite_are_counted() {
        let mut img = Image::new(2, 2, 3);
        img.channels[1].set(0, 0, f32::NAN);
        img.channels[2].set(1, 1, f32::INFINITY);
        assert_eq!(count_non_finite(&img), 2);
    }
}
