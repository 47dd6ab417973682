//! Reproducible settings: presets (`--preset fast|balanced|best`), parameter files
//! (`--params FILE.toml`, loaded on top of the preset) and the effective parameters written
//! beside the outputs (`<output stem>.params.toml`), which load back to the same result.
//!
//! The file mirrors the library's parameter structs: `[stages]` (which stages run),
//! `[align]` ([`sharphdr::AlignParams`]), `[response]` ([`sharphdr::ResponseParams`]) and
//! `[deblur]` ([`sharphdr::deblur::DeblurParams`]). Any subset of keys may be given; an
//! unknown key is a usage error naming the key and the file.
use crate::{usage, Failure};
use sharphdr::deblur::DeblurParams;
use sharphdr::{AlignParams, ResponseParams};
use std::path::{Path, PathBuf};

/// Which stages run.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stages {
    /// Align the frames (false for tripod brackets). Default true.
    pub align: bool,
    /// Run the joint deblurring after the merge (false: the classic result). Default true
    /// (`--no-deblur` turns it off).
    pub deblur: bool,
}

/// Every parameter of a merge, as written to and read from the TOML files.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    pub stages: Stages,
    pub align: AlignParams,
    pub response: ResponseParams,
    pub deblur: DeblurParams,
}

/// `--preset`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Preset {
    /// Two deblur iterations on a 256 px crop, shorter solves, 500 response samples.
    Fast,
    /// The library defaults.
    #[default]
    Balanced,
    /// The balanced deblurring with 24 final green steps instead of 12 and 2000 response
    /// samples (scores within noise of balanced on the dev evaluation brackets)
    Best,
}

impl From<Preset> for sharphdr::Preset {
    fn from(p: Preset) -> sharphdr::Preset {
        match p {
            Preset::Fast => sharphdr::Preset::Fast,
            Preset::Balanced => sharphdr::Preset::Balanced,
            Preset::Best => sharphdr::Preset::Best,
        }
    }
}

impl Settings {
    /// The parameters of a preset: the library's [`sharphdr::Preset::params`] (every stage
    /// on; `--no-align` and `--no-deblur` turn stages off).
    pub fn preset(p: Preset) -> Settings {
        let lib = sharphdr::Preset::from(p).params();
        Settings {
            stages: Stages {
                align: !lib.no_align,
                deblur: lib.deblur.is_some(),
            },
            align: lib.align,
            response: lib.response,
            deblur: lib.deblur.unwrap_or_default(),
        }
    }

    /// Reads a parameter file on top of `self`. Errors (usage, exit 2): unreadable file, bad
    /// TOML, an unknown section or key (named with the file), a value of the wrong type.
    pub fn load_over(&self, path: &Path) -> Result<Settings, Failure> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| usage(format!("--params {}: cannot read it ({e})", path.display())))?;
        self.parse_over(&text, path)
    }

    /// [`Settings::load_over`] on the file's text (`path` names it in messages).
    pub fn parse_over(&self, text: &str, path: &Path) -> Result<Settings, Failure> {
        let file: toml::Table = toml::from_str(text).map_err(|e| {
            usage(format!(
                "--params {}: not valid TOML: {}",
                path.display(),
                e.message()
            ))
        })?;
        let mut base = toml::Value::try_from(self)
            .map_err(|e| usage(format!("cannot represent the parameters as TOML: {e}")))?;
        let toml::Value::Table(base_t) = &mut base else {
            unreachable!("Settings serialises to a table")
        };
        overlay(base_t, &file, "", path)?;
        Settings::deserialize_value(base, path)
    }

    fn deserialize_value(v: toml::Value, path: &Path) -> Result<Settings, Failure> {
        use serde::Deserialize;
        Settings::deserialize(v)
            .map_err(|e| usage(format!("--params {}: {}", path.display(), e.message())))
    }

    /// The TOML text of every parameter, with a header comment.
    pub fn to_toml(&self, header: &str) -> String {
        let body = toml::to_string(self).expect("parameters serialise to TOML");
        let mut s = String::new();
        for l in header.lines() {
            s.push_str("# ");
            s.push_str(l);
            s.push('\n');
        }
        s.push('\n');
        s.push_str(&body);
        s
    }
}

