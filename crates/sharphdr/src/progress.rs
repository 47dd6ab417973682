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
