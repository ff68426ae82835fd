//! Progress a user can see: a live bar on a terminal (indicatif), and on
//! anything else (a pipe, a CI log) a plain line every few seconds.
//!
//! ```no_run
//! let p = launch::progress::Progress::new("room-10x15", 500, "episodes");
//! for done in 1..=500 {
//!     p.set(done, format!("goal {done}"));
//! }
//! p.finish("500 episodes");
//! ```
//!
//! Progress goes to stderr; results go to stdout, so a table piped into a
//! file holds the table alone.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How often a plain line is printed where no bar is drawn.
pub const PLAIN_EVERY: Duration = Duration::from_secs(5);

/// One task's progress: `pos` of `total` units, with a message.
pub struct Progress {
    bar: ProgressBar,
    /// Where no bar is drawn: the plain lines' state.
    plain: Option<Mutex<Plain>>,
}

struct Plain {
    prefix: String,
    unit: String,
    total: u64,
    started: Instant,
    throttle: Throttle,
}

impl Progress {
    /// A bar of `total` `unit`s labelled `prefix`, on stderr.
    pub fn new(prefix: &str, total: u64, unit: &str) -> Self {
        let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "{{prefix}} [{{bar:24}}] {{pos}}/{{len}} {unit}  {{msg}}  {{elapsed}}, ETA {{eta}}"
            ))
            .expect("a valid template")
            .progress_chars("=> "),
        );
        bar.set_prefix(prefix.to_string());
        let plain = bar.is_hidden().then(|| {
            Mutex::new(Plain {
                prefix: prefix.to_string(),
                unit: unit.to_string(),
                total,
                started: Instant::now(),
                throttle: Throttle::new(PLAIN_EVERY),
            })
        });
        if plain.is_none() {
            bar.enable_steady_tick(Duration::from_millis(250));
        }
        Self { bar, plain }
    }

    /// Now at `pos`, with `msg` beside the count.
    pub fn set(&self, pos: u64, msg: impl Into<String>) {
        let msg = msg.into();
        match &self.plain {
            None => {
                self.bar.set_position(pos);
                self.bar.set_message(msg);
            }
            Some(plain) => {
                let mut p = plain.lock().unwrap_or_else(|e| e.into_inner());
                let now = Instant::now();
                if p.throttle.due(now) {
                    eprintln!(
                        "{}",
                        plain_line(&p.prefix, pos, p.total, &p.unit, &msg, now - p.started)
                    );
                }
            }
        }
    }

    /// The bar's label.
    pub fn prefix(&self) -> String {
        self.bar.prefix()
    }

    /// A line that stays, above the bar (or among the plain lines).
    pub fn println(&self, line: impl AsRef<str>) {
        match &self.plain {
            None => self.bar.println(line.as_ref()),
            Some(_) => eprintln!("{}", line.as_ref()),
        }
    }

    /// Done: the bar is replaced by one line, `prefix  summary (N s)`.
    pub fn finish(&self, summary: impl AsRef<str>) {
        let elapsed = self.bar.elapsed();
        self.bar.finish_and_clear();
        let prefix = self.prefix();
        eprintln!(
            "{prefix}  {}  ({:.0} s)",
            summary.as_ref(),
            elapsed.as_secs_f64()
        );
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        // An error's message must not land inside a half-drawn bar.
        if !self.bar.is_finished() {
            self.bar.finish_and_clear();
        }
    }
}

/// A plain progress line: `room-10x15  237/500 episodes  MSG  (12 s, ETA 14 s)`.
pub fn plain_line(
    prefix: &str,
    pos: u64,
    total: u64,
    unit: &str,
    msg: &str,
    elapsed: Duration,
) -> String {
    let secs = elapsed.as_secs_f64();
    let eta = if pos > 0 && pos < total {
        format!(", ETA {:.0} s", secs * (total - pos) as f64 / pos as f64)
    } else {
        String::new()
    };
    let msg = if msg.is_empty() {
        String::new()
    } else {
        format!("  {msg}")
    };
    format!("{prefix}  {pos}/{total} {unit}{msg}  ({secs:.0} s{eta})")
}

/// Says yes at most once per `every`, the first time at once.
#[derive(Debug, Clone)]
pub struct Throttle {
    every: Duration,
    last: Option<Instant>,
}

impl Throttle {
    pub fn new(every: Duration) -> Self {
        Self { every, last: None }
    }

    /// Whether a line is due at `now` (and if so, the next one is
    /// `every` later).
    pub fn due(&mut self, now: Instant) -> bool {
        let due = self
            .last
            .is_none_or(|t| now.saturating_duration_since(t) >= self.every);
        if due {
            self.last = Some(now);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plain_line_is_due_at_once_then_once_per_period() {
        let t0 = Instant::now();
        let s = Duration::from_secs(1);
        let mut t = Throttle::new(5 * s);
        assert!(t.due(t0));
        assert!(!t.due(t0 + s));
        assert!(!t.due(t0 + 4 * s));
        assert!(t.due(t0 + 5 * s));
        assert!(!t.due(t0 + 9 * s));
        assert!(t.due(t0 + 12 * s));
        // A clock read out of order is not due.
        assert!(!t.due(t0));
    }

    #[test]
    fn a_plain_line_counts_and_estimates_what_is_left() {
        let line = plain_line(
            "room-10x15",
            100,
            400,
            "episodes",
            "goal 70  collision 2",
            Duration::from_secs(30),
        );
        assert_eq!(
            line,
            "room-10x15  100/400 episodes  goal 70  collision 2  (30 s, ETA 90 s)"
        );
        // Nothing done yet, or all done: no estimate.
        assert_eq!(
            plain_line("x", 0, 4, "runs", "", Duration::from_secs(1)),
            "x  0/4 runs  (1 s)"
        );
        assert!(!plain_line("x", 4, 4, "runs", "", Duration::ZERO).contains("ETA"));
    }
}