/// Replaces the keys of `base` by those of `over`, recursing into tables; a key `base` does
/// not have is an error.
fn overlay(
    base: &mut toml::Table,
    over: &toml::Table,
    prefix: &str,
    path: &Path,
) -> Result<(), Failure> {
    for (k, v) in over {
        let name = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        let Some(b) = base.get_mut(k) else {
            let known: Vec<&str> = base.keys().map(|s| s.as_str()).collect();
            return Err(usage(format!(
                "--params {}: unknown key `{name}` (expected one of {} {})",
                path.display(),
                if prefix.is_empty() {
                    "the sections".to_string()
                } else {
                    format!("[{prefix}]'s keys")
                },
                known.join(", ")
            )));
        };
        match (b, v) {
            (toml::Value::Table(bt), toml::Value::Table(vt)) => overlay(bt, vt, &name, path)?,
            (toml::Value::Table(_), _) => {
                return Err(usage(format!(
                    "--params {}: `{name}` must be a table ([{name}])",
                    path.display()
                )))
            }
            (b, v) => *b = v.clone(),
        }
    }
    Ok(())
}

/// Where the effective parameters of an output go: `out.exr` -> `out.params.toml`.
pub fn params_path(output: &Path) -> PathBuf {
    output.with_extension("params.toml")
}

