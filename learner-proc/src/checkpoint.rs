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

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The last two checkpoints of a run: `FILE` (the newest) and
/// `FILE.prev` beside it. A save writes the new one in full and syncs it
/// before the old newest becomes `.prev`, so a crash, a full disk or a
/// damaged file at any moment leaves at least one checkpoint that loads;
/// a load falls back to `.prev` when the newest does not decode.
#[derive(Debug, Clone)]
pub struct Generations {
    newest: PathBuf,
    older: PathBuf,
    staged: PathBuf,
}

/// A checkpoint that was loaded, and those that were passed over.
#[derive(Debug)]
pub struct Loaded<T> {
    pub value: T,
    pub from: PathBuf,
    /// Each newer file that did not load, with why.
    pub passed_over: Vec<String>,
}

/// No checkpoint of the run loads: each file that exists, with why.
#[derive(Debug, thiserror::Error)]
#[error("no checkpoint loads: {}", .0.join("; "))]
pub struct NoCheckpoint(pub Vec<String>);

impl Generations {
    pub fn new(path: &Path) -> Self {
        let with = |suffix: &str| {
            let mut name = path.file_name().unwrap_or_default().to_os_string();
            name.push(suffix);
            path.with_file_name(name)
        };
        Self {
            newest: path.to_path_buf(),
            older: with(".prev"),
            staged: with(".new"),
        }
    }

    pub fn newest(&self) -> &Path {
        &self.newest
    }

    pub fn older(&self) -> &Path {
        &self.older
    }

    /// Whether there is a checkpoint to resume from.
    pub fn exists(&self) -> bool {
        self.newest.exists() || self.older.exists()
    }

    /// Saves `bytes` as the newest checkpoint and keeps the one before as
    /// `.prev`. On an error (a full disk) both earlier files are as they
    /// were, or the newest has already become `.prev`.
    pub fn save(&self, bytes: &[u8]) -> Result<(), common::container::FileError> {
        let fail = |action, path: &Path| {
            let path = path.to_path_buf();
            move |source| common::container::FileError {
                action,
                path,
                source,
            }
        };
        common::container::write_durable(&self.staged, bytes)?;
        if self.newest.exists() {
            std::fs::rename(&self.newest, &self.older).map_err(fail("renaming", &self.newest))?;
        }
        std::fs::rename(&self.staged, &self.newest).map_err(fail("renaming to", &self.newest))?;
        common::container::sync_dir(&self.newest)
    }

    /// The newest checkpoint that `decode` accepts, newest first; `None`
    /// where there is none at all.
    pub fn load<T, E: std::fmt::Display>(
        &self,
        mut decode: impl FnMut(&Path, &[u8]) -> Result<T, E>,
    ) -> Result<Option<Loaded<T>>, NoCheckpoint> {
        let mut failed = Vec::new();
        for path in [&self.newest, &self.older] {
            if !path.exists() {
                continue;
            }
            let bytes = match std::fs::read(path) {
                Ok(b) => b,
                Err(e) => {
                    failed.push(format!("reading {}: {e}", path.display()));
                    continue;
                }
            };
            match decode(path, &bytes) {
                Ok(value) => {
                    return Ok(Some(Loaded {
                        value,
                        from: path.clone(),
                        passed_over: failed,
                    }));
                }
                Err(e) => failed.push(format!("{}: {e}", path.display())),
            }
        }
        if failed.is_empty() {
            Ok(None)
        } else {
            Err(NoCheckpoint(failed))
        }
    }
}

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

    fn decode(_: &Path, b: &[u8]) -> Result<String, String> {
        let s = String::from_utf8(b.to_vec()).map_err(|_| "not text".to_string())?;
        s.strip_prefix("ok ")
            .map(str::to_string)
            .ok_or_else(|| format!("damaged: {s:?}"))
    }

    #[test]
    fn the_older_checkpoint_loads_when_the_newest_is_damaged() {
        let dir = std::env::temp_dir().join(format!("td3dwa-generations-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let g = Generations::new(&dir.join("learner.bin"));
        assert!(g.load(decode).unwrap().is_none() && !g.exists());
        g.save(b"ok 1").unwrap();
        g.save(b"ok 2").unwrap();
        let l = g.load(decode).unwrap().unwrap();
        assert_eq!((l.value.as_str(), l.passed_over.len()), ("2", 0));
        assert_eq!(std::fs::read(g.older()).unwrap(), b"ok 1");
        // The newest cut short (a damaged disk, a copy gone wrong).
        std::fs::write(g.newest(), b"o").unwrap();
        let l = g.load(decode).unwrap().unwrap();
        assert_eq!(l.value, "1");
        assert_eq!(l.from, g.older());
        assert!(
            l.passed_over[0].contains("learner.bin: damaged"),
            "{:?}",
            l.passed_over
        );
        // Both damaged: an error that names both files.
        std::fs::write(g.older(), [0xff]).unwrap();
        let e = g.load(decode).unwrap_err().to_string();
        assert!(
            e.contains("learner.bin: damaged") && e.contains("learner.bin.prev: not text"),
            "{e}"
        );
        // The newest gone (a crash between the renames): the older one.
        std::fs::write(g.older(), b"ok 7").unwrap();
        std::fs::remove_file(g.newest()).unwrap();
        assert_eq!(g.load(decode).unwrap().unwrap().value, "7");
        g.save(b"ok 8").unwrap();
        assert_eq!(g.load(decode).unwrap().unwrap().value, "8");
        assert_eq!(std::fs::read(g.older()).unwrap(), b"ok 7");
        let _ = std::fs::remove_dir_all(&dir);
    }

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
