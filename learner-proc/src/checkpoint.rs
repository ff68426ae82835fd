//! When to checkpoint: every so many steps of progress (updates, or
//! episodes) and every so many seconds, whichever comes first, so that a
//! slow machine loses at most the interval's time and a fast one at most
//! its count.
//!
//! ```
//! use learner_proc::checkpoint::Schedule;
//! use std::time::{Duration, Instant};
//!
//! let t0 = Instant::now();
//! let mut s = Schedule::new(1000, Some(Duration::from_secs(30)), 0, t0);
//! assert!(!s.due(10, t0 + Duration::from_secs(1)));
//! assert!(s.due(1000, t0 + Duration::from_secs(1)));
//! s.saved(1000, t0 + Duration::from_secs(1));
//! assert!(s.due(1010, t0 + Duration::from_secs(31)));
//! ```

use std::time::{Duration, Instant};

/// A checkpoint schedule by count and by time.
#[derive(Debug, Clone)]
pub struct Schedule {
    every: u64,
    interval: Option<Duration>,
    last_count: u64,
    last_at: Instant,
}

impl Schedule {
    /// Due at every multiple of `every` (at least 1) and, if `interval` is
    /// set, once that long has passed since the last save with progress
    /// made since. `count` and `now` are where it starts.
    pub fn new(every: u64, interval: Option<Duration>, count: u64, now: Instant) -> Self {
        Self {
            every: every.max(1),
            interval,
            last_count: count,
            last_at: now,
        }
    }

    /// Whether a checkpoint at progress `count` is due. Nothing is due
    /// without progress since the last save.
    pub fn due(&self, count: u64, now: Instant) -> bool {
        if count <= self.last_count {
            return false;
        }
        count / self.every > self.last_count / self.every
            || self
                .interval
                .is_some_and(|d| now.saturating_duration_since(self.last_at) >= d)
    }

    /// Notes a save at `count`, `now`.
    pub fn saved(&mut self, count: u64, now: Instant) {
        self.last_count = count;
        self.last_at = now;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn due_by_count_at_each_multiple_once() {
        let t = Instant::now();
        let mut s = Schedule::new(100, None, 0, t);
        let due: Vec<u64> = (1..=350)
            .filter(|&c| {
                let d = s.due(c, t);
                if d {
                    s.saved(c, t);
                }
                d
            })
            .collect();
        assert_eq!(due, [100, 200, 300]);
    }

    #[test]
    fn a_count_that_skips_a_multiple_is_still_due() {
        // The one-process trainer counts episodes one by one, but a
        // resumed schedule may start between multiples.
        let t = Instant::now();
        let s = Schedule::new(100, None, 150, t);
        assert!(!s.due(199, t));
        assert!(s.due(201, t));
    }

    #[test]
    fn due_by_time_only_with_progress() {
        let t0 = Instant::now();
        let mut s = Schedule::new(1_000_000, Some(Duration::from_secs(30)), 5, t0);
        let later = t0 + Duration::from_secs(31);
        assert!(!s.due(6, t0 + Duration::from_secs(29)));
        assert!(!s.due(5, later), "no progress since the last save");
        assert!(s.due(6, later));
        s.saved(6, later);
        assert!(!s.due(7, later + Duration::from_secs(29)));
        assert!(s.due(7, later + Duration::from_secs(30)));
    }

    #[test]
    fn without_an_interval_time_never_makes_it_due() {
        let t0 = Instant::now();
        let s = Schedule::new(1000, None, 0, t0);
        assert!(!s.due(999, t0 + Duration::from_secs(3600)));
    }
}
