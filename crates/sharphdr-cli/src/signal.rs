//! SIGINT and SIGTERM: stop cleanly, leave no partial file.
//!
//! [`install`] (called by `merge`, `batch` and `tonemap`) registers handlers that only set a
//! flag, the library's [`Cancel`] token. The pipeline checks it at stage boundaries and per
//! frame, every writer checks it before renaming its temporary file into place (removing the
//! temporary file when cancelled), and the command then fails with exit code 128 + the signal
//! number (130 for SIGINT, 143 for SIGTERM) and the first stderr line
//! `sharphdr: interrupted by SIGINT; no output written` (or the list of outputs finished
//! before the signal: each is a whole file, renamed into place before the signal came).
//! A second signal exits at once with the same code, without cleaning up: a temporary file
//! (`.NAME.tmp-*`, never the destination itself) may then be left in the output folder.
//!
//! The deblur loop is not interruptible from inside yet: a signal during it takes effect when
//! the current deblur run returns.
use crate::Failure;
use sharphdr::progress::Cancel;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

struct State {
    cancel: Cancel,
    /// The number of the last signal received (0: none).
    which: Arc<AtomicUsize>,
    /// Outputs finished (renamed into place) so far, for the message.
    written: Mutex<Vec<PathBuf>>,
}

fn state() -> &'static State {
    static S: OnceLock<State> = OnceLock::new();
    S.get_or_init(|| State {
        cancel: Cancel::new(),
        which: Arc::new(AtomicUsize::new(0)),
        written: Mutex::new(Vec::new()),
    })
}

/// Installs the SIGINT and SIGTERM handlers (once; later calls do nothing). Without it the
/// token is never cancelled and the signals keep their default action (immediate exit).
pub fn install() -> Result<(), Failure> {
    static DONE: OnceLock<()> = OnceLock::new();
    if DONE.get().is_some() {
        return Ok(());
    }
    let st = state();
    let flag = st.cancel.flag();
    use signal_hook::consts::{SIGINT, SIGTERM};
    for sig in [SIGINT, SIGTERM] {
        let err = |e: std::io::Error| Failure {
            code: 1,
            error: anyhow::anyhow!("cannot install a handler for signal {sig}: {e}"),
        };
        // registered first, so it runs first: exits only when the flag was already set,
        // i.e. on the second signal
        signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, flag.clone())
            .map_err(err)?;
        signal_hook::flag::register_usize(sig, st.which.clone(), sig as usize).map_err(err)?;
        signal_hook::flag::register(sig, flag.clone()).map_err(err)?;
    }
    let _ = DONE.set(());
    Ok(())
}

/// The process's cancellation token (set by the handlers of [`install`]).
pub fn cancel() -> Cancel {
    state().cancel.clone()
}

/// Records an output that is complete (renamed into place), for the interruption message.
pub fn wrote(path: &Path) {
    if let Ok(mut w) = state().written.lock() {
        w.push(path.to_path_buf());
    }
}

/// `Err(interrupted())` once a signal came.
pub fn check() -> Result<(), Failure> {
    if state().cancel.is_cancelled() {
        Err(interrupted())
    } else {
        Ok(())
    }
}

fn signal_name(sig: usize) -> String {
    match sig as i32 {
        signal_hook::consts::SIGINT => "SIGINT".into(),
        signal_hook::consts::SIGTERM => "SIGTERM".into(),
        0 => "a cancellation request".into(),
        n => format!("signal {n}"),
    }
}

/// The failure of an interrupted command: exit code 128 + the signal (130 for SIGINT, 143 for
/// SIGTERM; 130 when cancelled without a signal), message naming the signal and what was
/// written.
pub fn interrupted() -> Failure {
    let st = state();
    let sig = st.which.load(Ordering::SeqCst);
    let code = if sig == 0 { 130 } else { 128 + sig };
    let written = st.written.lock().map(|w| w.clone()).unwrap_or_default();
    let what = match written.len() {
        0 => "no output written".to_string(),
        n if n <= 4 => format!(
            "no partial file left; finished before it (whole files): {}",
            written
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
        n => format!("no partial file left; {n} outputs finished before it are whole files"),
    };
    Failure {
        code: u8::try_from(code).unwrap_or(130),
        error: anyhow::anyhow!("interrupted by {}; {what}", signal_name(sig)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn message_names_the_signal_and_what_was_written() {
        // not installed in unit tests: nothing is cancelled until asked
        assert!(check().is_ok());
        let f = interrupted();
        assert_eq!(f.code, 130);
        assert!(
            f.error.to_string().contains("no output written"),
            "{}",
            f.error
        );
        wrote(Path::new("a.exr"));
        let m = interrupted().error.to_string();
        assert!(
            m.contains("finished before it") && m.contains("a.exr"),
            "{m}"
        );
    }
}
