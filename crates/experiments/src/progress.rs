//! Progress of long loops as people expect it: in an interactive terminal an indicatif
//! bar with the rate and the time left; when standard error is piped or redirected, plain
//! `log` lines instead (at most one per tenth of the work and per 10 s, and one at the
//! end), so that a log file gets a readable record rather than control characters.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

/// The time between two plain log lines, at least.
const LOG_EVERY: Duration = Duration::from_secs(10);

/// A progress report over `len` items (see the module documentation).
#[derive(Debug)]
pub struct Progress {
    what: String,
    unit: &'static str,
    len: u64,
    done: u64,
    started: Instant,
    last_log: Instant,
    next_tenth: u64,
    bar: Option<ProgressBar>,
}

impl Progress {
    /// A bar (terminal) or log lines (otherwise) for `len` `unit`s of `what`.
    pub fn new(what: impl Into<String>, len: usize, unit: &'static str) -> Self {
        Self::with_terminal(what, len, unit, std::io::stderr().is_terminal())
    }

    /// [`Progress::new`] with the choice of bar made by the caller.
    pub fn with_terminal(
        what: impl Into<String>,
        len: usize,
        unit: &'static str,
        terminal: bool,
    ) -> Self {
        let what = what.into();
        let bar = terminal.then(|| {
            let template =
                format!("{{msg}} [{{bar:40}}] {{pos}}/{{len}} {unit}, {{per_sec}}, eta {{eta}}");
            let bar = ProgressBar::new(len as u64).with_style(
                ProgressStyle::with_template(&template)
                    .unwrap_or_else(|_| ProgressStyle::default_bar())
                    .progress_chars("=> "),
            );
            bar.set_message(what.clone());
            bar
        });
        let now = Instant::now();
        Self {
            what,
            unit,
            len: len as u64,
            done: 0,
            started: now,
            last_log: now,
            next_tenth: 1,
            bar,
        }
    }

    /// `n` more items are done.
    pub fn inc(&mut self, n: usize) {
        self.done += n as u64;
        if let Some(bar) = &self.bar {
            bar.inc(n as u64);
            return;
        }
        let tenth_reached = self.done * 10 >= self.next_tenth * self.len;
        if tenth_reached && self.last_log.elapsed() >= LOG_EVERY && self.done < self.len {
            log::info!("{}", self.line());
            self.last_log = Instant::now();
        }
        while self.next_tenth <= 10 && self.done * 10 >= self.next_tenth * self.len {
            self.next_tenth += 1;
        }
    }

    /// The plain progress line: done / total, rate and time left.
    pub fn line(&self) -> String {
        let secs = self.started.elapsed().as_secs_f64().max(1e-9);
        let rate = self.done as f64 / secs;
        let left = if rate > 0.0 {
            format!(
                ", {:.0} s left",
                self.len.saturating_sub(self.done) as f64 / rate
            )
        } else {
            String::new()
        };
        format!(
            "{}: {}/{} {} ({rate:.1}/s{left})",
            self.what, self.done, self.len, self.unit
        )
    }

    /// Clears the bar, or logs the final line.
    pub fn finish(self) {
        match &self.bar {
            Some(bar) => bar.finish_and_clear(),
            None => log::info!(
                "{}: {} {} in {:.1} s",
                self.what,
                self.done,
                self.unit,
                self.started.elapsed().as_secs_f64()
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_lines_count_done_items_and_the_rate() {
        let mut p = Progress::with_terminal("embedding KAIST01", 40, "scans", false);
        p.inc(10);
        p.inc(10);
        let line = p.line();
        assert!(
            line.starts_with("embedding KAIST01: 20/40 scans ("),
            "{line}"
        );
        assert!(
            line.contains("/s, ") && line.ends_with(" s left)"),
            "{line}"
        );
        assert_eq!(p.next_tenth, 6);
        p.finish();
    }
}
