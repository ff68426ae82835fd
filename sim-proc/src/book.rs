//! The simulator's slot book: for each slot number, how often it was made
//! on request and the episode it is running. `sim-proc --state FILE` keeps
//! it in a file after every episode start, so that a simulator started
//! again after a crash goes on where the dead one stood:
//!
//! - each slot resumes at the episode after the one it was running, so
//!   its actor (which skips what it has answered) takes the new episode
//!   as a new one and drops the unfinished n-step window, and no episode
//!   number or training seed is dealt twice;
//! - a slot made on request comes back with the same training seeds, if
//!   its actor is still there to drive it.
//!
//! The file is the simulator's own, but a file all the same: it is
//! decoded into checked values and refused, with the field named, when
//! it holds anything a simulator could not have written.

use serde::{Deserialize, Serialize};

/// The most slot numbers a book holds (`common::graph::MAX_SLOTS`).
pub const MAX_ENTRIES: usize = common::graph::MAX_SLOTS;

/// Episode numbers stay below this (2^48: a thousand years of episodes
/// at a thousand a second), so that resuming never overflows.
pub const MAX_EPISODE: u64 = 1 << 48;

/// One slot number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Entry {
    /// How often the number was made on request (each making has training
    /// seeds of its own).
    pub created: u32,
    /// The episode the slot runs; none while the number is free.
    pub episode: Option<u64>,
    /// Made on request (freed when its actor leaves), not one of the
    /// simulator's first `--slots`.
    pub requested: bool,
}

/// The book, indexed by slot number.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Book {
    entries: Vec<Entry>,
}

/// Why a book's text was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BookError {
    #[error("not a slot book: {0}")]
    Parse(String),
    #[error("slot {slot}: number {slot} is not below {MAX_ENTRIES}")]
    Slot { slot: usize },
    #[error("slot {slot}: listed twice")]
    Twice { slot: usize },
    #[error("slot {slot}: episode {episode} is not below {MAX_EPISODE}")]
    Episode { slot: usize, episode: u64 },
    #[error(
        "slot {slot}: created {created} times, beyond the {} a seed range allows",
        u32::MAX / MAX_ENTRIES as u32
    )]
    Created { slot: usize, created: u32 },
    #[error("slot {slot}: requested, yet never created on request")]
    NeverCreated { slot: usize },
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    #[serde(default)]
    slot: Vec<Numbered>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Numbered {
    number: usize,
    created: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    episode: Option<u64>,
    requested: bool,
}

impl Book {
    /// Slot `slot`'s entry (a default one past the end).
    pub fn get(&self, slot: usize) -> Entry {
        self.entries.get(slot).copied().unwrap_or_default()
    }

