//! What `merge` offers around the core: progress and `--timings`, `--plots DIR` (with
//! `--truth`), `--html FILE`. The merge command flattens [`ExtraArgs`] into its arguments,
//! passes [`Reporter::callback`] to `sharphdr::reconstruct`, and calls [`finish`] at the end.
use crate::html::{self, Report, ReportFrame};
use crate::plots::{self, KernelTile, PlotInput};
use crate::progress::Reporter;
use crate::{usage, Failure};
use sharphdr::{Bracket, Reconstruction};
use std::path::{Path, PathBuf};

/// Options shared by the commands that run the pipeline.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct ExtraArgs {
    /// Write PNG plots into this folder (created if missing): response.png (per channel, log2
    /// exposure against code), kernels.png (one per frame, with exposure time),
    /// convergence.png (deblur energy per iteration), trusted.png (the frame each pixel
    /// trusted most).
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// `simulate`'s truth.json: overlay the true response on the response plot.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Write a self-contained HTML report (images inlined): preview, classic vs sharp crops at
    /// 100 %, plots, frames with exposure and alignment, timings, warnings.
    #[arg(long, value_name = "FILE")]
    pub html: Option<PathBuf>,
    /// No progress bars and no warnings on stderr (errors are still printed).
    #[arg(short, long)]
    pub quiet: bool,
    /// Print a per-stage timing table (milliseconds, share) on stderr at the end.
    #[arg(long)]
    pub timings: bool,
}

impl ExtraArgs {
    /// Checks the paths before any work is done (usage errors, exit 2).
    pub fn validate(&self) -> Result<(), Failure> {
        if let Some(p) = &self.html {
            let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
            if !ext.eq_ignore_ascii_case("html") && !ext.eq_ignore_ascii_case("htm") {
                return Err(usage(format!(
                    "--html {}: expected a .html file",
                    p.display()
                )));
            }
            if let Some(d) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                if !d.is_dir() {
                    return Err(usage(format!(
                        "--html {}: the folder {} does not exist",
                        p.display(),
                        d.display()
                    )));
                }
            }
        }
        if let Some(d) = &self.plots {
            if d.exists() && !d.is_dir() {
                return Err(usage(format!("--plots {}: not a folder", d.display())));
            }
        }
        if let Some(t) = &self.truth {
            if !t.is_file() {
                return Err(usage(format!("--truth {}: no such file", t.display())));
            }
        }
        Ok(())
    }

    /// The progress reporter these options ask for.
    pub fn reporter(&self) -> Reporter {
        Reporter::new(self.quiet)
    }
}

/// What the report says about one input frame, taken from the bracket before
/// `reconstruct` consumes it (sorted order, short to long).
#[derive(Clone, Debug)]
pub struct FrameInfo {
    pub path: PathBuf,
    /// Exposure time, seconds.
    pub time: f64,
    /// Where the time came from, as the JSON report spells it.
    pub time_source: String,
}

/// [`FrameInfo`] for every frame of `b`, in its (sorted) order.
pub fn frame_infos(b: &Bracket) -> Vec<FrameInfo> {
    b.frames()
        .iter()
        .map(|f| FrameInfo {
            path: f.path.clone(),
            time: f.time.0,
            time_source: serde_json::to_value(f.time_source)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default(),
        })
        .collect()
}

/// The plot inputs for a reconstruction.
fn plot_input<'a>(
    rec: &'a Reconstruction,
    frames: &'a [FrameInfo],
    truth: Option<&'a [f64]>,
    times: &'a [f64],
    energy: &'a [f64],
) -> PlotInput<'a> {
    let kernels: Vec<KernelTile> = rec
        .kernels
        .iter()
        .zip(frames)
        .map(|(k, f)| (k.data(), k.size(), f.time))
        .collect();
    PlotInput {
        curve: Some(&rec.response),
        truth,
        kernels,
        energy,
        trusted: Some(&rec.trusted),
        times,
    }
}

/// After the pipeline: writes `--plots`, `--html`, prints `--timings`. `preview` is the
/// preview's RGB when the caller made one (it is made here otherwise, for the page).
pub fn finish(
    x: &ExtraArgs,
    rep: &mut Reporter,
    rec: &Reconstruction,
    frames: &[FrameInfo],
    output: &Path,
) -> Result<(), Failure> {
    let truth = match &x.truth {
        Some(p) => Some(plots::read_truth_curve(p)?),
        None => None,
    };
    let times: Vec<f64> = frames.iter().map(|f| f.time).collect();
    let energy: Vec<f64> = rec.iterations.iter().map(|i| i.energy).collect();
    let mut plot_files = Vec::new();
    if let Some(dir) = &x.plots {
        let input = plot_input(rec, frames, truth.as_deref(), &times, &energy);
        plot_files = rep.time("plots", || plots::write_plots(dir, &input))?;
    }
    if let Some(page) = &x.html {
        let t0 = std::time::Instant::now();
        rep.start("html", 0);
        let plots = if plot_files.is_empty() {
            let input = plot_input(rec, frames, truth.as_deref(), &times, &energy);
            in_memory_plots(&input)
        } else {
            html::plots_from_files(&plot_files)
        };
        let (w, h) = (rec.radiance.width(), rec.radiance.height());
        let prev = sharphdr::tonemap::preview(&rec.radiance);
        let (pw, ph, small) = html::downscale(w, h, &prev, 1200);
        let crops = rec
            .classic
            .as_ref()
            .map(|c| html::crop_pair(c, &rec.radiance, 256));
        let report_frames = frames
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let t = rec.alignment.get(i).cloned().unwrap_or_default();
                ReportFrame {
                    file: f.path.display().to_string(),
                    time: f.time,
                    time_source: f.time_source.clone(),
                    dx: t.dx,
                    dy: t.dy,
                    theta_deg: t.theta_deg,
                    reference: i == rec.reference,
                    thumbnail: html::thumbnail_from_file(&f.path, 240),
                }
            })
            .collect();
        let mut timings = rep.timings();
        if timings.is_empty() {
            timings = rec
                .timings
                .iter()
                .map(|(k, v)| (k.to_string(), *v))
                .collect();
        }
        let report = Report {
            title: output.display().to_string(),
            preview: Some(html::jpeg_bytes(pw, ph, &small)),
            crops,
            plots,
            frames: report_frames,
            timings,
            warnings: rec.warnings.clone(),
            settings: Vec::new(),
        };
        html::write(page, &report)?;
        rep.finish("html", t0.elapsed().as_secs_f64() * 1e3);
    }
    if x.timings {
        eprint!("{}", rep.timings_table());
    }
    Ok(())
}

