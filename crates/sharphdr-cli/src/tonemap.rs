//! `sharphdr tonemap`: an HDR image (.exr, .hdr, .pfm) to a display image (.png, .jpg, .tif).
//!
//! Non-finite pixels (NaN, +-Inf) are an error by default (exit 1, the message names how many
//! and where the first one is): they mean the file is damaged or came from a broken tool, and
//! silently painting them black would hide that. `--nonfinite clean` replaces them with black
//! and prints a warning instead.
use crate::progress::Reporter;
use crate::{usage, Failure};
use sharphdr::tonemap::{self, Encoding, LocalParams, Operator, PhotoParams, ReinhardParams};
use std::path::{Path, PathBuf};

/// Which operator `--operator` picks.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum OperatorKind {
    /// A photographic local operator (the default, as the merge's preview): bilateral
    /// base/detail split, the base compressed and placed for normal mid-tones, a highlight
    /// shoulder that keeps the lamps' and windows' detail, hue kept, saturation not raised.
    Photographic,
    /// Durand & Dorsey (2002) bilateral base/detail split, the base's top at white.
    Local,
    /// Reinhard et al. (2002) global curve with a white point.
    Reinhard,
}

/// What to do with NaN and infinite pixels.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum NonFinitePolicy {
    /// Fail (exit 1) naming how many there are and where the first one is (the default).
    Error,
    /// Replace them with black and print a warning.
    Clean,
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The HDR image: .exr, .hdr or .pfm.
    pub input: PathBuf,
    /// The display image: .png (8 or 16 bit), .jpg (8 bit) or .tif/.tiff (16 bit by default).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Tone-mapping operator.
    #[arg(long, value_enum, default_value_t = OperatorKind::Photographic)]
    pub operator: OperatorKind,
    /// Exposure compensation in stops (EV), applied by either operator. Default 0; any value.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub exposure: f64,
    /// Display gamma: encode as v^(1/GAMMA) instead of sRGB. Range (0, 10]; 1 is linear.
    /// Default: the sRGB curve.
    #[arg(long)]
    pub gamma: Option<f64>,
    /// Bits per channel of the output: 8 or 16. Default 16 for TIFF, 8 otherwise; JPEG is 8
    /// only.
    #[arg(long)]
    pub bits: Option<u8>,
    /// JPEG quality, 1 to 100. Default 92.
    #[arg(long, default_value_t = 92)]
    pub quality: u8,
    /// What to do with NaN and infinite pixels.
    #[arg(long, value_enum, default_value_t = NonFinitePolicy::Error)]
    pub nonfinite: NonFinitePolicy,
    /// Reinhard: display value of the log-average luminance. Range (0, 1]; default 0.18.
    #[arg(long, default_value_t = 0.18)]
    pub key: f64,
    /// Reinhard: percentile of luminance that maps to white. Range (0, 100]; default 99.5.
    #[arg(long = "white-percentile", default_value_t = 99.5)]
    pub white_percentile: f64,
    /// Photographic and local: contrast left to the base layer, in stops. Range (0, 20];
    /// default 6.5 (photographic), 5 (local).
    #[arg(long)]
    pub contrast: Option<f64>,
    /// Photographic and local: gain on the detail layer. Range [0, 4]; default 1
    /// (photographic), 1.2 (local).
    #[arg(long)]
    pub detail: Option<f64>,
    /// Photographic and local: colour saturation exponent. Range [0, 2]; default: from the
    /// compression (photographic), 1 (local).
    #[arg(long)]
    pub saturation: Option<f64>,
    /// Photographic and local: spatial sigma of the bilateral filter, as a fraction of the
    /// larger image side. Range (0, 0.5]; default 0.02.
    #[arg(long = "sigma-spatial", default_value_t = 0.02)]
    pub sigma_spatial: f64,
    /// Photographic and local: range sigma of the bilateral filter, in log10 luminance.
    /// Range (0, 5]; default 0.39 (photographic, 1.3 stops), 0.4 (local).
    #[arg(long = "sigma-range")]
    pub sigma_range: Option<f64>,
    /// No progress bars and no warnings on stderr.
    #[arg(short, long)]
    pub quiet: bool,
    /// Print a per-stage timing table at the end (stderr).
    #[arg(long)]
    pub timings: bool,
}

/// Output formats of `tonemap`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LdrFormat {
    Png,
    Jpeg,
    Tiff,
}

/// The format for an output path by its extension.
pub fn ldr_format(path: &Path) -> Option<LdrFormat> {
    let ext = path.extension()?.to_str()?.to_ascii_lowercase();
    match ext.as_str() {
        "png" => Some(LdrFormat::Png),
        "jpg" | "jpeg" => Some(LdrFormat::Jpeg),
        "tif" | "tiff" => Some(LdrFormat::Tiff),
        _ => None,
    }
}

fn in_range(name: &str, v: f64, lo: f64, hi: f64, lo_open: bool) -> Result<(), Failure> {
    let ok = v.is_finite() && (if lo_open { v > lo } else { v >= lo }) && v <= hi;
    if ok {
        Ok(())
    } else {
        Err(usage(format!(
            "--{name} {v}: expected a value in {}{lo}, {hi}]",
            if lo_open { "(" } else { "[" }
        )))
    }
}