    /// The slot numbers with an episode running, in order.
    pub fn open(&self) -> impl Iterator<Item = (usize, Entry)> + '_ {
        self.entries
            .iter()
            .enumerate()
            .filter(|(_, e)| e.episode.is_some())
            .map(|(i, e)| (i, *e))
    }

    fn entry(&mut self, slot: usize) -> &mut Entry {
        if self.entries.len() <= slot {
            self.entries.resize(slot + 1, Entry::default());
        }
        &mut self.entries[slot]
    }

    /// Slot `slot` now runs `episode`. Returns whether that changed the
    /// book.
    pub fn running(&mut self, slot: usize, episode: u64) -> bool {
        let e = self.entry(slot);
        let changed = e.episode != Some(episode);
        e.episode = Some(episode);
        changed
    }

    /// Slot `slot` was made on request, once more.
    pub fn created(&mut self, slot: usize) {
        let e = self.entry(slot);
        e.created = e.created.saturating_add(1);
        e.requested = true;
    }

    /// Slot `slot` was freed.
    pub fn freed(&mut self, slot: usize) {
        let e = self.entry(slot);
        e.episode = None;
        e.requested = false;
    }

    /// The episode slot `slot` starts at when the simulator resumes: the
    /// one after the episode it was running (0 for a slot never run).
    pub fn resume_episode(&self, slot: usize) -> u64 {
        self.get(slot).episode.map_or(0, |e| e + 1)
    }

    pub fn to_toml(&self) -> String {
        let file = File {
            slot: self
                .entries
                .iter()
                .enumerate()
                .filter(|(_, e)| **e != Entry::default())
                .map(|(number, e)| Numbered {
                    number,
                    created: e.created,
                    episode: e.episode,
                    requested: e.requested,
                })
                .collect(),
        };
        let body = toml::to_string(&file).unwrap_or_default();
        format!("# sim-proc's slot book: where each slot stands (see sim_proc::book)\n{body}")
    }

    pub fn from_toml(text: &str) -> Result<Self, BookError> {
        let file: File = toml::from_str(text).map_err(|e| BookError::Parse(e.to_string()))?;
        let mut book = Book::default();
        let mut seen = [false; MAX_ENTRIES];
        for n in file.slot {
            let slot = n.number;
            let entry = Entry {
                created: n.created,
                episode: n.episode,
                requested: n.requested,
            };
            if slot >= MAX_ENTRIES {
                return Err(BookError::Slot { slot });
            }
            if std::mem::replace(&mut seen[slot], true) {
                return Err(BookError::Twice { slot });
            }
            if let Some(episode) = entry.episode.filter(|&e| e >= MAX_EPISODE) {
                return Err(BookError::Episode { slot, episode });
            }
            if entry.created > u32::MAX / MAX_ENTRIES as u32 {
                return Err(BookError::Created {
                    slot,
                    created: entry.created,
                });
            }
            if entry.requested && entry.created == 0 {
                return Err(BookError::NeverCreated { slot });
            }
            *book.entry(slot) = entry;
        }
        Ok(book)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_book_survives_its_file_and_resumes_past_the_running_episodes() {
        let mut b = Book::default();
        assert!(b.running(0, 0));
        assert!(!b.running(0, 0));
        assert!(b.running(0, 41));
        b.created(3);
        b.running(3, 7);
        b.created(5);
        b.running(5, 2);
        b.freed(5);
        let again = Book::from_toml(&b.to_toml()).unwrap();
        assert_eq!(again, b);
        assert_eq!(again.resume_episode(0), 42);
        assert_eq!(again.resume_episode(3), 8);
        // Freed and never-run numbers start afresh.
        assert_eq!(again.resume_episode(5), 0);
        assert_eq!(again.resume_episode(9), 0);
        let open: Vec<usize> = again.open().map(|(i, _)| i).collect();
        assert_eq!(open, vec![0, 3]);
        assert_eq!(again.get(5).created, 1);
        assert!(again.get(3).requested && !again.get(5).requested);
        assert_eq!(Book::from_toml("").unwrap(), Book::default());
    }

    #[test]
    fn a_damaged_book_is_refused_by_its_field() {
        let cases = [
            (
                "[[slot]]\nnumber = 64\ncreated = 0\nrequested = false\n",
                "slot 64",
            ),
            (
                "[[slot]]\nnumber = 1\ncreated = 0\nrequested = false\nepisode = 1\n\
                 [[slot]]\nnumber = 1\ncreated = 0\nrequested = false\nepisode = 2\n",
                "listed twice",
            ),
            (
                "[[slot]]\nnumber = 0\ncreated = 0\nrequested = false\nepisode = 281474976710656\n",
                "episode 281474976710656",
            ),
            (
                "[[slot]]\nnumber = 0\ncreated = 4000000000\nrequested = true\n",
                "created 4000000000",
            ),
            (
                "[[slot]]\nnumber = 2\ncreated = 0\nrequested = true\n",
                "never created",
            ),
            (
                "[[slot]]\nnumber = -1\ncreated = 0\nrequested = false\n",
                "not a slot book",
            ),
            (
                "[[slot]]\nnumber = 0\ncreated = 0\nrequested = false\nseed = 3\n",
                "seed",
            ),
            ("garbage", "not a slot book"),
        ];
        for (text, says) in cases {
            let e = Book::from_toml(text).unwrap_err().to_string();
            assert!(e.contains(says), "{text:?}: {e}");
        }
    }
}
