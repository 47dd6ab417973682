//! `sharphdr merge`: load, align, recover the response, merge, write.
use crate::{usage, Failure};
use anyhow::Context;
use sharphdr::io;
use sharphdr::{Params, ResponseCurve};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    pub extras: crate::extras::ExtraArgs,
    /// The bracket's frames (JPEG, PNG, TIFF; 8 or 16 bit; any order).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    /// Output HDR image: .exr, .hdr or .pfm.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Exposure times in seconds, comma-separated, in the order of IMAGES (overrides EXIF):
    /// 1/30,1/8,0.5
    #[arg(long)]
    pub times: Option<String>,
    /// Index into IMAGES of the reference frame (default: the middle exposure).
    #[arg(long)]
    pub reference: Option<usize>,
    /// Tone-mapped preview, .png or .jpg.
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// Write the response curve as CSV (code,red,green,blue; linear relative exposure per code;
    /// green at code 128 = 1).
    #[arg(long)]
    pub response: Option<PathBuf>,
    /// Use this response CSV instead of recovering one.
    #[arg(long = "response-in")]
    pub response_in: Option<PathBuf>,
    /// Write a JSON report: frames, alignment, per-stage milliseconds, warnings.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Use this alignment instead of estimating one: a JSON array of {"dx", "dy",
    /// "theta_deg"}, one per image in the order of IMAGES (the convention of the report), or a
    /// report written by --report (its "frames" and "alignment" are matched to IMAGES by index).
    #[arg(long = "alignment-in", value_name = "FILE")]
    pub alignment_in: Option<PathBuf>,
    /// Skip alignment (tripod brackets).
    #[arg(long = "no-align")]
    pub no_align: bool,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed for every random choice (response samples; sets response.seed and deblur.seed).
    /// Integer, default 0 (or the value from --params).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Write 32-bit float EXR instead of half.
    #[arg(long)]
    pub float: bool,
    /// EXR compression (all lossless): `none` (the default: fastest; 18 MB for 2000x1500
    /// half RGB), `rle` (about 2x the write time, a sixth smaller on a merged hand-held
    /// bracket), `zip` or `piz` (smaller, about 10x the write time).
    #[arg(
        long = "exr-compression",
        value_enum,
        default_value = "none",
        value_name = "METHOD"
    )]
    pub exr_compression: ExrCompressionArg,
    /// Keep the classic (non-deblurred) result: skip the joint deblurring, the default
    /// (overrides --method; about 20x faster).
    #[arg(long = "no-deblur")]
    pub no_deblur: bool,
    /// The joint deblurring's method (deblurring is on by default; it costs 10-30x the
    /// classic merge; where its result strays from the merge, the merge is kept with a
    /// warning): `default` (weighted, gradient-domain; the default) or `paper` (Lu et al.
    /// 2009 as written, for reference; also sets deblur.max_iterations to 12).
    #[arg(long, value_enum)]
    pub method: Option<MethodArg>,
    /// Side of the blur kernels in pixels (odd, 3..=101, smaller than the image). Default 31
    /// (or the value from --params).
    #[arg(long = "kernel-size")]
    pub kernel_size: Option<usize>,
    /// Parameter preset: `fast` (2 deblur iterations, 256 px crop, shorter solves),
    /// `balanced` (the library defaults), `best` (balanced with a longer final solve and more
    /// response samples). --params and explicit flags go on top. Default balanced.
    #[arg(long, value_enum)]
    pub preset: Option<crate::params::Preset>,
    /// TOML parameter file loaded on top of --preset (see --help for every key).
    #[arg(long, value_name = "FILE.toml", long_help = crate::params::help_text())]
    pub params: Option<PathBuf>,
    /// Write the estimated kernels into this folder (created if missing): `kernel-<i>.png`
    /// (scaled to the maximum, enlarged) and kernels.json (raw values, size, centroid).
    #[arg(long)]
    pub kernels: Option<PathBuf>,
    /// Non-blind deconvolution: use these kernels instead of estimating them (a kernels.json
    /// as --kernels writes it: one entry per frame, short to long exposure, each with "size"
    /// (odd) and "taps" (size x size, row-major, non-negative; normalised to sum 1)). The
    /// final full-resolution solve of the default method runs with them; the response is not
    /// re-fitted and the guard against a straying result does not apply.
    #[arg(long = "kernels-in", value_name = "FILE")]
    pub kernels_in: Option<PathBuf>,
    /// Memory budget: a bracket whose estimated peak exceeds it is refused before decoding
    /// its pixels, with the estimate; within it, frames are kept compact and merged strip by
    /// strip. Bytes with an optional suffix K, M, G, T (powers of 1024, "iB"/"B" optional).
    /// Default 4GiB: a quarter of a 16 GiB laptop, leaving room for the system, a browser and
    /// a second run (seven 24-megapixel JPEGs peak at about 0.85 GiB).
    #[arg(long = "max-memory", default_value = "4GiB", value_name = "BYTES")]
    pub max_memory: String,
    /// Largest accepted frame, in pixels (width x height): larger frames are refused from
    /// their header, before decoding (decompression bombs). Default 200000000 (200 MP).
    #[arg(long = "max-pixels", default_value_t = sharphdr::io::MAX_PIXELS, value_name = "N")]
    pub max_pixels: usize,
}

