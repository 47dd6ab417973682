//! Progress bars on stderr and the per-stage timing table (`--timings`).
//!
//! The library reports [`sharphdr::progress::Event`]s through a callback; a [`Reporter`]
//! turns them into one bar per stage (name, units done, percentage, ETA), redrawn in place at
//! most ten times a second. Bars are drawn only when stderr is a terminal and `--quiet` is not
//! given; timings and warnings are collected either way. Stages the binary runs itself (decode,
//! write, preview, plots...) are reported with [`Reporter::start`] / [`Reporter::finish`] or
//! [`Reporter::time`].
use sharphdr::progress::Event;
use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// Width of the bar itself, in characters.
const BAR_WIDTH: usize = 28;
/// Minimum time between two redraws of the same bar.
const REDRAW: Duration = Duration::from_millis(100);

struct Bar {
    name: String,
    total: usize,
    done: usize,
    start: Instant,
    last_draw: Option<Instant>,
}

/// Draws progress bars, collects per-stage timings and warnings.
pub struct Reporter {
    /// Where bars go; `None`: no bars.
    sink: Option<Box<dyn Write + Send>>,
    /// Print warnings as they come (to the sink, else to stderr).
    print_warnings: bool,
    current: Option<Bar>,
    /// (stage, milliseconds, times seen), in order of first appearance.
    timings: Vec<(String, f64, usize)>,
    warnings: Vec<String>,
    created: Instant,
}

impl Reporter {
    /// Bars on stderr when it is a terminal and `quiet` is false; warnings printed unless
    /// `quiet`.
    pub fn new(quiet: bool) -> Self {
        let sink: Option<Box<dyn Write + Send>> = if !quiet && std::io::stderr().is_terminal() {
            Some(Box::new(std::io::stderr()))
        } else {
            None
        };
        Reporter {
            sink,
            print_warnings: !quiet,
            current: None,
            timings: Vec::new(),
            warnings: Vec::new(),
            created: Instant::now(),
        }
    }

    /// Bars (and warnings) always drawn into `w`, terminal or not (tests, logs).
    pub fn to_writer(w: Box<dyn Write + Send>) -> Self {
        Reporter {
            sink: Some(w),
            ..Reporter::new(true)
        }
        .with_warnings(true)
    }

    fn with_warnings(mut self, on: bool) -> Self {
        self.print_warnings = on;
        self
    }

    /// Whether bars are drawn.
    pub fn draws(&self) -> bool {
        self.sink.is_some()
    }

    /// The callback to pass to `sharphdr::reconstruct` (and the other library stages).
    pub fn callback(&mut self) -> impl FnMut(Event) + '_ {
        move |e| self.handle(e)
    }

    /// Handles one library event.
    pub fn handle(&mut self, e: Event) {
        match e {
            Event::Start { stage, total } => self.start(stage.name(), total),
            Event::Advance { stage, done } => self.advance(stage.name(), done),
            Event::Finish { stage, ms } => self.finish(stage.name(), ms),
            Event::Warning(w) => self.warn(crate::hint::warning(w)),
        }
    }

    /// A stage began with `total` units of work (0 or 1: no count shown).
    pub fn start(&mut self, name: &str, total: usize) {
        self.end_bar();
        self.current = Some(Bar {
            name: name.to_string(),
            total,
            done: 0,
            start: Instant::now(),
            last_draw: None,
        });
        self.draw(false);
    }

    /// `done` units of the current stage are finished.
    pub fn advance(&mut self, name: &str, done: usize) {
        match &mut self.current {
            Some(b) if b.name == name => b.done = done,
            _ => return,
        }
        self.draw(false);
    }

    /// The stage `name` ended after `ms` milliseconds; recorded for the timing table.
    pub fn finish(&mut self, name: &str, ms: f64) {
        if let Some(b) = &mut self.current {
            if b.name == name {
                b.done = b.total;
                self.draw(true);
                self.current = None;
            }
        }
        self.record(name, ms);
    }

    /// Records `ms` milliseconds for stage `name` (summed when a stage repeats).
    pub fn record(&mut self, name: &str, ms: f64) {
        match self.timings.iter_mut().find(|t| t.0 == name) {
            Some(t) => {
                t.1 += ms;
                t.2 += 1;
            }
            None => self.timings.push((name.to_string(), ms, 1)),
        }
    }

    /// Runs `f` as the stage `name` (a bar without count, then a timing row).
    pub fn time<T>(&mut self, name: &str, f: impl FnOnce() -> T) -> T {
        self.start(name, 0);
        let t0 = Instant::now();
        let r = f();
        self.finish(name, t0.elapsed().as_secs_f64() * 1e3);
        r
    }

    /// A warning: collected, and printed unless quiet.
    pub fn warn(&mut self, w: String) {
        if self.print_warnings {
            self.end_bar();
            match &mut self.sink {
                Some(s) => {
                    let _ = writeln!(s, "warning: {w}");
                }
                None => eprintln!("warning: {w}"),
            }
        }
        self.warnings.push(w);
    }

    /// Every warning seen, in order.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// (stage, total milliseconds), in order of first appearance.
    pub fn timings(&self) -> Vec<(String, f64)> {
        self.timings.iter().map(|t| (t.0.clone(), t.1)).collect()
    }

    /// The `--timings` table: one row per stage (milliseconds, share of the sum), then the sum
    /// and the wall time since the reporter was made.
    pub fn timings_table(&self) -> String {
        let sum: f64 = self.timings.iter().map(|t| t.1).sum();
        let mut s = format!("{:<12} {:>10} {:>7}\n", "stage", "ms", "share");
        for (name, ms, n) in &self.timings {
            let label = if *n > 1 {
                format!("{name} (x{n})")
            } else {
                name.clone()
            };
            let share = if sum > 0.0 { 100.0 * ms / sum } else { 0.0 };
            s += &format!("{label:<12} {ms:>10.1} {share:>6.1}%\n");
        }
        s += &format!("{:<12} {:>10.1} {:>6.1}%\n", "sum", sum, 100.0);
        s += &format!(
            "{:<12} {:>10.1}\n",
            "wall",
            self.created.elapsed().as_secs_f64() * 1e3
        );
        s
    }

    fn end_bar(&mut self) {
        if self.current.is_some() {
            self.draw(true);
            self.current = None;
        }
    }

    fn draw(&mut self, last: bool) {
        let (Some(sink), Some(bar)) = (&mut self.sink, &mut self.current) else {
            return;
        };
        let now = Instant::now();
        if !last && bar.last_draw.is_some_and(|t| now - t < REDRAW) {
            return;
        }
        bar.last_draw = Some(now);
        let line = render_line(&bar.name, bar.done, bar.total, now - bar.start, last);
        let _ = write!(sink, "\r\x1b[2K{line}{}", if last { "\n" } else { "" });
        let _ = sink.flush();
    }
}

