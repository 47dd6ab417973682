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
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
