//! Progress of long commands on stderr (audit of many files, stress scenarios, conversions):
//! shown only when stderr is a terminal, or when asked for with `WEAVER_PROGRESS=1`
//! (`WEAVER_PROGRESS=0` silences it on a terminal). Stdout, which scripts parse, never gets it.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// How the progress is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgressMode {
    /// Nothing is printed.
    Off,
    /// One line rewritten in place (`\r`), for a terminal.
    Terminal,
    /// One line per update, at most one per second (a log file or pipe that asked for it).
    Lines,
}

impl ProgressMode {
    /// From `WEAVER_PROGRESS` (`1`/`0`) and whether stderr is a terminal.
    pub fn detect() -> Self {
        Self::decide(
            std::env::var("WEAVER_PROGRESS").ok().as_deref(),
            std::io::stderr().is_terminal(),
        )
    }

    /// The rule behind [`ProgressMode::detect`].
    pub fn decide(env: Option<&str>, stderr_is_terminal: bool) -> Self {
        match (env, stderr_is_terminal) {
            (Some("0"), _) => Self::Off,
            (Some("1"), true) | (None, true) => Self::Terminal,
            (Some("1"), false) => Self::Lines,
            _ => Self::Off,
        }
    }
}

/// A counter of `total` steps of one job, e.g. `audit: 12/40 files (30 %) weaver-…-0011.mcap`.
pub struct Progress {
    label: String,
    unit: &'static str,
    total: u64,
    done: u64,
    mode: ProgressMode,
    started: Instant,
    last_drawn: Option<Instant>,
}

impl Progress {
    /// Progress of `total` `unit`s of `label`, drawn per [`ProgressMode::detect`].
    pub fn new(label: &str, unit: &'static str, total: u64) -> Self {
        Self::with_mode(label, unit, total, ProgressMode::detect())
    }

    pub fn with_mode(label: &str, unit: &'static str, total: u64, mode: ProgressMode) -> Self {
        Self {
            label: label.into(),
            unit,
            total,
            done: 0,
            mode,
            started: Instant::now(),
            last_drawn: None,
        }
    }

    /// The line for the current state (what is drawn).
    pub fn line(&self, item: &str) -> String {
        let pct = if self.total == 0 {
            100.0
        } else {
            self.done as f64 * 100.0 / self.total as f64
        };
        format!(
            "{}: {}/{} {} ({pct:.0} %, {:.1} s) {item}",
            self.label,
            self.done,
            self.total,
            self.unit,
            self.started.elapsed().as_secs_f64()
        )
    }

    /// Announces that `item` is being worked on (before the long step).
    pub fn start(&mut self, item: &str) {
        self.draw(item, false);
    }

    /// Sets how much is done (a quantity that is measured, not counted: seconds of a timed run).
    pub fn set(&mut self, done: u64, item: &str) {
        self.done = done.min(self.total);
        self.draw(item, false);
    }

    /// Counts one step done.
    pub fn step(&mut self, item: &str) {
        self.done += 1;
        self.draw(item, self.done == self.total);
    }

    fn draw(&mut self, item: &str, force: bool) {
        let min_gap = match self.mode {
            ProgressMode::Off => return,
            ProgressMode::Terminal => Duration::from_millis(100),
            ProgressMode::Lines => Duration::from_secs(1),
        };
        if !force && self.last_drawn.is_some_and(|t| t.elapsed() < min_gap) {
            return;
        }
        self.last_drawn = Some(Instant::now());
        let line = self.line(item);
        let mut err = std::io::stderr().lock();
        let _ = match self.mode {
            // Clear the rest of the previous, possibly longer line.
            ProgressMode::Terminal => write!(err, "\r{line}\x1b[K"),
            _ => writeln!(err, "{line}"),
        };
        let _ = err.flush();
    }

    /// Prints `msg` as its own stderr line (always, whatever the mode) without breaking the
    /// progress line, which is redrawn below it.
    pub fn message(&mut self, msg: &str) {
        let mut err = std::io::stderr().lock();
        if self.mode == ProgressMode::Terminal && self.last_drawn.is_some() {
            let _ = write!(err, "\r\x1b[K");
        }
        let _ = writeln!(err, "{msg}");
        drop(err);
        if self.mode == ProgressMode::Terminal && self.last_drawn.is_some() {
            self.last_drawn = None;
            self.draw("", true);
        }
    }

    /// Ends the job's line (terminal mode leaves the last state visible).
    pub fn finish(&mut self) {
        if self.mode == ProgressMode::Terminal && self.last_drawn.is_some() {
            let _ = writeln!(std::io::stderr());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shown_only_on_a_terminal_or_when_asked() {
        assert_eq!(ProgressMode::decide(None, false), ProgressMode::Off);
        assert_eq!(ProgressMode::decide(None, true), ProgressMode::Terminal);
        assert_eq!(ProgressMode::decide(Some("1"), false), ProgressMode::Lines);
        assert_eq!(ProgressMode::decide(Some("0"), true), ProgressMode::Off);
        assert_eq!(ProgressMode::decide(Some("yes"), false), ProgressMode::Off);
    }

    #[test]
    fn line_counts_steps() {
        let mut p = Progress::with_mode("audit", "files", 4, ProgressMode::Off);
        p.step("a");
        assert!(
            p.line("b.mcap").starts_with("audit: 1/4 files (25 %"),
            "{}",
            p.line("b")
        );
        assert!(p.line("b.mcap").ends_with(" b.mcap"));
        // A measured quantity never reads past its total.
        p.set(9, "x");
        assert!(
            p.line("x").starts_with("audit: 4/4 files (100 %"),
            "{}",
            p.line("x")
        );
    }
}