/// `--exr-compression`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExrCompressionArg {
    None,
    Rle,
    Zip,
    Piz,
}

impl From<ExrCompressionArg> for io::ExrCompression {
    fn from(a: ExrCompressionArg) -> Self {
        match a {
            ExrCompressionArg::None => io::ExrCompression::None,
            ExrCompressionArg::Rle => io::ExrCompression::Rle,
            ExrCompressionArg::Zip => io::ExrCompression::Zip,
            ExrCompressionArg::Piz => io::ExrCompression::Piz,
        }
    }
}

/// `--method`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum MethodArg {
    Default,
    Paper,
}

fn check_ext(path: &Path, allowed: &[&str], what: &str) -> Result<(), Failure> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    if !allowed.contains(&ext.as_str()) {
        return Err(usage(format!(
            "{}: cannot write {what} with extension {:?}; expected one of {}",
            path.display(),
            ext,
            allowed.join(", ")
        )));
    }
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    if let Some(d) = dir {
        if d.exists() && !d.is_dir() {
            return Err(usage(format!(
                "{}: {} is not a folder",
                path.display(),
                d.display()
            )));
        }
        if !d.is_dir() {
            return Err(usage(format!(
                "{}: the folder {} does not exist",
                path.display(),
                d.display()
            )));
        }
    }
    Ok(())
}

/// Reads `--kernels-in` (see [`Args::kernels_in`]): a kernels.json with one kernel per frame,
/// in the bracket's sorted order (short to long; an entry's "frame" field, where present,
/// gives its place).
fn read_kernels(p: &Path, n: usize) -> Result<Vec<sharphdr::deblur::Kernel>, Failure> {
    use sharphdr::deblur::Kernel;
    let bad = |msg: String| Failure::from(sharphdr::Error::input(p, msg));
    let text = std::fs::read_to_string(p).map_err(|e| Failure::from(sharphdr::Error::io(p, e)))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(format!("not valid JSON ({e})")))?;
    let Some(items) = v.get("kernels").and_then(|k| k.as_array()) else {
        return Err(bad(
            "expected an object with a \"kernels\" array (as --kernels writes it)".into(),
        ));
    };
    if items.len() != n {
        return Err(bad(format!(
            "{} kernels for {n} images (expected one per image, short to long exposure)",
            items.len()
        )));
    }
    let mut out: Vec<Option<Kernel>> = vec![None; n];
    for (j, item) in items.iter().enumerate() {
        let slot = match item.get("frame") {
            None => j,
            Some(f) => match f.as_u64() {
                Some(i) if (i as usize) < n => i as usize,
                _ => return Err(bad(format!("kernel {j}: \"frame\" must be 0..{}", n - 1))),
            },
        };
        let size = item
            .get("size")
            .and_then(|s| s.as_u64())
            .filter(|&s| s % 2 == 1 && s <= 101)
            .ok_or_else(|| bad(format!("kernel {j}: expected an odd \"size\" 1..=101")))?
            as usize;
        let taps: Vec<f32> = item
            .get("taps")
            .and_then(|t| t.as_array())
            .ok_or_else(|| bad(format!("kernel {j}: expected a \"taps\" array")))?
            .iter()
            .map(|t| {
                t.as_f64()
                    .filter(|v| v.is_finite() && *v >= 0.0)
                    .map(|v| v as f32)
            })
            .collect::<Option<Vec<f32>>>()
            .ok_or_else(|| bad(format!("kernel {j}: taps must be finite numbers >= 0")))?;
        if taps.len() != size * size {
            return Err(bad(format!(
                "kernel {j}: {} taps (expected size x size = {})",
                taps.len(),
                size * size
            )));
        }
        if taps.iter().map(|&t| t as f64).sum::<f64>() <= 0.0 {
            return Err(bad(format!("kernel {j}: the taps sum to 0")));
        }
        if out[slot].is_some() {
            return Err(bad(format!("kernel {j}: frame {slot} given twice")));
        }
        out[slot] = Some(Kernel::from_taps(size, taps));
    }
    Ok(out
        .into_iter()
        .map(|k| k.expect("every slot filled: n entries, no repeats"))
        .collect())
}

