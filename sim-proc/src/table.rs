//! The simulator's slot table, without the IPC: which slot numbers are
//! served, which episode each runs on which seeds, and the rules by which
//! numbers are granted, freed and restarted. `sim-proc`'s binary holds
//! the ports of each served number; it hands the table what arrives
//! (commands, requests, the clock, whether an actor is there:
//! [`Presence`]) and sends what the table answers ([`Out`]), after
//! writing the table's [`Book`] where it changed
//! ([`Table::take_changed`]), so that a book on disk is never older than
//! what the actors were sent.
//!
//! The rules, each tested below:
//! - **Start.** Slots `0..slots` open at the episode after the one their
//!   book ran (0 without a book). Where the book cannot be trusted, a
//!   slot whose actor outlived the last simulator starts at `far` (the
//!   actor skips what it has answered, so a lower number would never be
//!   driven). A slot made on request is served again while its actor
//!   commands it, on the seeds it had; one whose actor is gone is freed.
//! - **Grant.** A request gets the lowest number that no slot holds and
//!   no actor still commands (one that outlived its slot), up to
//!   `max_slots`; each creation of a number runs training seeds of its
//!   own, not the last holder's again.
//! - **Command.** A fresh, finite command of the graph's version steps
//!   its slot; others are dropped and counted. An ended episode's metrics
//!   and terminal observation go out, then the next episode's map and
//!   first observation (an evaluation slot that has run its seeds stops).
//! - **Departed.** A slot made on request is freed once its actor is gone,
//!   after it drove the slot or past [`GRACE`] to connect.
//! - **Silent.** A driven slot without commands for [`SILENT`] restarts
//!   its episode for whoever attaches next (training), or waits for its
//!   seed's actor (evaluation).

use std::time::{Duration, Instant};

use common::graph::{Command, Observation};
use common::graph::{GRAPH_VERSION, MAX_SLOTS};
use common::mixture::Mixture;

use crate::book::Book;
use crate::env::{EpisodeMetrics, Mode};
use crate::scenario::ScenarioError;
use crate::slot::{Slot, slot_config};

/// A driven slot without commands this long has its episode restarted
/// (and, made on request, is freed if its actor is gone).
pub const SILENT: Duration = Duration::from_secs(10);

/// How long the actor of a slot made on request has to connect.
pub const GRACE: Duration = Duration::from_secs(30);

/// Whether an actor commands slot number `i` (its command publisher is
/// there).
pub trait Presence {
    fn commanded(&self, i: usize) -> bool;
}

impl<F: Fn(usize) -> bool> Presence for F {
    fn commanded(&self, i: usize) -> bool {
        self(i)
    }
}

/// What the binary sends for the table, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Out {
    /// Slot `i`'s current map (before its episode's first observation).
    Map(usize),
    /// Slot `i`'s current observation.
    Observation(usize),
    /// Slot `i`'s episode ended: its last observation, as it is.
    Terminal(usize, Box<Observation>),
    /// Slot `i`'s episode ended with these metrics.
    Ended(usize, EpisodeMetrics),
}

/// What became of a silent slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Silence {
    /// A training slot: its episode was restarted (its map and first
    /// observation are among the outs).
    Restarted(usize),
    /// An evaluation slot: its episode waits for its seed's actor.
    Waits(usize),
}

/// How the table starts.
#[derive(Debug, Clone)]
pub struct Setup {
    pub mixture: Mixture,
    /// Slots served from the start, `0..slots`.
    pub slots: usize,
    /// The most slots, counting those made on request (training only).
    pub max_slots: usize,
    /// Evaluation: the seeds, dealt to the slots in turn (slot i of K runs
    /// the i-th, (i+K)-th, ...). `None`: training.
    pub eval_seeds: Option<Vec<u64>>,
    /// Where the last simulator left the slots.
    pub book: Book,
    /// The book cannot be trusted (damaged, or lost by a simulator that
    /// died): slots whose actors outlived it start at `far`.
    pub untrusted: bool,
    pub far: u64,
}

/// A served slot: its environment, and when its actor last commanded it.
struct Entry {
    slot: Slot,
    last: Option<Instant>,
    /// Made on request (when): freed when its actor leaves.
    requested: Option<Instant>,
    /// Its actor has sent a command.
    driven: bool,
}

/// The served slots, by number (a freed number leaves a hole).
pub struct Table {
    mixture: Mixture,
    entries: Vec<Option<Entry>>,
    max_slots: usize,
    eval: bool,
    book: Book,
    changed: bool,
    /// Commands applied, episodes ended, commands dropped.
    pub steps: u64,
    pub episodes: u64,
    pub dropped: u64,
}

