//! `sharphdr simulate`: render a synthetic hand-held bracket from a ground-truth HDR image
//! (frames, `times.txt`, `truth.json`, `gt.exr`), the forward model of `sharphdr::synth`.
use crate::{usage, Failure};
use sharphdr::io;
use sharphdr::synth::{self, Curve, SimParams};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Ground-truth radiance: .exr, .hdr or .pfm.
    pub gt: PathBuf,
    /// Output folder (created if missing): frame0..frameN-1, times.txt, truth.json, gt.exr.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Number of frames (2..=32); exposure times 2^(-9 + i * stops) s.
    #[arg(long, default_value_t = 5)]
    pub frames: usize,
    /// Stops between consecutive frames, (0, 8].
    #[arg(long, default_value_t = 1.0)]
    pub stops: f64,
    /// Camera response: dorf:K (DoRF curve K, 0..=200), srgb, gamma:G, or a response CSV
    /// (code,red,green,blue; linear exposure per code).
    #[arg(long, default_value = "dorf:50")]
    pub curve: String,
    /// Folder with dorf_201_brightness.txt and dorf_201_irradiance_axis.txt (default:
    /// $SHARPHDR_DORF_DIR, else ../shared/data/crf or shared/data/crf under the current folder).
    #[arg(long = "dorf-dir")]
    pub dorf_dir: Option<PathBuf>,
    /// Blur kernel files, one per frame, comma-separated (.txt matrix like Levin 2009's, or a
    /// one-channel image); `delta` for no blur.
    #[arg(long, conflicts_with = "shake")]
    pub kernels: Option<String>,
    /// Random camera-shake trajectories of these extents in pixels, one per frame,
    /// comma-separated (0 for no blur).
    #[arg(long)]
    pub shake: Option<String>,
    /// Largest random motion: shift in pixels (per axis) and rotation in degrees,
    /// DX_MAX,THETA_MAX. The reference (middle) frame never moves.
    #[arg(long, default_value = "8,0.5")]
    pub motion: String,
    /// Downscale (area averaging) so that the longer side is at most PX pixels.
    #[arg(long = "max-side")]
    pub max_side: Option<usize>,
    /// Seed of the motion, the noise and the shake trajectories.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// No sensor noise.
    #[arg(long = "no-noise")]
    pub no_noise: bool,
    /// Frame format: png, or jpg (quality 95, with EXIF ExposureTime, FNumber 8, ISO 100).
    #[arg(long, default_value = "png")]
    pub format: String,
    /// EXIF orientation of the frames (1 to 8; needs --format jpg): each frame is stored
    /// turned as a camera held that way stores it (6: a phone's portrait, the rows sideways)
    /// and tagged, so that it shows upright; gt.exr stays upright.
    #[arg(long, default_value_t = 1)]
    pub orientation: u16,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
}

fn parse_list(s: &str, what: &str) -> Result<Vec<f64>, Failure> {
    s.split(',')
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| usage(format!("--{what}: {t:?} is not a number in {s:?}")))
        })
        .collect()
}