/// (key, unit, range, meaning) of every parameter; the defaults come from
/// [`Settings::preset`]`(Balanced)`.
pub const DOCS: &[(&str, &str, &str, &str)] = &[
    (
        "stages.align",
        "bool",
        "true|false",
        "align the frames (--no-align sets false)",
    ),
    (
        "stages.deblur",
        "bool",
        "true|false",
        "run the joint deblurring (--no-deblur sets false, --method true)",
    ),
    (
        "align.max_shift_px",
        "pixels",
        "0..=1024",
        "largest shift searched",
    ),
    (
        "align.max_rotation_deg",
        "degrees",
        "0..=10",
        "largest rotation searched",
    ),
    (
        "align.subpixel",
        "bool",
        "true|false",
        "refine to sub-pixel shift and finer angle",
    ),
    (
        "align.chain_short",
        "bool",
        "true|false",
        "align frames two or more steps shorter than the reference to their longer neighbour, chained",
    ),
    (
        "response.smoothness",
        "dimensionless",
        "0..=1e6",
        "Debevec's lambda on g'' relative to the mean data weight",
    ),
    (
        "response.samples",
        "pixels per channel",
        ">= 16",
        "sample pixels of the response solve",
    ),
    (
        "response.seed",
        "integer",
        "0..=2^63-1",
        "seed of the sample choice (--seed)",
    ),
    (
        "response.balance",
        "enum",
        "Anchor|LeastSquares",
        "how red and blue are balanced against green",
    ),
    (
        "deblur.method",
        "enum",
        "default|paper",
        "weighted gradient-domain method or the paper as written (--method)",
    ),
    (
        "deblur.kernel_size",
        "pixels",
        "odd 3..=101, < image side",
        "side of the blur kernels (--kernel-size)",
    ),
    (
        "deblur.max_iterations",
        "iterations",
        "1..=100",
        "cap on outer iterations (kernel + latent step)",
    ),
    (
        "deblur.tolerance",
        "relative change",
        "> 0",
        "stop when E and the kernels change less than this",
    ),
    (
        "deblur.prior_weight",
        "dimensionless",
        "> 0",
        "gradient prior weight on E relative to the data precision",
    ),
    (
        "deblur.prior_exponent",
        "dimensionless",
        "(0, 2]",
        "exponent of the final solve's gradient prior: 2 quadratic, below 2 sparse (edge-preserving, reweighted least squares)",
    ),
    (
        "deblur.prior_edge_scale",
        "noise standard deviations",
        "> 0",
        "gradient size at which the sparse prior starts to relax",
    ),
    (
        "deblur.loop_prior_weight",
        "dimensionless",
        "> 0",
        "gradient prior weight of the latent solves inside the loop (on the crop)",
    ),
    (
        "deblur.blur_evidence",
        "fraction of the delta kernel's residual",
        "(0, 1]; 1 disables the test",
        "a kernel estimate replaces the delta only if it leaves less residual than this",
    ),
    (
        "deblur.refit_response",
        "bool",
        "true|false",
        "re-fit the response against the deblurred prediction (paper 3.5): every iteration \
         of the paper method, once after the final solve of the default one",
    ),
    (
        "deblur.refine_motion",
        "bool",
        "true|false",
        "after a first run, re-fit each frame's motion against the reference with its kernels (both sides blurred alike), then warp, merge and deblur again (about twice the deblurring's time)",
    ),
    (
        "deblur.min_kernel_radius",
        "pixels",
        ">= 0; 0 disables the test",
        "a kernel estimate spread less than this about its centroid (RMS) is taken as no blur",
    ),
    (
        "deblur.reference_precision",
        "fraction of the frame's data weight",
        ">= 0",
        "first pass: pixels where the shorter frames together weigh less than this are not used for a longer frame's kernel",
    ),
    (
        "deblur.latent_iterations",
        "CG iterations",
        "1..=500",
        "per latent solve on the crop",
    ),
    (
        "deblur.final_iterations",
        "CG iterations",
        "1..=500",
        "of the final full-resolution solve (green, or the only channel)",
    ),
    (
        "deblur.final_colour_iterations",
        "CG iterations",
        "0..=500",
        "of the final solve of red and blue, started from the green solution's ratio to its merge",
    ),
    (
        "deblur.kernel_iterations",
        "CG iterations",
        "1..=500",
        "per kernel solve",
    ),
    (
        "deblur.kernel_regularisation",
        "dimensionless",
        ">= 0",
        "Tikhonov weight on kernel taps relative to the data energy per tap",
    ),
    (
        "deblur.max_low_frequency_change",
        "stops",
        "> 0",
        "default method: its result is rejected (the classic merge is written, with a warning) when its 32x32 block means move more than this (RMS log2) from the merge's",
    ),
    (
        "deblur.kernel_threshold",
        "fraction of the largest tap",
        "0 <= t < 1",
        "smaller taps are dropped",
    ),
    (
        "deblur.crop_size",
        "pixels",
        ">= 4 x kernel_size (clamped to the image)",
        "side of the crop the kernels are estimated on",
    ),
    (
        "deblur.precondition",
        "enum",
        "none|diagonal|fourier",
        "preconditioner of the latent conjugate gradients",
    ),
    (
        "deblur.model_error",
        "relative (of the local range)",
        "0..=10",
        "default method's final solve: a blurred frame's data weight is 1 / (noise variance + (model_error x local range of the merge over its kernel's reach)^2), so that an imperfect kernel's frames count less beside bright edges (0: the noise alone)",
    ),
    (
        "deblur.noise_shot",
        "variance per unit full-scale signal",
        ">= 0",
        "shot noise of the data weights (1 / full well)",
    ),
    (
        "deblur.noise_read",
        "full-scale units squared",
        ">= 0",
        "read-noise variance of the data weights",
    ),
    (
        "deblur.paper_lambda1",
        "radiance units",
        ">= 0",
        "paper method: kernel Tikhonov weight lambda_1",
    ),
    (
        "deblur.paper_beta1",
        "step",
        "0 < b <= 2",
        "paper method: kernel Landweber step beta_1",
    ),
    (
        "deblur.paper_kernel_steps",
        "steps",
        "3..=10 typical",
        "paper method: inner kernel steps",
    ),
    (
        "deblur.paper_lambda2",
        "radiance units",
        ">= 0",
        "paper method: latent Tikhonov weight lambda_2",
    ),
    (
        "deblur.paper_beta2",
        "step",
        "0 < b <= 2",
        "paper method: latent Landweber step beta_2",
    ),
    (
        "deblur.paper_latent_steps",
        "steps",
        "6..=15 typical",
        "paper method: inner latent steps",
    ),
    (
        "deblur.seed",
        "integer",
        "0..=2^63-1",
        "seed of any random choice in deblurring (--seed)",
    ),
];