/// Reads `--alignment-in` (see [`Args::alignment_in`]) into one motion per frame in the
/// bracket's sorted order.
fn read_alignment(
    p: &Path,
    bracket: &sharphdr::Bracket,
) -> Result<Vec<sharphdr::align::Transform>, Failure> {
    use sharphdr::align::Transform;
    let bad = |msg: String| Failure::from(sharphdr::Error::input(p, msg));
    let text = std::fs::read_to_string(p).map_err(|e| Failure::from(sharphdr::Error::io(p, e)))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(format!("not valid JSON ({e})")))?;
    let n = bracket.frames().len();
    let parse = |x: &serde_json::Value| -> Result<Transform, Failure> {
        serde_json::from_value::<Transform>(x.clone()).map_err(|e| {
            bad(format!(
                "expected {{\"dx\": .., \"dy\": .., \"theta_deg\": ..}} per frame ({e})"
            ))
        })
    };
    // per IMAGES index
    let mut by_index: Vec<Option<Transform>> = vec![None; n];
    match &v {
        serde_json::Value::Array(items) => {
            if items.len() != n {
                return Err(bad(format!(
                    "{} motions for {n} images (expected one per image, in the order of IMAGES)",
                    items.len()
                )));
            }
            for (slot, x) in by_index.iter_mut().zip(items) {
                *slot = Some(parse(x)?);
            }
        }
        serde_json::Value::Object(o) => {
            let (Some(serde_json::Value::Array(frames)), Some(serde_json::Value::Array(al))) =
                (o.get("frames"), o.get("alignment"))
            else {
                return Err(bad(
                    "expected a JSON array of motions or a report with \"frames\" and \"alignment\""
                        .into(),
                ));
            };
            if frames.len() != n || al.len() != n {
                return Err(bad(format!(
                    "the report has {} frames and {} motions for {n} images",
                    frames.len(),
                    al.len()
                )));
            }
            for (f, x) in frames.iter().zip(al) {
                let i = f
                    .get("index")
                    .and_then(|i| i.as_u64())
                    .filter(|&i| (i as usize) < n)
                    .ok_or_else(|| bad("a frame without a valid \"index\"".into()))?
                    as usize;
                by_index[i] = Some(parse(x)?);
            }
        }
        _ => {
            return Err(bad(
                "expected a JSON array of motions or a report with \"frames\" and \"alignment\""
                    .into(),
            ))
        }
    }
    bracket
        .frames()
        .iter()
        .map(|f| by_index[f.index].ok_or_else(|| bad(format!("no motion for image {}", f.index))))
        .collect()
}