impl Table {
    /// The table of `setup`, and what to send first: each served slot's
    /// map and first observation. `presence` tells whether an actor
    /// outlived the last simulator on a number.
    pub fn start(
        setup: Setup,
        presence: &impl Presence,
        now: Instant,
    ) -> Result<(Self, Vec<Out>), ScenarioError> {
        let Setup {
            mixture,
            slots,
            max_slots,
            eval_seeds,
            book,
            untrusted,
            far,
        } = setup;
        let mut t = Self {
            mixture,
            entries: Vec::with_capacity(max_slots),
            max_slots,
            eval: eval_seeds.is_some(),
            book,
            changed: false,
            steps: 0,
            episodes: 0,
            dropped: 0,
        };
        let mut outs = Vec::new();
        for i in 0..slots {
            let slot = match &eval_seeds {
                Some(seeds) => {
                    let mine = seeds.iter().copied().skip(i).step_by(slots).collect();
                    t.changed |= t.book.running(i, 0);
                    Slot::new(slot_config(t.mixture.first(), i), Mode::Eval(mine))?
                }
                None => {
                    let episode = if untrusted && presence.commanded(i) {
                        far
                    } else {
                        t.book.resume_episode(i)
                    };
                    t.changed |= t.book.running(i, episode);
                    Slot::mixed(&t.mixture, i, episode)?
                }
            };
            t.put(i, slot, None);
            outs.extend([Out::Map(i), Out::Observation(i)]);
        }
        let held: Vec<(usize, u32)> = t
            .book
            .open()
            .filter(|(i, e)| e.requested && *i >= slots)
            .map(|(i, e)| (i, e.created))
            .collect();
        for (i, created) in held {
            if i >= max_slots || !presence.commanded(i) {
                t.book.freed(i);
                t.changed = true;
                continue;
            }
            let seeds = i + MAX_SLOTS * (created.max(1) as usize - 1);
            let episode = t.book.resume_episode(i);
            t.changed |= t.book.running(i, episode);
            let slot = Slot::mixed(&t.mixture, seeds, episode)?;
            t.put(i, slot, Some(now));
            outs.extend([Out::Map(i), Out::Observation(i)]);
        }
        Ok((t, outs))
    }

    fn put(&mut self, i: usize, slot: Slot, requested: Option<Instant>) {
        if self.entries.len() <= i {
            self.entries.resize_with(i + 1, || None);
        }
        self.entries[i] = Some(Entry {
            slot,
            last: None,
            requested,
            driven: false,
        });
    }

