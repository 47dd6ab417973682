//! One error type for the library, grouped by who is at fault.
//!
//! The binary maps [`Error::is_usage`] to exit code 2, [`Error::Cancelled`] to 128 + the
//! signal number (130 for SIGINT) and everything else to exit code 1.

use std::path::PathBuf;

/// Everything that can go wrong in sharphdr.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    // ---- the input data's fault (exit 1) ----
    /// A file could not be used: unreadable, truncated, wrong format, missing metadata.
    /// The message says what was expected.
    #[error("{}: {msg}", path.display())]
    Input { path: PathBuf, msg: String },
    /// The frames do not form a usable bracket (sizes differ, duplicate exposures, one frame...).
    #[error("{0}")]
    Bracket(String),
    /// A numerical stage could not produce a result from this data.
    #[error("{0}")]
    Numerical(String),

    // ---- the caller's fault (exit 2) ----
    /// A parameter is out of range or inconsistent; the message names the value and what was
    /// expected.
    #[error("{0}")]
    InvalidParameter(String),

    // ---- nobody's fault: the caller asked to stop ----
    /// The caller's [`crate::progress::Cancel`] token was cancelled (e.g. by SIGINT); the work
    /// stopped and no partial file was left behind (outputs finished earlier are whole).
    #[error("interrupted; no partial output written")]
    Cancelled,

    // ---- the environment's fault (exit 1) ----
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl Error {
    /// Shorthand for [`Error::Input`].
    pub fn input(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Error::Input {
            path: path.into(),
            msg: msg.into(),
        }
    }

    /// Shorthand for [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// True when the caller (command line, parameters) is at fault rather than the data.
    pub fn is_usage(&self) -> bool {
        matches!(self, Error::InvalidParameter(_))
    }

    /// What the caller can change to get past this error, if anything: the messages
    /// describe the data, a front end adds its own way to change it (the command line
    /// names its flag).
    pub fn remedy(&self) -> Option<Remedy> {
        match self {
            Error::Input { msg, .. } if msg.contains(NO_TIME) || msg.contains(BAD_TIME) => {
                Some(Remedy::GiveTimes)
            }
            Error::Input { msg, .. } if msg.contains(OVER_PIXEL_LIMIT) => {
                Some(Remedy::RaisePixelLimit)
            }
            Error::Bracket(msg) if msg.contains(OVER_MEMORY_BUDGET) => {
                Some(Remedy::RaiseMemoryBudget {
                    or_no_deblur: msg.contains(WITHOUT_DEBLURRING),
                })
            }
            _ => None,
        }
    }
}

/// A setting the caller can change to get past an error ([`Error::remedy`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Remedy {
    /// Give the exposure times: a file has none usable in its metadata.
    GiveTimes,
    /// Raise the decoder's pixel limit ([`crate::io::Limits::max_pixels`]).
    RaisePixelLimit,
    /// Raise the memory budget ([`crate::Params::max_memory`]); `or_no_deblur`: merging
    /// without deblurring would fit a smaller one.
    RaiseMemoryBudget { or_no_deblur: bool },
}

// The phrases of the messages [`Error::remedy`] recognises, written by the stages.
/// A file's metadata has no exposure time.
pub(crate) const NO_TIME: &str = "no exposure time in EXIF";
/// A file's metadata has an exposure time that cannot be used.
pub(crate) const BAD_TIME: &str = "no usable exposure time";
/// A frame is larger than [`crate::io::Limits::max_pixels`].
pub(crate) const OVER_PIXEL_LIMIT: &str = "pixels, above the limit of";
/// A bracket needs more memory than the budget.
pub(crate) const OVER_MEMORY_BUDGET: &str = "above the memory budget of";
/// ... and the classic merge would need less.
pub(crate) const WITHOUT_DEBLURRING: &str = "merging without deblurring needs less";

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