pub fn run(a: Args) -> Result<(), Failure> {
    a.extras.validate()?;
    let mut rep = a.extras.reporter();
    check_ext(&a.output, &["exr", "hdr", "pfm"], "an HDR image")?;
    if let Some(p) = &a.preview {
        check_ext(p, &["png", "jpg", "jpeg"], "a preview")?;
    }
    if let Some(p) = &a.response {
        check_ext(p, &["csv"], "a response curve")?;
    }
    if let Some(p) = &a.report {
        check_ext(p, &["json"], "a report")?;
    }
    crate::init_threads(a.threads)?;
    let times = match &a.times {
        Some(s) => {
            let t = io::parse_times(s).map_err(|e| usage(format!("--times: {e}")))?;
            if t.len() != a.images.len() {
                return Err(usage(format!(
                    "--times has {} value(s) for {} image(s); give one per image, in order",
                    t.len(),
                    a.images.len()
                )));
            }
            Some(t)
        }
        None => None,
    };
    if let Some(r) = a.reference {
        if r >= a.images.len() {
            return Err(usage(format!(
                "--reference {r} is out of range: expected 0..{} (an index into IMAGES)",
                a.images.len().saturating_sub(1)
            )));
        }
    }

    if let Some(k) = a.kernel_size {
        if k % 2 == 0 || !(3..=101).contains(&k) {
            return Err(usage(format!(
                "--kernel-size {k}: expected an odd number 3..=101"
            )));
        }
    }
    let preset = a.preset.unwrap_or_default();
    let mut settings = crate::params::Settings::preset(preset);
    if let Some(p) = &a.params {
        settings = settings.load_over(p)?;
    }
    if a.no_align {
        if a.alignment_in.is_some() {
            return Err(usage(
                "--alignment-in and --no-align exclude each other (give one)".to_string(),
            ));
        }
        settings.stages.align = false;
    }
    if a.no_deblur {
        settings.stages.deblur = false;
    }
    if let Some(seed) = a.seed {
        settings.response.seed = seed;
        settings.deblur.seed = seed;
    }
    if a.method.is_some() {
        settings.stages.deblur = true;
    }
    if a.no_deblur {
        settings.stages.deblur = false;
    }
    match a.method {
        Some(MethodArg::Paper) => {
            let paper = sharphdr::deblur::DeblurParams::paper();
            settings.deblur.method = paper.method;
            settings.deblur.max_iterations = paper.max_iterations;
        }
        Some(MethodArg::Default) => {
            settings.deblur.method = sharphdr::deblur::Method::Default;
        }
        None => {}
    }
    if let Some(k) = a.kernel_size {
        settings.deblur.kernel_size = k;
    }
    if a.kernels_in.is_some() {
        if !settings.stages.deblur {
            return Err(usage(
                "--kernels-in and --no-deblur exclude each other (the given kernels are used by \
                 the deblurring's solve)"
                    .to_string(),
            ));
        }
        if settings.deblur.method != sharphdr::deblur::Method::Default {
            return Err(usage(
                "--kernels-in works with --method default only".to_string(),
            ));
        }
    }
    // checked even when deblurring is off: a bad value in a parameter file is a usage error
    settings
        .deblur
        .validate()
        .map_err(|e| usage(format!("deblur parameters: {e}")))?;
    let settings = settings;
    let kernel_size = settings.deblur.kernel_size;
    if let Some(d) = a.kernels.as_ref().filter(|d| d.exists() && !d.is_dir()) {
        return Err(usage(format!("--kernels {}: not a folder", d.display())));
    }
    let deblur = settings.stages.deblur.then(|| settings.deblur.clone());

    let t_start = Instant::now();
    let max_memory = crate::bytes::parse_bytes(&a.max_memory).ok_or_else(|| {
        usage(format!(
            "--max-memory {:?}: expected a byte count such as 4GiB or 512M",
            a.max_memory
        ))
    })?;
    // the motions are estimated while the frames decode (the same estimates as the
    // pipeline's own, see pipeline::load_and_align), unless they are given or not wanted
    let align_request = (settings.stages.align && a.alignment_in.is_none()).then(|| {
        sharphdr::pipeline::AlignRequest {
            params: settings.align.clone(),
            reference: a.reference,
        }
    });
    let loaded = sharphdr::pipeline::load_and_align(
        &a.images,
        times.as_deref(),
        &io::Limits {
            max_pixels: a.max_pixels,
            ..io::Limits::default()
        },
        Some(max_memory),
        settings.stages.deblur,
        align_request.as_ref(),
        &crate::signal::cancel(),
    )?;
    crate::signal::check()?;
    let bracket = loaded.bracket;
    // decode: until the last frame was decoded; align: the estimates' time after it
    let (decode_ms, early_align_ms) = (loaded.decode_ms, loaded.align_ms);
    rep.record("decode", decode_ms);
    let frames_x = crate::extras::frame_infos(&bracket);

    let frames_info: Vec<serde_json::Value> = bracket
        .frames()
        .iter()
        .map(|f| {
            serde_json::json!({
                "file": f.path.display().to_string(),
                "index": f.index,
                "time": f.time.0,
                "exposure": f.exposure,
                "time_source": f.time_source,
                "bit_depth": f.bit_depth,
                // the EXIF orientation the frame was turned upright by (1: none)
                "orientation": f.orientation(),
            })
        })
        .collect();
    // a kernel must be smaller than the image; unused (not checked) without deblurring
    let side = bracket.width().min(bracket.height());
    if settings.stages.deblur && kernel_size >= side {
        let largest = if side % 2 == 0 { side - 1 } else { side - 2 };
        return Err(usage(format!(
            "--kernel-size {kernel_size}: expected an odd number at most {largest}, smaller than \
             the image ({}x{}); or leave deblurring off",
            bracket.width(),
            bracket.height()
        )));
    }
    let reference = a.reference.map(|r| {
        bracket
            .frames()
            .iter()
            .position(|f| f.index == r)
            .unwrap_or(0)
    });

    let response_in = match &a.response_in {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).map_err(|e| Failure::from(sharphdr::Error::io(p, e)))?;
            Some(ResponseCurve::from_csv(&text, p, bracket.n_channels())?)
        }
        None => None,
    };
    let (alignment_in, alignment_checks) = match &a.alignment_in {
        Some(p) => (Some(read_alignment(p, &bracket)?), None),
        None => (loaded.alignment, loaded.checks),
    };
    // the estimates made while loading are for their own reference (the same rule as below)
    let reference = if alignment_in.is_some() && a.alignment_in.is_none() {
        Some(loaded.reference)
    } else {
        reference
    };
    let kernels_in = match &a.kernels_in {
        Some(p) => Some(read_kernels(p, bracket.frames().len())?),
        None => None,
    };
    let params = Params {
        reference,
        no_align: !settings.stages.align,
        alignment_in,
        alignment_checks,
        response_in,
        deblur,
        kernels_in,
        align: settings.align.clone(),
        response: settings.response.clone(),
        max_memory: Some(max_memory),
    };
    let times_s: Vec<f64> = bracket.frames().iter().map(|f| f.time.0).collect();
    let exifs: Vec<Option<sharphdr::ExifInfo>> =
        bracket.frames().iter().map(|f| f.exif.clone()).collect();
    let cancel = crate::signal::cancel();
    if early_align_ms > 0.0 {
        rep.record("align", early_align_ms);
    }
    let mut rec =
        sharphdr::pipeline::reconstruct_with(bracket, &params, &mut rep.callback(), &cancel)?;
    rec.warnings = rec.warnings.into_iter().map(crate::hint::warning).collect();
    if let Some(t) = rec.timings.iter_mut().find(|t| t.0 == "align") {
        t.1 += early_align_ms;
    }

    let t0 = Instant::now();
    let attributes = vec![
        (
            "software".to_string(),
            format!("sharphdr {}", env!("CARGO_PKG_VERSION")),
        ),
        (
            "exposureTimes".to_string(),
            times_s
                .iter()
                .map(|t| format!("{t}"))
                .collect::<Vec<_>>()
                .join(","),
        ),
        ("comments".to_string(), crate::metadata::describe(&times_s)),
    ];
    let mut attributes = attributes;
    // the reference frame's camera, lens and capture time, for `tonemap` to carry on into
    // the display image's EXIF (capDate is the standard EXR attribute, "YYYY:MM:DD HH:MM:SS")
    if let Some(Some(ex)) = exifs.get(rec.reference) {
        for (k, v) in [
            ("cameraMake", &ex.make),
            ("cameraModel", &ex.model),
            ("lensModel", &ex.lens),
            ("capDate", &ex.datetime),
        ] {
            if let Some(v) = v {
                attributes.push((k.to_string(), v.clone()));
            }
        }
    }
    io::write::write_radiance_cancellable(
        &a.output,
        &rec.radiance,
        &io::WriteOptions {
            float32: a.float,
            compression: a.exr_compression.into(),
            attributes,
        },
        &cancel,
    )?;
    crate::signal::wrote(&a.output);
    let params_file = crate::params::params_path(&a.output);
    let header = format!(
        "sharphdr {} effective parameters of {} (preset {:?}{})\nload with: sharphdr merge ... --params {}",
        env!("CARGO_PKG_VERSION"),
        a.output.display(),
        preset,
        a.params
            .as_ref()
            .map(|p| format!(", --params {}", p.display()))
            .unwrap_or_default(),
        params_file.display()
    );
    let params_text = settings.to_toml(&header);
    let write_ms = t0.elapsed().as_secs_f64() * 1e3;
    rep.record("write", write_ms);
    // every further output: skipped once a signal came (whole files written so far stay)
    let write_text = |p: &Path, text: &str| -> Result<(), Failure> {
        io::write::atomic_write_cancellable(p, &cancel, |tmp| {
            std::fs::write(tmp, text.as_bytes()).map_err(|e| sharphdr::Error::io(tmp, e))
        })?;
        crate::signal::wrote(p);
        Ok(())
    };
    if let Some(p) = &a.preview {
        crate::signal::check()?;
        let t0 = Instant::now();
        let rgb = sharphdr::tonemap::preview(&rec.radiance);
        io::write_ldr(p, rec.radiance.width(), rec.radiance.height(), &rgb)?;
        let ex = exifs
            .get(rec.reference)
            .cloned()
            .flatten()
            .unwrap_or_default();
        let block = crate::metadata::ExifBlock {
            make: ex.make,
            model: ex.model,
            lens: ex.lens,
            datetime: ex.datetime,
            description: Some(crate::metadata::describe(&times_s)),
            software: Some(format!("sharphdr {}", env!("CARGO_PKG_VERSION"))),
            ..Default::default()
        };
        crate::metadata::embed_file(p, &block)?;
        crate::signal::wrote(p);
        rec.timings
            .push(("preview", t0.elapsed().as_secs_f64() * 1e3));
    }
    if let Some(d) = &a.kernels {
        if !rec.kernels.is_empty() {
            let exposures: Vec<f64> = times_s.clone();
            crate::signal::check()?;
            std::fs::create_dir_all(d).map_err(|e| Failure::from(sharphdr::Error::io(d, e)))?;
            sharphdr::deblur::write_kernels(d, &rec.kernels, &exposures)?;
            crate::signal::wrote(d);
        }
    }
    if let Some(p) = &a.response {
        write_text(p, &rec.response.to_csv())?;
    }
    if let Some(p) = &a.report {
        let mut stages = serde_json::Map::new();
        stages.insert("decode".into(), decode_ms.into());
        for (k, v) in &rec.timings {
            stages.insert((*k).into(), (*v).into());
        }
        stages.insert("write".into(), write_ms.into());
        stages.insert(
            "total".into(),
            (t_start.elapsed().as_secs_f64() * 1e3).into(),
        );
        let report = serde_json::json!({
            "software": format!("sharphdr {}", env!("CARGO_PKG_VERSION")),
            "output": a.output.display().to_string(),
            "reference": rec.reference,
            "frames": frames_info,
            "alignment": rec.alignment,
            // per frame: which candidate motion won and against what (null: the reference,
            // given motions, no alignment)
            "alignment_checks": rec.alignment_checks.iter().enumerate().map(|(i, c)| c.map(|c| {
                let chained = settings.align.chain_short && i + 1 < rec.reference;
                serde_json::json!({
                    "candidate": c.candidate.name(),
                    "against": if chained { i + 1 } else { rec.reference },
                    "score": c.score,
                    "identity_score": c.identity_score,
                    "z": c.z,
                    "confidence": c.confidence,
                    "usable": c.usable,
                    "tiles": c.tiles,
                    "verified": c.tiles >= sharphdr::align::verify::MIN_TILES,
                })
            })).collect::<Vec<_>>(),
            "milliseconds": stages,
            "warnings": rec.warnings,
            "deblur": if !settings.stages.deblur { serde_json::Value::Null } else {
                serde_json::json!({
                    "method": format!("{:?}", settings.deblur.method).to_lowercase(),
                    // given kernels keep their own size
                    "kernel_size": if a.kernels_in.is_some() {
                        rec.kernels.iter().map(|k| k.size()).max().unwrap_or(kernel_size)
                    } else {
                        kernel_size
                    },
                    "iterations": rec.iterations,
                    "low_frequency_change_stops": rec.deblur_check.map(|c| c.0),
                    "rejected": rec.deblur_check.map(|c| c.1),
                    "response_change_stops": rec.response_change,
                    "crop_low_frequency_change_stops": rec.crop_low_frequency_change,
                    "kernel_centroids": rec.kernels.iter().map(|k| k.centroid()).collect::<Vec<_>>(),
                    "kernels_in": a.kernels_in.as_ref().map(|p| p.display().to_string()),
                })
            },
        });
        let text = serde_json::to_string_pretty(&report).context("serialising the report")?;
        write_text(p, &text)?;
    }
    crate::signal::check()?;
    crate::extras::finish(&a.extras, &mut rep, &rec, &frames_x, &a.output)?;
    // The parameter file goes last: `batch` takes a bracket whose parameter file is at least
    // as new as its image and preview as finished, so an interrupted run never looks complete.
    write_text(&params_file, &params_text)?;
    Ok(())
}
