//! Progress events, sent by the library through a callback; the binary draws them.

/// A pipeline stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    Decode,
    Align,
    Response,
    Merge,
    Deblur,
    Write,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Stage::Decode => "decode",
            Stage::Align => "align",
            Stage::Response => "response",
            Stage::Merge => "merge",
            Stage::Deblur => "deblur",
            Stage::Write => "write",
        }
    }
}

/// What the library reports while it works.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// A stage began; `total` units of work are expected (frames, iterations).
    Start { stage: Stage, total: usize },
    /// `done` of the stage's units are finished.
    Advance { stage: Stage, done: usize },
    /// The stage ended after `ms` milliseconds.
    Finish { stage: Stage, ms: f64 },
    /// Something the user should know (also recorded in the report).
    Warning(String),
}

/// A callback that ignores every event.
pub fn silent(_: Event) {}

/// A cancellation token: the caller keeps a clone and calls [`Cancel::cancel`] (from a
/// signal handler, another thread, a UI); the library checks it at stage boundaries and
/// inside long loops (per frame, per deblur iteration) and before each output is renamed into
/// place, and then returns [`crate::Error::Cancelled`] without leaving a partial file.
///
/// Cheap to clone (an `Arc<AtomicBool>`); the default token is never cancelled unless
/// someone holding a clone cancels it.
#[derive(Clone, Debug, Default)]
pub struct Cancel(std::sync::Arc<std::sync::atomic::AtomicBool>);

impl Cancel {
    /// A fresh token, not cancelled.
    pub fn new() -> Self {
        Self::default()
    }

    /// A token around an existing flag (e.g. one a signal handler sets: `signal-hook`'s
    /// `flag::register`). `true` in the flag means cancelled.
    pub fn from_flag(flag: std::sync::Arc<std::sync::atomic::AtomicBool>) -> Self {
        Cancel(flag)
    }

    /// The shared flag (to hand to a signal handler).
    pub fn flag(&self) -> std::sync::Arc<std::sync::atomic::AtomicBool> {
        self.0.clone()
    }

    /// Asks every holder of this token to stop.
    pub fn cancel(&self) {
        self.0.store(true, std::sync::atomic::Ordering::SeqCst);
    }

    /// Whether [`Cancel::cancel`] was called.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::SeqCst)
    }

    /// `Err(Error::Cancelled)` once cancelled, `Ok(())` before.
    pub fn check(&self) -> crate::error::Result<()> {
        if self.is_cancelled() {
            Err(crate::error::Error::Cancelled)
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clones_share_the_flag() {
        let a = Cancel::new();
        let b = a.clone();
        assert!(a.check().is_ok() && !b.is_cancelled());
        b.cancel();
        assert!(a.is_cancelled());
        assert!(matches!(a.check(), Err(crate::error::Error::Cancelled)));
        let f = Cancel::from_flag(a.flag());
        assert!(f.is_cancelled());
        assert!(!Cancel::default().is_cancelled());
    }
}