impl Args {
    /// The operator these arguments describe (validated).
    pub fn operator(&self) -> Result<Operator, Failure> {
        in_range("exposure", self.exposure, -64.0, 64.0, false)?;
        Ok(match self.operator {
            OperatorKind::Reinhard => {
                in_range("key", self.key, 0.0, 1.0, true)?;
                in_range("white-percentile", self.white_percentile, 0.0, 100.0, true)?;
                Operator::Reinhard(ReinhardParams {
                    key: self.key,
                    white_percentile: self.white_percentile,
                    exposure_stops: self.exposure,
                })
            }
            OperatorKind::Local => {
                let d = LocalParams::default();
                let contrast = self.contrast.unwrap_or(d.base_contrast_stops);
                let detail = self.detail.unwrap_or(d.detail);
                let saturation = self.saturation.unwrap_or(d.saturation);
                let sigma_range = self.sigma_range.unwrap_or(d.sigma_range);
                in_range("contrast", contrast, 0.0, 20.0, true)?;
                in_range("detail", detail, 0.0, 4.0, false)?;
                in_range("saturation", saturation, 0.0, 2.0, false)?;
                in_range("sigma-spatial", self.sigma_spatial, 0.0, 0.5, true)?;
                in_range("sigma-range", sigma_range, 0.0, 5.0, true)?;
                Operator::Local(LocalParams {
                    base_contrast_stops: contrast,
                    detail,
                    saturation,
                    sigma_spatial: self.sigma_spatial,
                    sigma_range,
                    exposure_stops: self.exposure,
                    ..d
                })
            }
            OperatorKind::Photographic => {
                let d = PhotoParams::default();
                let contrast = self.contrast.unwrap_or(d.base_contrast_stops);
                let detail = self.detail.unwrap_or(d.detail);
                in_range("contrast", contrast, 0.0, 20.0, true)?;
                in_range("detail", detail, 0.0, 4.0, false)?;
                if let Some(s) = self.saturation {
                    in_range("saturation", s, 0.0, 2.0, false)?;
                }
                in_range("sigma-spatial", self.sigma_spatial, 0.0, 0.5, true)?;
                let stops_per_log10 = std::f64::consts::LOG2_10;
                let sigma_range = self
                    .sigma_range
                    .unwrap_or(d.sigma_range_stops / stops_per_log10);
                in_range("sigma-range", sigma_range, 0.0, 5.0, true)?;
                Operator::Photographic(PhotoParams {
                    base_contrast_stops: contrast,
                    detail,
                    saturation: self.saturation,
                    sigma_spatial: self.sigma_spatial,
                    sigma_range_stops: sigma_range * stops_per_log10,
                    exposure_stops: self.exposure,
                    ..d
                })
            }
        })
    }
}

/// Writes `path` through a temporary file in the same folder renamed over it
/// ([`sharphdr::io::write::atomic_write_cancellable`]), so that a failure or an interruption
/// (SIGINT / SIGTERM, [`crate::signal`]) leaves nothing behind.
pub fn write_atomic(
    path: &Path,
    f: impl FnOnce(&Path) -> Result<(), sharphdr::Error>,
) -> Result<(), sharphdr::Error> {
    sharphdr::io::write::atomic_write_cancellable(path, &crate::signal::cancel(), f)
}

/// Encodes a display-referred linear image and writes it (atomically) as PNG, JPEG or TIFF
/// with `bits` (8 or 16) per channel.
pub fn write_display(
    path: &Path,
    display: &sharphdr::Image,
    enc: Encoding,
    bits: u8,
    jpeg_quality: u8,
) -> Result<(), sharphdr::Error> {
    let fmt = ldr_format(path).ok_or_else(|| {
        sharphdr::Error::InvalidParameter(format!(
            "{}: expected a .png, .jpg or .tif output",
            path.display()
        ))
    })?;
    let (w, h) = (display.width() as u32, display.height() as u32);
    let enc_err =
        |e: image::ImageError| sharphdr::Error::input(path, format!("cannot encode: {e}"));
    write_atomic(path, |tmp| {
        if bits == 16 {
            let data = tonemap::encode_u16(display, enc);
            let buf = image::ImageBuffer::<image::Rgb<u16>, _>::from_raw(w, h, data)
                .expect("buffer size");
            let f = if fmt == LdrFormat::Tiff {
                image::ImageFormat::Tiff
            } else {
                image::ImageFormat::Png
            };
            buf.save_with_format(tmp, f).map_err(enc_err)
        } else {
            let data = tonemap::encode_u8(display, enc);
            let buf =
                image::ImageBuffer::<image::Rgb<u8>, _>::from_raw(w, h, data).expect("buffer size");
            match fmt {
                LdrFormat::Jpeg => {
                    let file =
                        std::fs::File::create(tmp).map_err(|e| sharphdr::Error::io(tmp, e))?;
                    let mut wtr = std::io::BufWriter::new(file);
                    let mut e =
                        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut wtr, jpeg_quality);
                    e.encode_image(&buf).map_err(enc_err)?;
                    use std::io::Write;
                    wtr.flush().map_err(|e| sharphdr::Error::io(tmp, e))
                }
                LdrFormat::Png => buf
                    .save_with_format(tmp, image::ImageFormat::Png)
                    .map_err(enc_err),
                LdrFormat::Tiff => buf
                    .save_with_format(tmp, image::ImageFormat::Tiff)
                    .map_err(enc_err),
            }
        }
    })
}

