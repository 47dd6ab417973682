//! A validated exposure bracket: frames of one size, distinct exposures, sorted short to long.

use crate::align::Transform;
use crate::error::{Error, Result};
use crate::image::{Codes, Image, Plane};
use std::path::PathBuf;

/// A duration in seconds (exposure time). Always finite and positive once validated.
#[derive(Clone, Copy, Debug, PartialEq, PartialOrd, serde::Serialize, serde::Deserialize)]
pub struct Seconds(pub f64);

/// Where a frame's exposure came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeSource {
    /// EXIF ExposureTime.
    ExifExposureTime,
    /// EXIF ShutterSpeedValue (APEX), used where ExposureTime is missing.
    ExifShutterSpeed,
    /// Given by the caller (`--times`).
    Given,
}

/// Camera metadata read from EXIF, all optional.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExifInfo {
    pub make: Option<String>,
    pub model: Option<String>,
    pub lens: Option<String>,
    pub datetime: Option<String>,
    pub exposure_time: Option<f64>,
    pub f_number: Option<f64>,
    pub iso: Option<f64>,
    /// EXIF Orientation (1 to 8, see [`crate::io::orient`]) where present and valid: the
    /// loader turned the frame's pixels upright by it (`codes` are upright).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation: Option<u16>,
}

/// One decoded photograph.
#[derive(Clone, Debug)]
pub struct Frame {
    /// The file it came from (for messages and the report).
    pub path: PathBuf,
    /// Position in the caller's list of inputs (before sorting by exposure).
    pub index: usize,
    /// Code values in `[0, 255]`, one or three channels, stored compactly as the decoder's 8-
    /// or 16-bit samples (16-bit codes read as `v / 257`, keeping their precision as
    /// fractions); see [`Codes`].
    pub codes: Codes,
    /// 8 or 16.
    pub bit_depth: u8,
    /// Exposure time.
    pub time: Seconds,
    /// Where `time` came from.
    pub time_source: TimeSource,
    /// Relative exposure: `time * (iso / iso0) * (f0 / f_number)^2` against the bracket's first
    /// frame's aperture and ISO (equal to `time` when those do not vary). Radiance is
    /// `g(Z) / exposure`.
    pub exposure: f64,
    /// EXIF metadata when present.
    pub exif: Option<ExifInfo>,
}

impl Frame {
    /// The EXIF orientation the loader applied to this frame's pixels (1 to 8; 1 when the
    /// file had none, or the frame was made in memory).
    pub fn orientation(&self) -> u16 {
        self.exif.as_ref().and_then(|e| e.orientation).unwrap_or(1)
    }

    /// A frame made in memory rather than read from a file (a simulation's, a camera SDK's):
    /// `codes` exposed for `time` (given by the caller, the relative exposure too), no EXIF;
    /// `name` stands for the path in messages, `index` is its place in the caller's list.
    pub fn from_codes(
        name: impl Into<PathBuf>,
        index: usize,
        codes: Codes,
        time: Seconds,
    ) -> Frame {
        Frame {
            path: name.into(),
            index,
            bit_depth: codes.bits(),
            codes,
            time,
            time_source: TimeSource::Given,
            exposure: time.0,
            exif: None,
        }
    }
}

/// Frames sorted by exposure, short to long, all the same size and channel count, exposures
/// distinct, at least two.
#[derive(Clone, Debug)]
pub struct Bracket {
    frames: Vec<Frame>,
}

impl Bracket {
    /// Validates and sorts. Errors name the files involved.
    pub fn new(mut frames: Vec<Frame>) -> Result<Self> {
        if frames.len() < 2 {
            let which = frames
                .first()
                .map(|f| format!(" ({})", f.path.display()))
                .unwrap_or_default();
            return Err(Error::Bracket(format!(
                "a bracket needs at least 2 frames, got {}{which}",
                frames.len()
            )));
        }
        let f0 = &frames[0];
        let (w, h, c, bits) = (
            f0.codes.width(),
            f0.codes.height(),
            f0.codes.n_channels(),
            f0.bit_depth,
        );
        for f in &frames[1..] {
            if f.codes.width() != w || f.codes.height() != h {
                // sizes are compared upright: say so where an EXIF orientation turned one
                let turned = if f.orientation() != 1 || f0.orientation() != 1 {
                    format!(
                        " (sizes after EXIF orientation {} and {})",
                        f.orientation(),
                        f0.orientation()
                    )
                } else {
                    String::new()
                };
                return Err(Error::input(
                    &f.path,
                    format!(
                        "frame is {}x{}, expected {}x{} like {}{turned}",
                        f.codes.width(),
                        f.codes.height(),
                        w,
                        h,
                        f0.path.display()
                    ),
                ));
            }
            if f.codes.n_channels() != c {
                return Err(Error::input(
                    &f.path,
                    format!(
                        "frame has {} channel(s), expected {} like {}",
                        f.codes.n_channels(),
                        c,
                        f0.path.display()
                    ),
                ));
            }
            if f.bit_depth != bits {
                return Err(Error::input(
                    &f.path,
                    format!(
                        "frame is {}-bit, expected {}-bit like {}",
                        f.bit_depth,
                        bits,
                        f0.path.display()
                    ),
                ));
            }
        }
        for f in &frames {
            if !(f.exposure.is_finite() && f.exposure > 0.0) {
                return Err(Error::input(
                    &f.path,
                    format!("exposure {} is not a positive number", f.exposure),
                ));
            }
        }
        frames.sort_by(|a, b| a.exposure.total_cmp(&b.exposure));
        for pair in frames.windows(2) {
            let (a, b) = (&pair[0], &pair[1]);
            if (b.exposure / a.exposure) < 1.0 + 1e-6 {
                return Err(Error::Bracket(format!(
                    "{} and {} have the same exposure ({} s); a bracket needs distinct exposures",
                    a.path.display(),
                    b.path.display(),
                    a.time.0
                )));
            }
        }
        Ok(Bracket { frames })
    }