/// Formats seconds for the bar: `0.4s`, `12s`, `3m05s`.
pub fn format_duration(secs: f64) -> String {
    if secs < 10.0 {
        format!("{secs:.1}s")
    } else if secs < 60.0 {
        format!("{secs:.0}s")
    } else {
        let m = (secs / 60.0).floor();
        format!("{m:.0}m{:02.0}s", secs - 60.0 * m)
    }
}

/// One bar line: `align        [##########..........]  2/5  40%  ETA 1.5s`; the finished form
/// shows the elapsed time instead of the ETA. Stages without a count (`total` <= 1) show only
/// the name and the time.
pub fn render_line(
    name: &str,
    done: usize,
    total: usize,
    elapsed: Duration,
    finished: bool,
) -> String {
    let secs = elapsed.as_secs_f64();
    if total <= 1 {
        return if finished {
            format!("{name:<12} done in {}", format_duration(secs))
        } else {
            format!("{name:<12} ... {}", format_duration(secs))
        };
    }
    let done = done.min(total);
    let frac = done as f64 / total as f64;
    let filled = (frac * BAR_WIDTH as f64).round() as usize;
    let bar: String = "#".repeat(filled) + &".".repeat(BAR_WIDTH - filled);
    let tail = if finished {
        format!("done in {}", format_duration(secs))
    } else if done == 0 {
        "ETA ?".to_string()
    } else {
        format!(
            "ETA {}",
            format_duration(secs / done as f64 * (total - done) as f64)
        )
    };
    format!(
        "{name:<12} [{bar}] {done:>w$}/{total} {:>3.0}%  {tail}",
        100.0 * frac,
        w = total.to_string().len()
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use sharphdr::progress::Stage;
    use std::sync::{Arc, Mutex};

    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);
    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn line_shows_name_count_and_eta() {
        let l = render_line("align", 2, 5, Duration::from_secs(2), false);
        assert!(l.starts_with("align"), "{l}");
        assert!(l.contains("2/5") && l.contains("40%"), "{l}");
        // 2 units in 2 s: 3 left take 3 s
        assert!(l.contains("ETA 3.0s"), "{l}");
        assert_eq!(l.matches('#').count(), 11); // round(0.4 * 28)
        let f = render_line("align", 5, 5, Duration::from_millis(1500), true);
        assert!(f.contains("5/5") && f.contains("done in 1.5s"), "{f}");
        assert_eq!(format_duration(125.0), "2m05s");
    }

    #[test]
    fn reporter_draws_events_and_tabulates() {
        let buf = Shared::default();
        let mut r = Reporter::to_writer(Box::new(buf.clone()));
        {
            let mut cb = r.callback();
            cb(Event::Start {
                stage: Stage::Align,
                total: 3,
            });
            cb(Event::Advance {
                stage: Stage::Align,
                done: 1,
            });
            cb(Event::Finish {
                stage: Stage::Align,
                ms: 12.5,
            });
            cb(Event::Warning("look out".into()));
            cb(Event::Start {
                stage: Stage::Deblur,
                total: 4,
            });
            cb(Event::Finish {
                stage: Stage::Deblur,
                ms: 7.5,
            });
            cb(Event::Start {
                stage: Stage::Deblur,
                total: 4,
            });
            cb(Event::Finish {
                stage: Stage::Deblur,
                ms: 2.5,
            });
        }
        r.record("decode", 80.0);
        let out = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        assert!(out.contains("align") && out.contains("3/3"), "{out}");
        assert!(out.contains("warning: look out"), "{out}");
        assert_eq!(r.warnings(), &["look out".to_string()]);
        assert_eq!(
            r.timings(),
            vec![
                ("align".to_string(), 12.5),
                ("deblur".to_string(), 10.0),
                ("decode".to_string(), 80.0)
            ]
        );
        let t = r.timings_table();
        assert!(t.contains("deblur (x2)"), "{t}");
        assert!(
            t.lines()
                .any(|l| l.starts_with("sum") && l.contains("102.5")),
            "{t}"
        );
        assert!(
            t.lines()
                .any(|l| l.starts_with("decode") && l.contains("78.0%")),
            "{t}"
        );
    }

    #[test]
    fn quiet_reporter_draws_nothing() {
        let r = Reporter::new(true);
        assert!(!r.draws());
    }
}