/// The EXIF for the display image: software, plus what an EXR written by `sharphdr merge`
/// records (camera make and model, lens, capture date, the merged exposure range in
/// `comments`). Other HDR files, or EXRs without these attributes, give the software only.
pub fn exif_of_input(input: &Path) -> crate::metadata::ExifBlock {
    let mut block = crate::metadata::ExifBlock {
        software: Some(format!("sharphdr {}", env!("CARGO_PKG_VERSION"))),
        ..Default::default()
    };
    let is_exr = input
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("exr"));
    if !is_exr {
        return block;
    }
    // the pixels were read already, so the header parses; a failure here only loses metadata
    let Ok(meta) = exr::meta::MetaData::read_from_file(input, false) else {
        return block;
    };
    let Some(header) = meta.headers.first() else {
        return block;
    };
    let attrs = &header.own_attributes;
    let text = |t: &exr::meta::attribute::Text| t.to_string();
    // custom attributes: their own (the first one written), or packed as "key=value" texts
    let packed: Vec<String> = match attrs.other.get(&exr::meta::attribute::Text::from(
        sharphdr::io::write::METADATA_ATTRIBUTE,
    )) {
        Some(exr::meta::attribute::AttributeValue::TextVector(v)) => v.iter().map(text).collect(),
        _ => Vec::new(),
    };
    let other = |k: &str| match attrs.other.get(&exr::meta::attribute::Text::from(k)) {
        Some(exr::meta::attribute::AttributeValue::Text(t)) => Some(text(t)),
        _ => packed.iter().find_map(|kv| {
            kv.strip_prefix(k)
                .and_then(|r| r.strip_prefix('='))
                .map(str::to_string)
        }),
    };
    block.make = other("cameraMake");
    block.model = other("cameraModel");
    block.lens = other("lensModel");
    block.datetime = attrs
        .capture_date
        .as_ref()
        .map(text)
        .or_else(|| other("capDate"));
    block.description = attrs.comments.as_ref().map(text);
    if let Some(s) = &attrs.software_name {
        block.software = Some(format!(
            "{}; tone-mapped by sharphdr {}",
            text(s),
            env!("CARGO_PKG_VERSION")
        ));
    }
    block
}

pub fn run(a: Args) -> Result<(), Failure> {
    let fmt = ldr_format(&a.output).ok_or_else(|| {
        usage(format!(
            "{}: cannot write a display image with this extension; expected .png, .jpg or .tif",
            a.output.display()
        ))
    })?;
    if let Some(d) = a.output.parent().filter(|d| !d.as_os_str().is_empty()) {
        if !d.is_dir() {
            return Err(usage(format!(
                "{}: the folder {} does not exist",
                a.output.display(),
                d.display()
            )));
        }
    }
    let bits = a
        .bits
        .unwrap_or(if fmt == LdrFormat::Tiff { 16 } else { 8 });
    if bits != 8 && bits != 16 {
        return Err(usage(format!("--bits {bits}: expected 8 or 16")));
    }
    if bits == 16 && fmt == LdrFormat::Jpeg {
        return Err(usage(
            "--bits 16: JPEG holds 8 bits only; write .png or .tif",
        ));
    }
    if !(1..=100).contains(&a.quality) {
        return Err(usage(format!("--quality {}: expected 1 to 100", a.quality)));
    }
    let enc = match a.gamma {
        Some(g) => {
            in_range("gamma", g, 0.0, 10.0, true)?;
            Encoding::Gamma(g)
        }
        None => Encoding::Srgb,
    };
    let op = a.operator()?;
    let mut rep = Reporter::new(a.quiet);
    let mut img = rep.time("read", || sharphdr::io::read_radiance(&a.input))?;
    if let Some(nf) = tonemap::find_nonfinite(&img) {
        match a.nonfinite {
            NonFinitePolicy::Error => {
                return Err(sharphdr::Error::input(
                    &a.input,
                    format!(
                    "{nf}; expected finite radiance (pass --nonfinite clean to paint them black)"
                ),
                )
                .into())
            }
            NonFinitePolicy::Clean => {
                tonemap::clean_nonfinite(&mut img);
                rep.warn(format!("{}: {nf}; painted black", a.input.display()));
            }
        }
    }
    let display = rep.time("tonemap", || op.apply(&img));
    rep.time("write", || {
        write_display(&a.output, &display, enc, bits, a.quality)?;
        crate::metadata::embed_file(&a.output, &exif_of_input(&a.input))
    })?;
    if a.timings {
        eprint!("{}", rep.timings_table());
    }
    Ok(())
}