fn in_memory_plots(input: &PlotInput) -> Vec<(String, Vec<u8>)> {
    let mut v = Vec::new();
    if let Some(c) = input.curve {
        v.push((
            "Camera response per channel".to_string(),
            plots::response_plot(c, input.truth).to_png(),
        ));
    }
    if !input.kernels.is_empty() {
        v.push((
            "Blur kernel per frame".to_string(),
            plots::kernels_montage(&input.kernels).to_png(),
        ));
    }
    if !input.energy.is_empty() {
        v.push((
            "Deblur energy per iteration".to_string(),
            plots::convergence_plot(input.energy).to_png(),
        ));
    }
    if let Some(t) = input.trusted {
        v.push((
            "Frame trusted most per pixel".to_string(),
            plots::trusted_map(t, input.times, 1200).to_png(),
        ));
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small synthetic bracket (smooth field + texture, gamma 2.2), as PNGs.
    pub(crate) fn write_bracket(dir: &Path, times: &[f64], w: u32, h: u32) -> Vec<PathBuf> {
        times
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                let img = image::RgbImage::from_fn(w, h, |x, y| {
                    let e = 0.02
                        * (1.0 + 30.0 * (x as f64 / w as f64))
                        * (1.2 + ((x as f64 * 0.7).sin() * (y as f64 * 0.45).cos()));
                    let px = |k: f64| {
                        let v = (e * k * t * 8.0).clamp(0.0, 1.0).powf(1.0 / 2.2);
                        (v * 255.0).round() as u8
                    };
                    image::Rgb([px(0.9), px(1.0), px(0.8)])
                });
                let p = dir.join(format!("f{i}.png"));
                img.save(&p).unwrap();
                p
            })
            .collect()
    }

    #[test]
    fn finish_writes_plots_html_and_uses_the_reporter() {
        let d = tempfile::tempdir().unwrap();
        let times = [0.25, 1.0, 4.0];
        let files = write_bracket(d.path(), &times, 96, 64);
        let secs: Vec<sharphdr::Seconds> = times.iter().map(|&t| sharphdr::Seconds(t)).collect();
        let bracket = sharphdr::io::load_bracket(&files, Some(&secs)).unwrap();
        let frames = frame_infos(&bracket);
        let x = ExtraArgs {
            plots: Some(d.path().join("plots")),
            html: Some(d.path().join("r.html")),
            timings: false,
            quiet: true,
            truth: None,
        };
        x.validate().unwrap();
        let mut rep = x.reporter();
        let params = sharphdr::Params {
            deblur: Some(sharphdr::deblur::DeblurParams {
                kernel_size: 5,
                max_iterations: 2,
                ..Default::default()
            }),
            ..Default::default()
        };
        let rec = sharphdr::reconstruct(bracket, &params, &mut rep.callback()).unwrap();
        // the library's stage events reached the reporter
        let names: Vec<String> = rep.timings().into_iter().map(|t| t.0).collect();
        for s in ["align", "response", "merge"] {
            assert!(names.iter().any(|n| n == s), "{s} missing from {names:?}");
        }
        finish(&x, &mut rep, &rec, &frames, Path::new("out.exr")).unwrap();
        for p in ["response.png", "trusted.png"] {
            assert!(d.path().join("plots").join(p).is_file(), "{p}");
        }
        if !rec.kernels.is_empty() {
            assert!(d.path().join("plots/kernels.png").is_file());
        }
        let page = std::fs::read_to_string(d.path().join("r.html")).unwrap();
        assert!(page.contains("f0.png") && page.contains("1/4 s") && page.contains("Timings"));
        let n_img = page.matches("<img ").count();
        // preview + plots + a thumbnail per frame (+ 2 crops when there is a classic result)
        let expected = 1
            + 2
            + usize::from(!rec.kernels.is_empty())
            + usize::from(!rec.iterations.is_empty())
            + 3
            + 2 * usize::from(rec.classic.is_some());
        assert_eq!(n_img, expected);
    }

    #[test]
    fn validate_rejects_bad_paths() {
        let bad = [
            ExtraArgs {
                html: Some("r.txt".into()),
                ..Default::default()
            },
            ExtraArgs {
                html: Some("/no/such/dir/r.html".into()),
                ..Default::default()
            },
            ExtraArgs {
                truth: Some("/no/such/truth.json".into()),
                ..Default::default()
            },
        ];
        for x in bad {
            let e = x.validate().unwrap_err();
            assert_eq!(e.code, 2);
        }
    }
}