/// Every key of the settings as `section.key` with its default value's TOML text.
pub fn flat_defaults(s: &Settings) -> Vec<(String, String)> {
    let v = toml::Value::try_from(s).expect("parameters serialise to TOML");
    let mut out = Vec::new();
    if let toml::Value::Table(t) = v {
        for (sec, sv) in t {
            if let toml::Value::Table(st) = sv {
                for (k, kv) in st {
                    out.push((format!("{sec}.{k}"), kv.to_string()));
                }
            }
        }
    }
    out
}

/// The long help of `--params`: every parameter with unit, default and range.
pub fn help_text() -> String {
    let mut s = String::from(
        "Load parameters from a TOML file on top of --preset; explicit flags (--no-align, \
         --no-deblur, --seed, --kernel-size, --method) override both. Any subset of the keys \
         below may be given, in sections [stages], [align], [response], [deblur]; an unknown \
         key is an error. The effective parameters are written beside the output as \
         <output stem>.params.toml and load back with --params to the same result.\n\n\
         key = default  [unit; range] meaning\n",
    );
    for (key, default) in flat_defaults(&Settings::preset(Preset::Balanced)) {
        match DOCS.iter().find(|d| d.0 == key) {
            Some((_, unit, range, meaning)) => s.push_str(&format!(
                "  {key} = {default}  [{unit}; {range}] {meaning}\n"
            )),
            None => s.push_str(&format!(
                "  {key} = {default}  (see sharphdr's library docs)\n"
            )),
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_parameter_is_documented() {
        for (key, _) in flat_defaults(&Settings::preset(Preset::Balanced)) {
            assert!(
                DOCS.iter().any(|d| d.0 == key),
                "{key} has no entry in params::DOCS"
            );
        }
    }

    #[test]
    fn round_trip_is_exact() {
        for p in [Preset::Fast, Preset::Balanced, Preset::Best] {
            let s = Settings::preset(p);
            let text = s.to_toml("test");
            let back = Settings::preset(Preset::Balanced)
                .parse_over(&text, Path::new("x.toml"))
                .unwrap();
            assert_eq!(s, back);
        }
    }

    #[test]
    fn unknown_key_is_named() {
        let s = Settings::preset(Preset::Balanced);
        let e = s
            .parse_over("[deblur]\nmax_iteratons = 3\n", Path::new("p.toml"))
            .unwrap_err();
        assert_eq!(e.code, 2);
        let m = e.error.to_string();
        assert!(
            m.contains("deblur.max_iteratons") && m.contains("p.toml"),
            "{m}"
        );
        let e = s
            .parse_over("[debluring]\n", Path::new("p.toml"))
            .unwrap_err();
        assert!(e.error.to_string().contains("debluring"));
    }

    #[test]
    fn partial_file_overrides_only_its_keys() {
        let s = Settings::preset(Preset::Fast);
        let t = s
            .parse_over(
                "[deblur]\nmax_iterations = 4\n[response]\nsmoothness = 10\n",
                Path::new("p.toml"),
            )
            .unwrap();
        assert_eq!(t.deblur.max_iterations, 4);
        assert_eq!(t.response.smoothness, 10.0);
        assert_eq!(t.deblur.crop_size, 256, "the preset's value stays");
    }
}
