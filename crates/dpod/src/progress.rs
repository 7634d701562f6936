//! Progress of the long commands (`dpod estimate`, `dpod refine`): a bar with the rate and the
//! time left when stderr is a terminal (indicatif, as `dpod train` draws), and otherwise plain
//! one-line updates (at most one every few seconds, and the last), which read well in a log
//! file.
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// How often the line mode writes.
const LINE_INTERVAL: Duration = Duration::from_secs(5);

/// Progress over `total` units (images, view sets).
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    label: String,
    unit: String,
    total: u64,
    done: u64,
    start: Instant,
    last_line: Option<Instant>,
}

impl Progress {
    /// A bar when stderr is a terminal, line updates otherwise.
    pub fn new(label: &str, total: u64, unit: &str) -> Self {
        Self::with_mode(label, total, unit, std::io::stderr().is_terminal())
    }

    /// [`Progress::new`] with the mode chosen by the caller (`bar`: draw a bar).
    pub fn with_mode(label: &str, total: u64, unit: &str, bar: bool) -> Self {
        let bar = bar.then(|| {
            let b = indicatif::ProgressBar::new(total);
            b.set_style(
                indicatif::ProgressStyle::with_template(&format!(
                    "{label} {{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {unit} \
                     {{per_sec}} eta {{eta}} {{msg}}"
                ))
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            b
        });
        Self {
            bar,
            label: label.into(),
            unit: unit.into(),
            total,
            done: 0,
            start: Instant::now(),
            last_line: None,
        }
    }

    /// Units done so far.
    pub fn done(&self) -> u64 {
        self.done
    }

    /// One more unit done; `msg` describes it (e.g. `scene 2 image 17: 8 poses`).
    pub fn inc(&mut self, msg: &str) {
        self.done += 1;
        match &self.bar {
            Some(b) => {
                b.set_message(msg.to_string());
                b.inc(1);
            }
            None => {
                let due = self.last_line.is_none_or(|t| t.elapsed() >= LINE_INTERVAL);
                if due || self.done == self.total {
                    eprintln!("{}", self.line(msg));
                    self.last_line = Some(Instant::now());
                }
            }
        }
    }

    /// The line-mode text: `LABEL: DONE/TOTAL UNIT (RATE/s, eta ETA) MSG`.
    pub fn line(&self, msg: &str) -> String {
        let secs = self.start.elapsed().as_secs_f64();
        let rate = self.done as f64 / secs.max(1e-9);
        let left = self.total.saturating_sub(self.done) as f64 / rate.max(1e-9);
        let eta = if self.done == 0 {
            "?".to_string()
        } else {
            format!("{:.0} s", left)
        };
        format!(
            "{}: {}/{} {} ({:.2}/s, eta {eta}) {msg}",
            self.label, self.done, self.total, self.unit, rate
        )
    }

    /// Clears the bar (the line mode has already written its last line).
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_mode_reports_count_rate_and_eta() {
        let mut p = Progress::with_mode("estimate", 4, "images", false);
        assert!(p.line("").contains("0/4 images"), "{}", p.line(""));
        assert!(p.line("").contains("eta ?"));
        p.inc("scene 0 image 0: 1 poses");
        p.inc("scene 0 image 1: 1 poses");
        let l = p.line("x");
        assert!(l.starts_with("estimate: 2/4 images ("), "{l}");
        assert!(l.contains("/s, eta ") && l.ends_with(" s) x"), "{l}");
        assert_eq!(p.done(), 2);
    }
}