    /// The served numbers, in order.
    pub fn served(&self) -> impl Iterator<Item = usize> + '_ {
        self.entries
            .iter()
            .enumerate()
            .filter(|(_, e)| e.is_some())
            .map(|(i, _)| i)
    }

    /// Served slot `i`.
    pub fn slot(&self, i: usize) -> Option<&Slot> {
        self.entries.get(i)?.as_ref().map(|e| &e.slot)
    }

    /// Whether slot `i` was made on request.
    pub fn requested(&self, i: usize) -> bool {
        self.entries
            .get(i)
            .is_some_and(|e| e.as_ref().is_some_and(|e| e.requested.is_some()))
    }

    pub fn max_slots(&self) -> usize {
        self.max_slots
    }

    /// The book as it stands.
    pub fn book(&self) -> &Book {
        &self.book
    }

    /// Whether the book changed since the last call: the binary writes it
    /// before it sends the outs that came with the change.
    pub fn take_changed(&mut self) -> bool {
        std::mem::take(&mut self.changed)
    }

    /// A request of graph version `version`: the number granted, and what
    /// to send on it, or why not. The binary opens the number's ports
    /// before it sends; where that fails, it gives the number back
    /// ([`Table::free`]).
    pub fn grant(
        &mut self,
        version: u32,
        presence: &impl Presence,
        now: Instant,
    ) -> Result<(usize, Vec<Out>), String> {
        if version != GRAPH_VERSION {
            return Err(format!(
                "it speaks graph version {version}, this {GRAPH_VERSION}"
            ));
        }
        let unused =
            |i: usize| self.entries.get(i).is_none_or(|e| e.is_none()) && !presence.commanded(i);
        let Some(i) = (0..self.max_slots).find(|&i| unused(i)) else {
            return Err(format!("all {} slots are taken", self.max_slots));
        };
        // Each creation of a number has training seeds of its own.
        let seeds = i + MAX_SLOTS * self.book.get(i).created as usize;
        self.book.created(i);
        self.book.running(i, 0);
        self.changed = true;
        match Slot::mixed(&self.mixture, seeds, 0) {
            Ok(slot) => {
                self.put(i, slot, Some(now));
                Ok((i, vec![Out::Map(i), Out::Observation(i)]))
            }
            Err(e) => {
                self.book.freed(i);
                Err(format!("slot {i}: {e}"))
            }
        }
    }

    /// Frees slot `i` (its ports could not be opened, or its actor left).
    pub fn free(&mut self, i: usize) {
        if let Some(e) = self.entries.get_mut(i) {
            *e = None;
        }
        self.book.freed(i);
        self.changed = true;
    }

    /// A command for slot `i`, arrived at `now`: what to send. A command
    /// for a number not served is dropped.
    pub fn command(
        &mut self,
        i: usize,
        cmd: &Command,
        now: Instant,
    ) -> Result<Vec<Out>, ScenarioError> {
        let Some(Some(e)) = self.entries.get_mut(i) else {
            self.dropped += 1;
            return Ok(Vec::new());
        };
        let applied = match e.slot.apply(cmd)? {
            Ok(applied) => applied,
            Err(_) => {
                self.dropped += 1;
                return Ok(Vec::new());
            }
        };
        self.steps += 1;
        e.last = Some(now);
        e.driven = true;
        let mut outs = Vec::new();
        if applied.ended {
            self.episodes += 1;
            if let Some(m) = e.slot.take_metrics() {
                outs.push(Out::Ended(i, m));
            }
            if let Some(end) = e.slot.take_terminal() {
                outs.push(Out::Terminal(i, Box::new(end)));
            }
            if e.slot.finished() {
                e.last = None;
                return Ok(outs);
            }
            self.changed |= self.book.running(i, e.slot.observation().episode);
            outs.push(Out::Map(i));
        }
        outs.push(Out::Observation(i));
        Ok(outs)
    }

    /// Whether a driven slot has been silent for [`SILENT`] at `now` (its
    /// actor may have died without a word: the binary reclaims dead nodes
    /// first, so that [`Table::free_departed`] sees it gone).
    pub fn any_silent(&self, now: Instant) -> bool {
        self.entries.iter().flatten().any(|e| {
            e.last
                .is_some_and(|t| now.saturating_duration_since(t) >= SILENT)
        })
    }

    /// Frees each slot made on request whose actor left (after it drove
    /// the slot, or past [`GRACE`] to connect); one whose actor is there
    /// but silent keeps it. Returns the numbers freed.
    pub fn free_departed(&mut self, presence: &impl Presence, now: Instant) -> Vec<usize> {
        let leaving: Vec<usize> = self
            .entries
            .iter()
            .enumerate()
            .filter_map(|(i, e)| {
                let e = e.as_ref()?;
                let at = e.requested?;
                let gone = (e.driven || now.saturating_duration_since(at) >= GRACE)
                    && !presence.commanded(i);
                gone.then_some(i)
            })
            .collect();
        for &i in &leaving {
            self.free(i);
        }
        leaving
    }

    /// Each driven slot silent for [`SILENT`] at `now`: restarted (what to
    /// send is in the outs) or left waiting.
    pub fn restart_silent(
        &mut self,
        now: Instant,
    ) -> Result<(Vec<Silence>, Vec<Out>), ScenarioError> {
        let (mut silences, mut outs) = (Vec::new(), Vec::new());
        for (i, e) in self.entries.iter_mut().enumerate() {
            let Some(e) = e else { continue };
            if e.last
                .is_none_or(|t| now.saturating_duration_since(t) < SILENT)
            {
                continue;
            }
            e.last = None;
            if self.eval {
                // An evaluation episode belongs to its seed.
                silences.push(Silence::Waits(i));
                continue;
            }
            e.slot.restart()?;
            self.changed |= self.book.running(i, e.slot.observation().episode);
            silences.push(Silence::Restarted(i));
            outs.extend([Out::Map(i), Out::Observation(i)]);
        }
        Ok((silences, outs))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::ScenarioConfig;
    use common::kinematics::Twist;

    fn setup(slots: usize, max_slots: usize) -> Setup {
        Setup {
            mixture: Mixture::single(ScenarioConfig::room_10x15()),
            slots,
            max_slots,
            eval_seeds: None,
            book: Book::default(),
            untrusted: false,
            far: 1 << 40,
        }
    }

    fn nobody(_: usize) -> bool {
        false
    }

    /// The command answering slot `i`'s current observation.
    fn answer(t: &Table, i: usize, twist: Twist) -> Command {
        let obs = t.slot(i).unwrap().observation();
        Command::reply(&obs, twist)
    }

    /// The observations that `outs` sends, by slot.
    fn observed(outs: &[Out]) -> Vec<usize> {
        outs.iter()
            .filter_map(|o| match o {
                Out::Observation(i) => Some(*i),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_first_start_opens_each_slot_at_episode_0_even_with_its_actor_waiting() {
        let now = Instant::now();
        let (mut t, outs) = Table::start(setup(2, 4), &|_| true, now).unwrap();
        assert_eq!(
            outs,
            [
                Out::Map(0),
                Out::Observation(0),
                Out::Map(1),
                Out::Observation(1)
            ]
        );
        assert!(t.take_changed());
        let book: Vec<_> = t.book().open().map(|(i, e)| (i, e.episode)).collect();
        assert_eq!(book, [(0, Some(0)), (1, Some(0))]);
        // Each slot runs its own training seeds.
        let seeds = |i| t.slot(i).unwrap().env.config().seeds.train;
        assert_ne!(seeds(0), seeds(1));
    }

    #[test]
    fn a_resumed_table_goes_on_after_its_book_and_an_untrusted_one_far_ahead() {
        let now = Instant::now();
        let mut book = Book::default();
        book.running(0, 25);
        book.running(1, 7);
        let (t, _) = Table::start(
            Setup {
                book,
                ..setup(2, 2)
            },
            &nobody,
            now,
        )
        .unwrap();
        let episode = |t: &Table, i| t.slot(i).unwrap().observation().episode;
        assert_eq!((episode(&t, 0), episode(&t, 1)), (26, 8));
        // Untrusted: slot 1's actor outlived the last simulator, slot 0's
        // did not.
        let s = Setup {
            untrusted: true,
            ..setup(2, 2)
        };
        let (t, _) = Table::start(s, &|i| i == 1, now).unwrap();
        assert_eq!((episode(&t, 0), episode(&t, 1)), (0, 1 << 40));
    }

    #[test]
    fn a_slot_made_on_request_is_served_again_only_while_its_actor_is_there() {
        let now = Instant::now();
        let mut book = Book::default();
        book.running(0, 3);
        for i in [2, 3] {
            book.created(i);
            book.created(i);
            book.running(i, 11);
        }
        let (mut t, outs) = Table::start(
            Setup {
                book,
                ..setup(1, 4)
            },
            &|i| i == 2,
            now,
        )
        .unwrap();
        assert_eq!(observed(&outs), [0, 2]);
        assert!(t.requested(2) && t.slot(3).is_none());
        assert_eq!(t.slot(2).unwrap().observation().episode, 12);
        // The seeds it had: its second creation's.
        let second = Slot::mixed(&t.mixture, 2 + MAX_SLOTS, 12).unwrap();
        assert_eq!(
            t.slot(2).unwrap().env.config().seeds.train,
            second.env.config().seeds.train
        );
        assert!(t.take_changed());
        assert_eq!(t.book().get(3).episode, None);
    }

    #[test]
    fn a_request_gets_the_lowest_free_number_with_seeds_of_its_own() {
        let now = Instant::now();
        let (mut t, _) = Table::start(setup(1, 4), &nobody, now).unwrap();
        // Number 1 is commanded by an actor that outlived its slot.
        let outlived = |i: usize| i == 1;
        let (i, outs) = t.grant(GRAPH_VERSION, &outlived, now).unwrap();
        assert_eq!((i, outs), (2, vec![Out::Map(2), Out::Observation(2)]));
        let seeds = |t: &Table| t.slot(2).unwrap().env.config().seeds.train;
        let first = seeds(&t);
        assert_eq!(t.grant(GRAPH_VERSION, &outlived, now).unwrap().0, 3);
        let full = t.grant(GRAPH_VERSION, &outlived, now).unwrap_err();
        assert!(full.contains("all 4 slots are taken"), "{full}");
        let old = t.grant(GRAPH_VERSION - 1, &nobody, now).unwrap_err();
        assert!(old.contains("graph version"), "{old}");
        // Freed and granted again: the number runs other seeds.
        t.free(2);
        assert_eq!(t.grant(GRAPH_VERSION, &outlived, now).unwrap().0, 2);
        assert_ne!(seeds(&t), first);
        assert_eq!(t.book().get(2).created, 2);
    }

    #[test]
    fn commands_step_their_slot_and_an_ended_episode_books_the_next() {
        let now = Instant::now();
        let (mut t, _) = Table::start(setup(1, 1), &nobody, now).unwrap();
        t.take_changed();
        // A stale command (answering nothing) is dropped.
        let mut stale = answer(&t, 0, Twist::new(0.1, 0.0));
        stale.step += 1000;
        assert!(t.command(0, &stale, now).unwrap().is_empty());
        assert!(t.command(5, &stale, now).unwrap().is_empty());
        assert_eq!(t.dropped, 2);
        // Spin on the spot until the episode times out.
        let mut ended = None;
        for k in 0..10_000 {
            let cmd = answer(&t, 0, Twist::new(0.0, 0.5));
            let outs = t.command(0, &cmd, now).unwrap();
            if outs.iter().any(|o| matches!(o, Out::Ended(0, _))) {
                ended = Some((k, outs));
                break;
            }
            assert_eq!(outs, [Out::Observation(0)]);
            assert!(!t.take_changed());
        }
        let (_, outs) = ended.expect("an episode ends");
        assert!(matches!(outs[0], Out::Ended(0, _)));
        assert!(matches!(outs[1], Out::Terminal(0, _)));
        assert_eq!(&outs[2..], [Out::Map(0), Out::Observation(0)]);
        assert!(t.take_changed());
        assert_eq!(t.book().get(0).episode, Some(1));
        assert_eq!(t.episodes, 1);
    }

    #[test]
    fn a_departed_actor_frees_its_requested_slot_and_a_silent_one_restarts() {
        let t0 = Instant::now();
        let (mut t, _) = Table::start(setup(1, 3), &nobody, t0).unwrap();
        let (i, _) = t.grant(GRAPH_VERSION, &nobody, t0).unwrap();
        // Not yet connected, within the grace: kept.
        assert!(t.free_departed(&nobody, t0 + GRACE / 2).is_empty());
        // Past the grace without an actor: freed.
        assert_eq!(t.free_departed(&nobody, t0 + GRACE), [i]);
        assert!(t.slot(i).is_none() && t.book().get(i).episode.is_none());
        // A slot that was driven is freed as soon as its actor is gone;
        // one whose actor is there keeps it, however silent.
        let (j, _) = t.grant(GRAPH_VERSION, &nobody, t0).unwrap();
        let cmd = answer(&t, j, Twist::new(0.1, 0.0));
        t.command(j, &cmd, t0).unwrap();
        assert!(t.free_departed(&|_| true, t0 + SILENT * 3).is_empty());
        assert_eq!(t.free_departed(&nobody, t0 + Duration::from_secs(1)), [j]);
        // A slot of the first ones is never freed; silent, it restarts
        // its episode with the next number.
        let cmd = answer(&t, 0, Twist::new(0.1, 0.0));
        t.command(0, &cmd, t0).unwrap();
        assert!(!t.any_silent(t0 + SILENT / 2));
        assert!(t.any_silent(t0 + SILENT));
        assert!(t.free_departed(&nobody, t0 + SILENT).is_empty());
        t.take_changed();
        let (silences, outs) = t.restart_silent(t0 + SILENT).unwrap();
        assert_eq!(silences, [Silence::Restarted(0)]);
        assert_eq!(outs, [Out::Map(0), Out::Observation(0)]);
        assert!(t.take_changed());
        assert_eq!(t.book().get(0).episode, Some(1));
        // Restarted once, not at every tick after.
        assert!(t.restart_silent(t0 + SILENT * 2).unwrap().0.is_empty());
    }

    #[test]
    fn evaluation_slots_deal_the_seeds_in_turn_and_a_silent_one_waits() {
        let now = Instant::now();
        let s = Setup {
            eval_seeds: Some(vec![10, 11, 12, 13, 14]),
            ..setup(2, 2)
        };
        let (mut t, _) = Table::start(s, &nobody, now).unwrap();
        let seeds = |t: &Table, i| t.slot(i).unwrap().env.mode().clone();
        assert_eq!(seeds(&t, 0), Mode::Eval(vec![10, 12, 14]));
        assert_eq!(seeds(&t, 1), Mode::Eval(vec![11, 13]));
        let cmd = answer(&t, 1, Twist::new(0.1, 0.0));
        t.command(1, &cmd, now).unwrap();
        let (silences, outs) = t.restart_silent(now + SILENT).unwrap();
        assert_eq!((silences, outs), (vec![Silence::Waits(1)], vec![]));
        // And no request is granted beyond the slots.
        assert!(t.grant(GRAPH_VERSION, &nobody, now).is_err());
    }
}
