//! `--html out.html`: one self-contained report page. Every image is inlined as a base64
//! `data:` URI, so the file can be mailed or archived alone; no script or style is fetched.
//!
//! Sections: the preview; side-by-side 100 % crops of the classic merge and the sharp result
//! (the crop where the sharp result has the most detail); the plots; the frames with exposure,
//! where the time came from and the alignment; the timings; every warning. A small inline
//! script writes `sharphdr report: N/M images decoded` into the page title once loaded (the
//! browser test reads it).
use sharphdr::tonemap;
use sharphdr::{Error, Image};
use std::fmt::Write as _;
use std::path::Path;

/// Standard base64 (RFC 4648, with padding).
pub fn base64(data: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(T[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// Escapes text for HTML content and attribute values.
pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// PNG bytes of interleaved 8-bit RGB.
pub fn png_bytes(width: usize, height: usize, rgb: &[u8]) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    image::RgbImage::from_raw(width as u32, height as u32, rgb.to_vec())
        .expect("rgb buffer size")
        .write_to(&mut out, image::ImageFormat::Png)
        .expect("PNG encoding into memory");
    out.into_inner()
}

/// JPEG bytes (quality 90) of interleaved 8-bit RGB, for large pictures.
pub fn jpeg_bytes(width: usize, height: usize, rgb: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let img = image::RgbImage::from_raw(width as u32, height as u32, rgb.to_vec())
        .expect("rgb buffer size");
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode_image(&img)
        .expect("JPEG encoding into memory");
    out
}

/// Downscales interleaved RGB to at most `max_w` wide (area average), returning (w, h, rgb).
pub fn downscale(width: usize, height: usize, rgb: &[u8], max_w: usize) -> (usize, usize, Vec<u8>) {
    if width <= max_w || width == 0 {
        return (width, height, rgb.to_vec());
    }
    let img = image::RgbImage::from_raw(width as u32, height as u32, rgb.to_vec())
        .expect("rgb buffer size");
    let nh = ((height * max_w) as f64 / width as f64).round().max(1.0) as u32;
    let t = image::imageops::thumbnail(&img, max_w as u32, nh);
    (t.width() as usize, t.height() as usize, t.into_raw())
}

/// A thumbnail (JPEG bytes, at most `max_w` wide) of an image file, e.g. an input frame;
/// `None` when the file cannot be decoded (the report then shows no picture for it).
pub fn thumbnail_from_file(path: &Path, max_w: u32) -> Option<Vec<u8>> {
    let img = image::open(path).ok()?.into_rgb8();
    let (w, h) = (img.width(), img.height());
    let nh = ((h as f64 * max_w as f64) / w as f64).round().max(1.0) as u32;
    let t = if w > max_w {
        image::imageops::thumbnail(&img, max_w, nh)
    } else {
        img
    };
    Some(jpeg_bytes(
        t.width() as usize,
        t.height() as usize,
        t.as_raw(),
    ))
}

/// The top-left corner of the `size` x `size` window (clamped to the image) where `img` has the
/// most detail: the largest sum of absolute luminance gradients (in log luminance, so that
/// bright areas do not win by brightness alone), searched on a grid of half-window steps.
pub fn detail_window(img: &Image, size: usize) -> (usize, usize) {
    let (w, h) = (img.width(), img.height());
    let size = size.min(w).min(h).max(1);
    let lum = img.luminance();
    let l = |x: usize, y: usize| (lum.get(x, y).max(1e-6)).ln();
    let step = (size / 2).max(1);
    let mut best = (f64::MIN, (0, 0));
    let mut y0 = 0;
    loop {
        let mut x0 = 0;
        loop {
            let mut e = 0f64;
            for y in (y0..y0 + size - 1).step_by(2) {
                for x in (x0..x0 + size - 1).step_by(2) {
                    let g = (l(x + 1, y) - l(x, y)).abs() + (l(x, y + 1) - l(x, y)).abs();
                    if g.is_finite() {
                        e += g as f64;
                    }
                }
            }
            if e > best.0 {
                best = (e, (x0, y0));
            }
            if x0 + size >= w {
                break;
            }
            x0 = (x0 + step).min(w - size);
        }
        if y0 + size >= h {
            break;
        }
        y0 = (y0 + step).min(h - size);
    }
    best.1
}

/// Crops interleaved RGB.
pub fn crop_rgb(width: usize, rgb: &[u8], x0: usize, y0: usize, cw: usize, ch: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(cw * ch * 3);
    for y in y0..y0 + ch {
        out.extend_from_slice(&rgb[(y * width + x0) * 3..(y * width + x0 + cw) * 3]);
    }
    out
}

/// Side-by-side 100 % crops of the classic merge and the sharp result: the same `size`-pixel
/// window of both (the one where the sharp result has most detail, [`detail_window`]), each
/// tone-mapped by the preview operator. Returns (classic PNG, sharp PNG, (x, y) of the
/// window).
pub fn crop_pair(
    classic: &Image,
    sharp: &Image,
    size: usize,
) -> (Vec<u8>, Vec<u8>, (usize, usize)) {
    let (w, h) = (sharp.width(), sharp.height());
    let size = size.min(w).min(h);
    let (x0, y0) = detail_window(sharp, size);
    let a = tonemap::preview(classic);
    let b = tonemap::preview(sharp);
    let ca = crop_rgb(w, &a, x0, y0, size, size);
    let cb = crop_rgb(w, &b, x0, y0, size, size);
    (
        png_bytes(size, size, &ca),
        png_bytes(size, size, &cb),
        (x0, y0),
    )
}

/// 100 % crops (classic PNG, sharp PNG, top-left (x, y) of the window), from [`crop_pair`].
pub type CropPair = (Vec<u8>, Vec<u8>, (usize, usize));

/// One input frame as the report shows it.
#[derive(Clone, Debug, Default)]
pub struct ReportFrame {
    /// File name as given.
    pub file: String,
    /// Exposure time, seconds.
    pub time: f64,
    /// Where the time came from (EXIF, --times...).
    pub time_source: String,
    /// Alignment against the reference: shift in pixels and rotation in degrees.
    pub dx: f64,
    pub dy: f64,
    pub theta_deg: f64,
    /// Whether this is the reference frame.
    pub reference: bool,
    /// A thumbnail (JPEG or PNG bytes), e.g. from [`thumbnail_from_file`].
    pub thumbnail: Option<Vec<u8>>,
}

/// Everything the page shows; empty parts are left out.
#[derive(Clone, Debug, Default)]
pub struct Report {
    /// Page heading, e.g. the output file's name.
    pub title: String,
    /// The preview (PNG or JPEG bytes).
    pub preview: Option<Vec<u8>>,
    /// 100 % crops: (classic, sharp) PNG bytes and the window's top-left corner.
    pub crops: Option<CropPair>,
    /// (caption, PNG bytes) per plot.
    pub plots: Vec<(String, Vec<u8>)>,
    pub frames: Vec<ReportFrame>,
    /// (stage, milliseconds).
    pub timings: Vec<(String, f64)>,
    pub warnings: Vec<String>,
    /// (name, value) lines shown under "Settings" (effective parameters, command line).
    pub settings: Vec<(String, String)>,
}

fn mime(bytes: &[u8]) -> &'static str {
    if bytes.starts_with(&[0x89, b'P', b'N', b'G']) {
        "image/png"
    } else {
        "image/jpeg"
    }
}

fn img_tag(bytes: &[u8], alt: &str, class: &str) -> String {
    format!(
        "<img class=\"{class}\" alt=\"{}\" src=\"data:{};base64,{}\">",
        escape(alt),
        mime(bytes),
        base64(bytes)
    )
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:24px;color:#222;max-width:1240px}\
h1{font-size:22px}h2{font-size:18px;margin-top:28px;border-bottom:1px solid #ddd}\
img.preview{max-width:100%;height:auto}\
.pair{display:flex;gap:12px;flex-wrap:wrap}.pair figure{margin:0}\
img.crop{image-rendering:pixelated;border:1px solid #999}\
.plots{display:flex;flex-wrap:wrap;gap:12px}img.plot{max-width:600px;width:100%;height:auto;border:1px solid #eee}\
table{border-collapse:collapse}td,th{padding:4px 10px;border-bottom:1px solid #eee;text-align:left}\
td.num{text-align:right;font-variant-numeric:tabular-nums}img.thumb{width:160px;height:auto}\
.warn{color:#8a4b00}.none{color:#777}";

const SCRIPT: &str = "window.addEventListener('load',function(){\
var im=document.images,n=0;for(var i=0;i<im.length;i++){if(im[i].naturalWidth>0)n++;}\
document.title='sharphdr report: '+n+'/'+im.length+' images decoded';});";

/// The page.
pub fn render(r: &Report) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
<title>sharphdr report</title><style>{STYLE}</style><script>{SCRIPT}</script></head><body>\n\
<h1>sharphdr report: {}</h1>\n<p>sharphdr {}</p>\n",
        escape(&r.title),
        env!("CARGO_PKG_VERSION")
    );
    if let Some(p) = &r.preview {
        let _ = write!(
            h,
            "<h2>Preview</h2>\n{}\n",
            img_tag(p, "tone-mapped preview", "preview")
        );
    }
    if let Some((a, b, (x, y))) = &r.crops {
        let _ = write!(
            h,
            "<h2>Classic merge vs sharp result (100 %)</h2>\n<p>Window at x={x}, y={y}.</p>\n\
<div class=\"pair\"><figure>{}<figcaption>classic merge</figcaption></figure>\
<figure>{}<figcaption>sharp result</figcaption></figure></div>\n",
            img_tag(a, "classic merge, 100% crop", "crop"),
            img_tag(b, "sharp result, 100% crop", "crop")
        );
    }
    if !r.plots.is_empty() {
        h += "<h2>Plots</h2>\n<div class=\"plots\">";
        for (cap, png) in &r.plots {
            let _ = write!(
                h,
                "<figure>{}<figcaption>{}</figcaption></figure>",
                img_tag(png, cap, "plot"),
                escape(cap)
            );
        }
        h += "</div>\n";
    }
    if !r.frames.is_empty() {
        h += "<h2>Frames</h2>\n<table><tr><th>#</th><th></th><th>file</th><th>exposure</th>\
<th>time from</th><th>dx (px)</th><th>dy (px)</th><th>rotation (deg)</th></tr>\n";
        for (i, f) in r.frames.iter().enumerate() {
            let thumb = f
                .thumbnail
                .as_ref()
                .map(|t| img_tag(t, &f.file, "thumb"))
                .unwrap_or_default();
            let _ = writeln!(
                h,
                "<tr><td>{i}{}</td><td>{thumb}</td><td>{}</td><td class=\"num\">{}</td><td>{}</td>\
<td class=\"num\">{:.2}</td><td class=\"num\">{:.2}</td><td class=\"num\">{:.3}</td></tr>",
                if f.reference { " (reference)" } else { "" },
                escape(&f.file),
                escape(&crate::plots::format_time(f.time)),
                escape(&f.time_source),
                f.dx,
                f.dy,
                f.theta_deg
            );
        }
        h += "</table>\n";
    }
    if !r.timings.is_empty() {
        let sum: f64 = r.timings.iter().map(|t| t.1).sum();
        h += "<h2>Timings</h2>\n<table><tr><th>stage</th><th>ms</th><th>share</th></tr>\n";
        for (name, ms) in &r.timings {
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td class=\"num\">{ms:.1}</td><td class=\"num\">{:.1} %</td></tr>",
                escape(name),
                if sum > 0.0 { 100.0 * ms / sum } else { 0.0 }
            );
        }
        let _ = writeln!(
            h,
            "<tr><th>sum</th><th class=\"num\">{sum:.1}</th><th></th></tr></table>"
        );
    }
    h += "<h2>Warnings</h2>\n";
    if r.warnings.is_empty() {
        h += "<p class=\"none\">None.</p>\n";
    } else {
        h += "<ul>";
        for w in &r.warnings {
            let _ = write!(h, "<li class=\"warn\">{}</li>", escape(w));
        }
        h += "</ul>\n";
    }
    if !r.settings.is_empty() {
        h += "<h2>Settings</h2>\n<table>";
        for (k, v) in &r.settings {
            let _ = write!(
                h,
                "<tr><td>{}</td><td><code>{}</code></td></tr>",
                escape(k),
                escape(v)
            );
        }
        h += "</table>\n";
    }
    h += "</body></html>\n";
    h
}

/// Writes the page atomically.
pub fn write(path: &Path, r: &Report) -> Result<(), Error> {
    let page = render(r);
    crate::tonemap::write_atomic(path, |tmp| {
        std::fs::write(tmp, page.as_bytes()).map_err(|e| Error::io(tmp, e))
    })
}

/// Reads the plots written by [`crate::plots::write_plots`] back as (caption, bytes).
pub fn plots_from_files(files: &[std::path::PathBuf]) -> Vec<(String, Vec<u8>)> {
    files
        .iter()
        .filter_map(|p| {
            let bytes = std::fs::read(p).ok()?;
            let cap = match p.file_stem()?.to_str()? {
                "response" => "Camera response per channel",
                "kernels" => "Blur kernel per frame",
                "convergence" => "Deblur energy per iteration",
                "trusted" => "Frame trusted most per pixel",
                other => other,
            };
            Some((cap.to_string(), bytes))
        })
        .collect()
}

/// Finds Debian's (or another) Chromium on PATH.
pub fn find_chromium() -> Option<std::path::PathBuf> {
    let path = std::env::var_os("PATH")?;
    for dir in std::env::split_paths(&path) {
        for name in ["chromium", "chromium-browser", "google-chrome", "chrome"] {
            let p = dir.join(name);
            if p.is_file() {
                return Some(p);
            }
        }
    }
    None
}

/// Loads `page` in headless Chromium: writes a screenshot to `screenshot` (1280 x 2000) and
/// returns the page's title after load (the report's script puts the decoded-image count
/// there). Runs with a fresh profile, no network services, no sandbox (root in containers).
pub fn chromium_check(chromium: &Path, page: &Path, screenshot: &Path) -> std::io::Result<String> {
    let profile = std::env::temp_dir().join(format!(
        "sharphdr-chromium-{}-{}",
        std::process::id(),
        page.display().to_string().len()
    ));
    let url = format!("file://{}", std::fs::canonicalize(page)?.display());
    let common = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--hide-scrollbars",
    ];
    let run = |extra: &[String], sub: &str| {
        let prof = profile.join(sub);
        std::process::Command::new(chromium)
            .args(common)
            .arg(format!("--user-data-dir={}", prof.display()))
            .args(extra)
            .arg(&url)
            .output()
    };
    let shot = run(
        &[
            format!("--screenshot={}", screenshot.display()),
            "--window-size=1280,2000".to_string(),
        ],
        "shot",
    )?;
    let dom = run(
        &[
            "--dump-dom".to_string(),
            "--virtual-time-budget=5000".to_string(),
        ],
        "dom",
    )?;
    let _ = std::fs::remove_dir_all(&profile);
    if !screenshot.exists() {
        return Err(std::io::Error::other(format!(
            "chromium wrote no screenshot: {}",
            String::from_utf8_lossy(&shot.stderr)
        )));
    }
    let text = String::from_utf8_lossy(&dom.stdout).into_owned();
    let title = text
        .split("<title>")
        .nth(1)
        .and_then(|t| t.split("</title>").next())
        .unwrap_or("")
        .to_string();
    Ok(title)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sharphdr::Plane;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
        assert_eq!(base64(&[0xff, 0xfe, 0x00]), "//4A");
    }

    #[test]
    fn escapes_markup() {
        assert_eq!(
            escape("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
    }

    fn textured(w: usize, h: usize) -> Image {
        // flat except a textured square at (60..90, 20..50)
        let p = Plane::from_fn(w, h, |x, y| {
            if (60..90).contains(&x) && (20..50).contains(&y) {
                1.0 + ((x + y) % 2) as f32
            } else {
                1.0
            }
        });
        Image::from_planes(vec![p.clone(), p.clone(), p])
    }

    #[test]
    fn detail_window_finds_the_texture() {
        let (x, y) = detail_window(&textured(128, 96), 32);
        assert!(
            (44..=76).contains(&x) && (4..=36).contains(&y),
            "({x}, {y})"
        );
    }

    pub(crate) fn sample_report() -> Report {
        let img = textured(128, 96);
        let prev = tonemap::preview(&img);
        let plots = crate::plots::response_plot(&sharphdr::ResponseCurve::linear(3), None);
        Report {
            title: "out.exr <test>".into(),
            preview: Some(jpeg_bytes(128, 96, &prev)),
            crops: Some(crop_pair(&img, &img, 48)),
            plots: vec![("Camera response".into(), plots.to_png())],
            frames: vec![
                ReportFrame {
                    file: "a.png".into(),
                    time: 1.0 / 60.0,
                    time_source: "exif".into(),
                    thumbnail: Some(png_bytes(128, 96, &prev)),
                    ..Default::default()
                },
                ReportFrame {
                    file: "b.png".into(),
                    time: 0.25,
                    time_source: "times".into(),
                    dx: 3.5,
                    dy: -1.25,
                    theta_deg: 0.5,
                    reference: true,
                    thumbnail: None,
                },
            ],
            timings: vec![("align".into(), 12.0), ("merge".into(), 4.0)],
            warnings: vec!["a frame's rotation reached the <limit>".into()],
            settings: vec![("preset".into(), "balanced".into())],
        }
    }

    #[test]
    fn page_is_self_contained_and_has_every_section() {
        let page = render(&sample_report());
        for s in [
            "Preview",
            "Classic merge vs sharp result",
            "Plots",
            "Frames",
            "Timings",
            "Warnings",
            "Settings",
            "out.exr &lt;test&gt;",
            "rotation reached the &lt;limit&gt;",
            "1/60 s",
            "(reference)",
            "3.50",
            "-1.25",
        ] {
            assert!(page.contains(s), "missing {s}");
        }
        // 1 preview + 2 crops + 1 plot + 1 thumbnail, all inline
        assert_eq!(page.matches("<img ").count(), 5);
        assert_eq!(page.matches("src=\"data:image/").count(), 5);
        assert!(!page.contains("http://") && !page.contains("https://"));
    }

    /// Renders the sample report in headless Chromium: the screenshot exists and every inline
    /// image decoded (the page's script reports naturalWidth > 0 for 5 of 5). Skips, saying
    /// so, where Chromium is not installed (`apt-get install -y chromium`).
    #[test]
    fn chromium_decodes_every_image() {
        let Some(chromium) = find_chromium() else {
            eprintln!("SKIPPED chromium_decodes_every_image: no chromium on PATH (apt-get install -y chromium)");
            return;
        };
        let d = tempfile::tempdir().unwrap();
        let page = d.path().join("report.html");
        write(&page, &sample_report()).unwrap();
        let shot = std::env::var("SHARPHDR_SCREENSHOT")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|_| d.path().join("shot.png"));
        let title = chromium_check(&chromium, &page, &shot).unwrap();
        assert_eq!(title, "sharphdr report: 5/5 images decoded");
        let img = image::open(&shot).unwrap();
        assert_eq!((img.width(), img.height()), (1280, 2000));
        // not a blank page: the screenshot holds dark text and coloured plot lines
        let rgb = img.into_rgb8();
        let dark = rgb.pixels().filter(|p| p.0.iter().all(|&v| v < 80)).count();
        assert!(dark > 1000, "{dark} dark pixels");
    }
}