    /// Frames, short to long exposure.
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }
    /// Mutable frames (for warping in place); sizes must not change.
    pub fn frames_mut(&mut self) -> &mut [Frame] {
        &mut self.frames
    }
    pub fn len(&self) -> usize {
        self.frames.len()
    }
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
    pub fn width(&self) -> usize {
        self.frames[0].codes.width()
    }
    pub fn height(&self) -> usize {
        self.frames[0].codes.height()
    }
    pub fn n_channels(&self) -> usize {
        self.frames[0].codes.n_channels()
    }
    /// Relative exposures, short to long.
    pub fn exposures(&self) -> Vec<f64> {
        self.frames.iter().map(|f| f.exposure).collect()
    }
    /// The default reference: the middle exposure (index `len / 2` in sorted order).
    pub fn default_reference(&self) -> usize {
        default_reference_of(self.frames.len())
    }
}

/// Checks the shapes shared by [`crate::response::recover`] and the merge: same count of frames, masks and
/// exposures, same sizes and channel counts, positive finite exposures.
pub(crate) fn check_inputs(frames: &[Image], valid: &[Plane<u8>], exposures: &[f64]) -> Result<()> {
    if frames.is_empty() {
        return Err(Error::Bracket("no frames given".into()));
    }
    if valid.len() != frames.len() || exposures.len() != frames.len() {
        return Err(Error::InvalidParameter(format!(
            "{} frames but {} validity masks and {} exposures; expected one of each per frame",
            frames.len(),
            valid.len(),
            exposures.len()
        )));
    }
    let (w, h, nc) = (
        frames[0].width(),
        frames[0].height(),
        frames[0].n_channels(),
    );
    if nc != 1 && nc != 3 {
        return Err(Error::Bracket(format!(
            "frames have {nc} channels; expected 1 (grey) or 3 (RGB)"
        )));
    }
    for (i, (f, v)) in frames.iter().zip(valid).enumerate() {
        if f.width() != w || f.height() != h || f.n_channels() != nc {
            return Err(Error::Bracket(format!(
                "frame {i} is {}x{} with {} channel(s); frame 0 is {w}x{h} with {nc}",
                f.width(),
                f.height(),
                f.n_channels()
            )));
        }
        if v.width() != w || v.height() != h {
            return Err(Error::InvalidParameter(format!(
                "validity mask {i} is {}x{}; expected {w}x{h}",
                v.width(),
                v.height()
            )));
        }
    }
    check_exposures(exposures)
}

/// Checks the shapes shared by [`crate::merge::merge_warped`] and the response recovery on compact frames:
/// at least one frame, one transform and one exposure per frame, one size and channel count,
/// positive finite exposures.
pub(crate) fn check_compact_inputs(
    codes: &[Codes],
    transforms: &[Transform],
    exposures: &[f64],
) -> Result<()> {
    let n = codes.len();
    if n == 0 {
        return Err(Error::Bracket("no frames given".into()));
    }
    if transforms.len() != n || exposures.len() != n {
        return Err(Error::InvalidParameter(format!(
            "{n} frames but {} transforms and {} exposures; expected one of each per frame",
            transforms.len(),
            exposures.len()
        )));
    }
    let (w, h, nc) = (codes[0].width(), codes[0].height(), codes[0].n_channels());
    for (i, f) in codes.iter().enumerate() {
        if f.width() != w || f.height() != h || f.n_channels() != nc {
            return Err(Error::Bracket(format!(
                "frame {i} is {}x{} with {} channel(s); frame 0 is {w}x{h} with {nc}",
                f.width(),
                f.height(),
                f.n_channels()
            )));
        }
    }
    check_exposures(exposures)
}

/// Refuses relative exposures that are not positive and finite (shared by the merge and the
/// response recovery).
pub(crate) fn check_exposures(exposures: &[f64]) -> Result<()> {
    if let Some((i, t)) = exposures
        .iter()
        .enumerate()
        .find(|(_, t)| !(t.is_finite() && **t > 0.0))
    {
        return Err(Error::InvalidParameter(format!(
            "exposure {i} is {t}; expected a positive finite relative exposure"
        )));
    }
    Ok(())
}

/// [`Bracket::default_reference`] of a bracket of `n` frames (sorted position), before the
/// bracket is built.
pub(crate) fn default_reference_of(n: usize) -> usize {
    n / 2
}