fn dorf_dir(arg: &Option<PathBuf>) -> Result<PathBuf, Failure> {
    let candidates: Vec<PathBuf> = match arg {
        Some(d) => vec![d.clone()],
        None => std::env::var_os("SHARPHDR_DORF_DIR")
            .map(PathBuf::from)
            .into_iter()
            .chain([
                PathBuf::from("../shared/data/crf"),
                PathBuf::from("shared/data/crf"),
            ])
            .collect(),
    };
    candidates
        .iter()
        .find(|d| d.join("dorf_201_brightness.txt").is_file())
        .cloned()
        .ok_or_else(|| {
            usage(format!(
                "DoRF curve files not found in {}; pass --dorf-dir DIR holding \
                 dorf_201_brightness.txt and dorf_201_irradiance_axis.txt",
                candidates
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })
}

/// Parses `--curve`.
fn parse_curve(s: &str, dir: &Option<PathBuf>) -> Result<Curve, Failure> {
    let lower = s.to_ascii_lowercase();
    if lower == "srgb" {
        return Ok(Curve::srgb());
    }
    if let Some(k) = lower
        .strip_prefix("dorf:")
        .or_else(|| lower.strip_prefix("dorf"))
    {
        let k: usize = k
            .parse()
            .map_err(|_| usage(format!("--curve {s}: expected dorf:K with K in 0..=200")))?;
        let d = dorf_dir(dir)?;
        return Ok(Curve::dorf(
            k,
            &d.join("dorf_201_brightness.txt"),
            &d.join("dorf_201_irradiance_axis.txt"),
        )?);
    }
    if let Some(g) = lower
        .strip_prefix("gamma:")
        .or_else(|| lower.strip_prefix("gamma"))
    {
        let g: f64 = g
            .parse()
            .map_err(|_| usage(format!("--curve {s}: expected gamma:G with G a number")))?;
        return Ok(Curve::gamma(g)?);
    }
    if lower.ends_with(".csv") {
        return Ok(Curve::from_csv(Path::new(s))?);
    }
    Err(usage(format!(
        "--curve {s}: expected dorf:K, srgb, gamma:G or a .csv response"
    )))
}

/// `times.txt` spelling: `1/N` when 1/t is an integer, else decimal seconds.
fn fmt_time(t: f64) -> String {
    let inv = 1.0 / t;
    if t < 1.0 && (inv - inv.round()).abs() < 1e-9 * inv {
        format!("1/{}", inv.round() as u64)
    } else {
        format!("{t}")
    }
}

pub fn run(args: Args) -> Result<(), Failure> {
    match args.threads {
        Some(0) => Err(usage("--threads must be at least 1")),
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| usage(format!("--threads {n}: {e}")))?
            .install(|| render(args)),
        None => render(args),
    }
}

fn render(args: Args) -> Result<(), Failure> {
    let start = Instant::now();
    let fmt = args.format.to_ascii_lowercase();
    let ext = match fmt.as_str() {
        "png" => "png",
        "jpg" | "jpeg" => "jpg",
        _ => {
            return Err(usage(format!(
                "--format {}: expected png or jpg",
                args.format
            )))
        }
    };
    if !sharphdr::io::orient::is_valid(args.orientation) {
        return Err(usage(format!(
            "--orientation {}: expected an EXIF orientation from 1 to 8",
            args.orientation
        )));
    }
    if args.orientation != 1 && ext != "jpg" {
        return Err(usage(format!(
            "--orientation {} needs EXIF: expected --format jpg",
            args.orientation
        )));
    }
    let curve = parse_curve(&args.curve, &args.dorf_dir)?;
    let motion = parse_list(&args.motion, "motion")?;
    if motion.len() != 2 {
        return Err(usage(format!(
            "--motion {}: expected DX_MAX,THETA_MAX",
            args.motion
        )));
    }
    let kernels = if let Some(list) = &args.kernels {
        let files: Vec<&str> = list.split(',').map(str::trim).collect();
        if files.len() != args.frames {
            return Err(usage(format!(
                "--kernels has {} entries for {} frames; expected one per frame",
                files.len(),
                args.frames
            )));
        }
        files
            .iter()
            .map(|f| {
                if f.eq_ignore_ascii_case("delta") {
                    Ok(synth::delta_kernel())
                } else {
                    synth::load_kernel(Path::new(f))
                }
            })
            .collect::<Result<Vec<_>, _>>()?
    } else if let Some(list) = &args.shake {
        let lengths = parse_list(list, "shake")?;
        if lengths.len() != args.frames {
            return Err(usage(format!(
                "--shake has {} entries for {} frames; expected one per frame",
                lengths.len(),
                args.frames
            )));
        }
        if lengths.iter().any(|&l| !(0.0..=200.0).contains(&l)) {
            return Err(usage(format!(
                "--shake {list}: extents must be in 0..=200 px"
            )));
        }
        synth::shake_kernels(&lengths, args.seed)
    } else {
        Vec::new()
    };
    let gt = io::read_radiance(&args.gt)?;
    let read = start.elapsed();
    let params = SimParams {
        frames: args.frames,
        stops: args.stops,
        curve,
        kernels,
        max_shift_px: motion[0],
        max_theta_deg: motion[1],
        motion: None,
        noise: !args.no_noise,
        seed: args.seed,
        max_side: args.max_side,
    };
    let mut sim = synth::simulate(&gt, &params)?;
    let rendered = start.elapsed();

    let out = &args.output;
    std::fs::create_dir_all(out).map_err(|e| sharphdr::Error::io(out, e))?;
    for (i, fr) in sim.frames.iter().enumerate() {
        let name = format!("frame{i}.{ext}");
        synth::write_frame_oriented(
            &out.join(&name),
            sim.width,
            sim.height,
            &fr.rgb,
            fr.time,
            args.orientation,
        )?;
        sim.truth.frames[i].file = name;
    }
    io::write_radiance(
        &out.join("gt.exr"),
        &sim.gt,
        &io::WriteOptions {
            float32: true,
            // the ground truth is written once and kept: the smaller file
            compression: io::ExrCompression::Rle,
            ..Default::default()
        },
    )?;
    let times: Vec<String> = sim.times.iter().map(|&t| fmt_time(t)).collect();
    let times_txt = format!("{}\n", times.join(","));
    let tpath = out.join("times.txt");
    io::atomic_write(&tpath, |tmp| {
        std::fs::write(tmp, &times_txt).map_err(|e| sharphdr::Error::io(tmp, e))
    })?;
    sim.truth.gt = "gt.exr".into();
    sim.truth.source = args
        .gt
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let json = serde_json::to_string(&sim.truth).map_err(anyhow::Error::from)?;
    let jpath = out.join("truth.json");
    io::atomic_write(&jpath, |tmp| {
        std::fs::write(tmp, &json).map_err(|e| sharphdr::Error::io(tmp, e))
    })?;
    println!(
        "wrote {} frames {}x{} ({}) to {} (read {:.2} s, render {:.2} s, total {:.2} s)",
        sim.frames.len(),
        sim.width,
        sim.height,
        times.join(","),
        out.display(),
        read.as_secs_f64(),
        (rendered - read).as_secs_f64(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
