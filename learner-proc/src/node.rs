//! The learner process's state and its phases, without IPC or files: what
//! `learner-proc` runs between its ports, and what the tests drive with
//! hand-made batches and a scripted clock.
//!
//! One turn of the process's loop is these phases, in this order:
//!
//! 1. [`Learner::ingest`] every transitions batch that came: checked
//!    against its header and the world's bounds, dropped whole and counted
//!    where it fails, stored in the replay memory otherwise;
//! 2. [`Learner::learn`]: one update once the memory holds enough, which
//!    says whether a checkpoint is due (the binary writes
//!    [`Learner::checkpoint`] and tells [`Learner::saved`] how it went);
//! 3. [`Learner::publication`]: the weights version to publish when one is
//!    owed (every `publish_every` updates, and at the start), tried again
//!    once a second while the disk fails;
//! 4. [`Learner::report`]: the figures, about once a second.
//!
//! Weights versions only grow within a run, across restarts too
//! ([`first_version`]): actors take only a version newer than the one they
//! hold.

use crate::checkpoint::Schedule;
use crate::replay::{ReplayError, ReplayHeader, TransitionReplay};
use crate::train::{Agent, TrainConfig, TrainError};
use common::graph::{
    GRAPH_VERSION, LearnerStats, MAX_SLOTS, OutOfBounds, TransitionBounds, TransitionHeader,
    WireTransition,
};
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// How often the learner publishes and checkpoints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setup {
    /// Updates between weight publications (at least 1).
    pub publish_every: u64,
    /// Updates between checkpoints (at least 1).
    pub checkpoint_every: u64,
    /// Time between checkpoints, whatever the count (`None`: by count
    /// only).
    pub checkpoint_interval: Option<Duration>,
}

/// The figures are made this often, and a publication the disk refused is
/// tried again this often.
pub const PERIOD: Duration = Duration::from_secs(1);

/// A checkpoint's header: the learner's counts and its settings, and with
/// the memory kept, where the memory's sections are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointHeader {
    pub updates: u64,
    pub weights_version: u64,
    pub transitions: u64,
    pub train: TrainConfig,
    /// With the memory kept: the memory saved in the sections named
    /// `replay.*`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay: Option<ReplayHeader>,
}

/// The container kind of a learner's checkpoint.
pub const CHECKPOINT_KIND: &str = "learner";

/// What a checkpoint holds, decoded and checked.
#[derive(Debug)]
pub struct Resumed {
    pub header: CheckpointHeader,
    pub agent: Agent,
    pub memory: Option<TransitionReplay>,
}

/// Why a checkpoint does not load.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error(transparent)]
    Container(#[from] common::container::ContainerError),
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Weights(#[from] common::nets::WeightsError),
    #[error("replay memory: {0}")]
    Replay(#[from] ReplayError),
}

/// Decodes a checkpoint of a run on `scenarios`. A damaged memory fails
/// it like damaged weights (the binary then tries the one before), and so
/// does a memory holding a transition the live check would refuse
/// ([`TransitionBounds`] of the checkpoint's own settings): a checkpoint
/// file is as untrusted as a batch from a host.
pub fn decode_checkpoint<'a>(
    bytes: &[u8],
    scenarios: impl IntoIterator<Item = &'a common::config::ScenarioConfig>,
) -> Result<Resumed, CheckpointError> {
    let (header, sections): (CheckpointHeader, _) =
        common::container::read(CHECKPOINT_KIND, bytes)?;
    header.train.validate()?;
    let (blobs, rest): (Vec<_>, Vec<_>) = sections
        .into_iter()
        .partition(|(n, _)| n.starts_with("blob"));
    let mut agent = Agent::new(&header.train);
    agent.restore(blobs.into_iter().map(|(_, b)| b).collect(), header.updates)?;
    let memory = match &header.replay {
        Some(r) => Some(TransitionReplay::restore(
            header.train.capacity,
            header.train.alpha,
            header.train.encoding.dims(),
            r,
            &rest,
        )?),
        None => None,
    };
    if let Some(m) = &memory {
        let t = &header.train;
        let bounds = TransitionBounds::new(&t.encoding, scenarios, t.reward.as_ref(), t.n_step);
        let mut row = Vec::with_capacity(common::graph::stride(m.obs_dim()));
        for i in 0..m.len() {
            row.clear();
            m.get(i).wire().write(&mut row);
            bounds.check(&row).map_err(|e| {
                ReplayError::new(format!(
                    "stored transition {i}: {} = {} is outside [{}, {}]",
                    e.field, e.value, e.lo, e.hi
                ))
            })?;
        }
    }
    Ok(Resumed {
        header,
        agent,
        memory,
    })
}

/// The weights version a learner starts above: the checkpoint's, plus the
/// publications that may have followed it before the next checkpoint (at
/// most one per `publish_every` updates, and they may be in the actors'
/// hands), and never below `on_disk`, the run's latest as its version file
/// holds it.
pub fn first_version(checkpointed: Option<u64>, setup: &Setup, on_disk: u64) -> u64 {
    let after = checkpointed.map_or(0, |v| {
        v + setup
            .checkpoint_every
            .max(1)
            .div_ceil(setup.publish_every.max(1))
            + 1
    });
    after.max(on_disk)
}

/// Why a batch was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refused {
    #[error(
        "a header of {count} transitions of {obs_dim} floats (version {version}) for a payload of {floats} floats (observations here: {expected} floats, version {GRAPH_VERSION})"
    )]
    Header {
        version: u32,
        count: u32,
        obs_dim: u32,
        floats: usize,
        expected: usize,
    },
    #[error(transparent)]
    OutOfBounds(#[from] OutOfBounds),
}

/// What the learner has taken in since it started (a resumed learner's
/// transitions include the checkpoint's).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    pub transitions: u64,
    /// Transitions that came with the actor's priority.
    pub prioritized: u64,
    /// Batches dropped.
    pub dropped: u64,
}

/// A running mean.
#[derive(Debug, Clone, Copy, Default)]
struct Mean {
    sum: f64,
    n: u64,
}

impl Mean {
    fn add(&mut self, x: f32) {
        self.sum += x as f64;
        self.n += 1;
    }

    /// NaN without samples.
    fn value(&self) -> f32 {
        if self.n == 0 {
            f32::NAN
        } else {
            (self.sum / self.n as f64) as f32
        }
    }
}

/// What the figures since the last report are made of.
#[derive(Debug, Clone)]
struct Window {
    since: Instant,
    updates: u64,
    transitions: u64,
    per_actor: [u64; MAX_SLOTS],
    critic: Mean,
    actor: Mean,
}

impl Window {
    fn new(since: Instant, updates: u64, transitions: u64) -> Self {
        Self {
            since,
            updates,
            transitions,
            per_actor: [0; MAX_SLOTS],
            critic: Mean::default(),
            actor: Mean::default(),
        }
    }
}

/// Whether the files the learner writes can be written: a full disk (or a
/// folder gone read-only) pauses checkpoints and publications, and the
/// learner trains on and tries again at the next one, instead of ending
/// the run.
#[derive(Debug, Clone, Copy, Default)]
struct Disk {
    /// Writes that failed since the start.
    errors: u64,
    failing: bool,
}

/// The learner: its agent, memory and counts, and the rules for when it
/// publishes, checkpoints and reports.
#[derive(Debug)]
pub struct Learner {
    cfg: TrainConfig,
    agent: Agent,
    memory: TransitionReplay,
    bounds: TransitionBounds,
    rng: StdRng,
    setup: Setup,
    schedule: Schedule,
    weights_version: u64,
    owed: bool,
    last_try: Option<Instant>,
    disk: Disk,
    counts: Counts,
    window: Window,
}

impl Learner {
    /// A learner with `cfg`, or with what `resumed` holds (its settings
    /// replace `cfg`), bounding the transitions it accepts by
    /// `scenarios`. Its first publication is owed at once and is version
    /// `first_version + 1` (see [`first_version`]).
    pub fn new<'a>(
        cfg: TrainConfig,
        scenarios: impl IntoIterator<Item = &'a common::config::ScenarioConfig>,
        setup: Setup,
        resumed: Option<Resumed>,
        first_version: u64,
        now: Instant,
    ) -> Self {
        let (cfg, agent, memory, transitions) = match resumed {
            Some(r) => (r.header.train, r.agent, r.memory, r.header.transitions),
            None => (cfg.clone(), Agent::new(&cfg), None, 0),
        };
        let memory = memory
            .unwrap_or_else(|| TransitionReplay::new(cfg.capacity, cfg.alpha, cfg.encoding.dims()));
        let bounds =
            TransitionBounds::new(&cfg.encoding, scenarios, cfg.reward.as_ref(), cfg.n_step);
        // Its own stream, apart from every actor's exploration.
        let rng = StdRng::seed_from_u64(
            cfg.seed
                ^ (1u64 << 40)
                    .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    .rotate_left(17),
        );
        let updates = agent.updates();
        Self {
            schedule: Schedule::new(
                setup.checkpoint_every,
                setup.checkpoint_interval,
                updates,
                now,
            ),
            setup,
            cfg,
            agent,
            memory,
            bounds,
            rng,
            weights_version: first_version,
            owed: true,
            last_try: None,
            disk: Disk::default(),
            counts: Counts {
                transitions,
                ..Counts::default()
            },
            window: Window::new(now, updates, transitions),
        }
    }

    pub fn cfg(&self) -> &TrainConfig {
        &self.cfg
    }

    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    pub fn memory(&self) -> &TransitionReplay {
        &self.memory
    }

    pub fn counts(&self) -> Counts {
        self.counts
    }

    pub fn updates(&self) -> u64 {
        self.agent.updates()
    }

    /// The latest version published.
    pub fn weights_version(&self) -> u64 {
        self.weights_version
    }

    /// Whether the memory holds enough to learn from.
    pub fn ready(&self) -> bool {
        self.memory.len() >= self.cfg.warmup.max(self.cfg.batch)
    }

    /// Takes in a batch `header` describes: every transition goes into the
    /// memory, or none (the batch is counted as dropped).
    pub fn ingest(&mut self, header: &TransitionHeader, data: &[f32]) -> Result<u32, Refused> {
        let expected = self.memory.obs_dim();
        let checked = if !header.valid(data.len()) || header.obs_dim as usize != expected {
            Err(Refused::Header {
                version: header.version,
                count: header.count,
                obs_dim: header.obs_dim,
                floats: data.len(),
                expected,
            })
        } else {
            self.bounds.check(data).map_err(Refused::from)
        };
        if let Err(why) = checked {
            self.counts.dropped += 1;
            return Err(why);
        }
        for t in WireTransition::read(header, data) {
            self.counts.prioritized += t.priority.is_some() as u64;
            self.memory.push(&t, t.priority.map(f64::from));
            self.counts.transitions += 1;
        }
        if let Some(n) = self.window.per_actor.get_mut(header.actor as usize) {
            *n += header.count as u64;
        }
        Ok(header.count)
    }

    /// One update, once the memory holds enough; whether a checkpoint is
    /// due after it. An update skipped as not finite publishes and saves
    /// nothing.
    pub fn learn(&mut self, now: Instant) -> bool {
        if !self.ready() {
            return false;
        }
        let before = self.agent.updates();
        let (critic, actor) =
            crate::train::learn(&self.cfg, &mut self.agent, &mut self.memory, &mut self.rng);
        self.window.critic.add(critic);
        if let Some(a) = actor {
            self.window.actor.add(a);
        }
        let u = self.agent.updates();
        if u == before {
            return false;
        }
        if u.is_multiple_of(self.setup.publish_every.max(1)) {
            self.owed = true;
        }
        self.schedule.due(u, now)
    }

    /// The checkpoint's bytes, with the memory too where `keep_replay`.
    pub fn checkpoint(&self, keep_replay: bool) -> Result<Vec<u8>, TrainError> {
        let header = CheckpointHeader {
            updates: self.agent.updates(),
            weights_version: self.weights_version,
            transitions: self.counts.transitions,
            train: self.cfg.clone(),
            replay: keep_replay.then(|| self.memory.header()),
        };
        if !keep_replay {
            return self.agent.to_container(CHECKPOINT_KIND, &header);
        }
        let sections = self.memory.sections();
        let extra: Vec<(&str, &[u8])> = sections.iter().map(|(n, b)| (*n, b.as_slice())).collect();
        self.agent
            .to_container_with(CHECKPOINT_KIND, &header, &extra)
    }

    /// Notes how writing a due checkpoint (`what`) went, at `now`: the
    /// next is due at the next interval, whether this one was written or
    /// not. Returns a line to log where the disk's state changed.
    pub fn saved(
        &mut self,
        what: &str,
        result: Result<(), impl std::fmt::Display>,
        now: Instant,
    ) -> Option<String> {
        self.schedule.saved(self.agent.updates(), now);
        self.wrote(what, result)
    }

    /// Notes how a write of `what` went. Returns a line to log where the
    /// disk's state changed: the first failure, and the first success
    /// after failures.
    pub fn wrote(
        &mut self,
        what: &str,
        result: Result<(), impl std::fmt::Display>,
    ) -> Option<String> {
        match result {
            Ok(()) => std::mem::take(&mut self.disk.failing)
                .then(|| format!("{what} written again; checkpoints and publications go on")),
            Err(e) => {
                self.disk.errors += 1;
                (!std::mem::replace(&mut self.disk.failing, true)).then(|| {
                    format!(
                        "warning: cannot write {what} ({e:#}); checkpoints and weights publications are paused until it can be written, training goes on"
                    )
                })
            }
        }
    }

    /// The version to publish now, where a publication is owed: at once,
    /// and while the disk fails, once a [`PERIOD`] (actors without weights
    /// send nothing to learn from). The binary puts the version on disk,
    /// then the weights on the wire, and calls [`Self::published`].
    pub fn publication(&mut self, now: Instant) -> Option<u64> {
        let waited = self
            .last_try
            .is_none_or(|t| now.saturating_duration_since(t) >= PERIOD);
        if !self.owed || (self.disk.failing && !waited) {
            return None;
        }
        self.last_try = Some(now);
        Some(self.weights_version + 1)
    }

    /// Notes that the version [`Self::publication`] gave went out.
    pub fn published(&mut self) {
        self.weights_version += 1;
        self.owed = false;
    }

    /// The figures since the last report, once a [`PERIOD`] has passed.
    pub fn report(&mut self, now: Instant) -> Option<LearnerStats> {
        let secs = now.saturating_duration_since(self.window.since);
        if secs < PERIOD {
            return None;
        }
        let secs = secs.as_secs_f32();
        let w = std::mem::replace(
            &mut self.window,
            Window::new(now, self.agent.updates(), self.counts.transitions),
        );
        let mut stats = LearnerStats {
            version: GRAPH_VERSION,
            updates: self.agent.updates(),
            updates_per_s: (self.agent.updates() - w.updates) as f32 / secs,
            replay: self.memory.len() as u64,
            transitions: self.counts.transitions,
            transitions_per_s: (self.counts.transitions - w.transitions) as f32 / secs,
            dropped: self.counts.dropped,
            weights_version: self.weights_version,
            critic_loss: w.critic.value(),
            actor_loss: w.actor.value(),
            skipped: self.agent.skipped(),
            disk_errors: self.disk.errors,
            ..LearnerStats::default()
        };
        for (rate, n) in stats.per_actor.iter_mut().zip(w.per_actor) {
            *rate = n as f32 / secs;
        }
        Some(stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::ScenarioConfig;
    use common::graph::stride;

    fn small() -> TrainConfig {
        let mut cfg = TrainConfig {
            warmup: 16,
            batch: 8,
            capacity: 1000,
            ..TrainConfig::default()
        };
        cfg.td3.hidden = 16;
        cfg
    }

    fn setup(publish_every: u64, checkpoint_every: u64) -> Setup {
        Setup {
            publish_every,
            checkpoint_every,
            checkpoint_interval: None,
        }
    }

    fn room() -> ScenarioConfig {
        ScenarioConfig::resolve("room-10x15").unwrap()
    }

    fn learner(cfg: TrainConfig, setup: Setup, now: Instant) -> Learner {
        Learner::new(cfg, [&room()], setup, None, 0, now)
    }

    /// A sound batch of `count` transitions from `actor`, each with an
    /// actor's priority where `prioritized`.
    fn batch(
        cfg: &TrainConfig,
        actor: u32,
        count: u32,
        prioritized: bool,
    ) -> (TransitionHeader, Vec<f32>) {
        let obs_dim = cfg.encoding.dims();
        let (s, n) = (vec![0.25f32; obs_dim], vec![0.3f32; obs_dim]);
        let mut data = Vec::new();
        for i in 0..count {
            WireTransition {
                state: &s,
                action: [0.5, -0.5],
                reward: 0.1 * i as f32,
                discount: 0.97,
                priority: prioritized.then_some(0.5),
                next: &n,
            }
            .write(&mut data);
        }
        let header = TransitionHeader {
            version: GRAPH_VERSION,
            actor,
            count,
            obs_dim: obs_dim as u32,
        };
        assert_eq!(data.len(), count as usize * stride(obs_dim));
        (header, data)
    }

    #[test]
    fn a_batch_goes_in_whole_or_not_at_all_and_each_refusal_is_counted() {
        let now = Instant::now();
        let cfg = small();
        let mut l = learner(cfg.clone(), setup(10, 100), now);
        let (h, data) = batch(&cfg, 2, 5, true);
        assert_eq!(l.ingest(&h, &data), Ok(5));
        let (h1, data1) = batch(&cfg, 1, 3, false);
        assert_eq!(l.ingest(&h1, &data1), Ok(3));
        // A header that lies about the count, the wrong version, the wrong
        // observation size.
        let lying = TransitionHeader { count: 6, ..h };
        assert!(matches!(
            l.ingest(&lying, &data),
            Err(Refused::Header { count: 6, .. })
        ));
        let old = TransitionHeader {
            version: GRAPH_VERSION - 1,
            ..h
        };
        assert!(matches!(l.ingest(&old, &data), Err(Refused::Header { .. })));
        let narrow = TransitionHeader {
            obs_dim: h.obs_dim - 1,
            count: 1,
            ..h
        };
        let short = &data[..stride(narrow.obs_dim as usize)];
        assert!(matches!(
            l.ingest(&narrow, short),
            Err(Refused::Header { .. })
        ));
        // One reward far outside what the world gives: the whole batch.
        let mut poisoned = data.clone();
        poisoned[stride(cfg.encoding.dims()) + cfg.encoding.dims() + 2] = 5.0e5;
        let refused = l.ingest(&h, &poisoned).unwrap_err();
        assert!(
            matches!(&refused, Refused::OutOfBounds(o) if o.transition == 1),
            "{refused}"
        );
        assert_eq!(
            l.counts(),
            Counts {
                transitions: 8,
                prioritized: 5,
                dropped: 4
            }
        );
        assert_eq!(l.memory().len(), 8);
        // Per actor, by slot, in the figures.
        let stats = l.report(now + PERIOD).unwrap();
        assert_eq!(
            (stats.per_actor[2], stats.per_actor[1], stats.per_actor[0]),
            (5.0, 3.0, 0.0)
        );
        assert_eq!((stats.transitions, stats.dropped, stats.replay), (8, 4, 8));
    }

    #[test]
    fn it_learns_once_the_memory_holds_enough_and_owes_weights_every_publish_every() {
        let now = Instant::now();
        let cfg = small();
        let mut l = learner(cfg.clone(), setup(3, 1000), now);
        // The first publication is owed at once, before any update.
        assert_eq!(l.publication(now), Some(1));
        l.published();
        assert_eq!(l.publication(now), None);
        let (h, data) = batch(&cfg, 0, 10, false);
        l.ingest(&h, &data).unwrap();
        assert!(!l.ready());
        assert!(!l.learn(now));
        assert_eq!(l.updates(), 0);
        l.ingest(&h, &data).unwrap();
        assert!(l.ready());
        let mut versions = Vec::new();
        for _ in 0..9 {
            l.learn(now);
            if let Some(v) = l.publication(now) {
                versions.push((l.updates(), v));
                l.published();
            }
        }
        assert_eq!(l.updates(), 9);
        assert_eq!(versions, vec![(3, 2), (6, 3), (9, 4)]);
        assert_eq!(l.weights_version(), 4);
        // Losses are the mean since the last figures, then start over.
        let stats = l.report(now + PERIOD).unwrap();
        assert!(stats.critic_loss.is_finite() && stats.actor_loss.is_finite());
        assert_eq!(
            (stats.updates, stats.updates_per_s, stats.weights_version),
            (9, 9.0, 4)
        );
        assert!(l.report(now + PERIOD + PERIOD / 2).is_none());
        let quiet = l.report(now + 2 * PERIOD).unwrap();
        assert!(quiet.critic_loss.is_nan() && quiet.updates_per_s == 0.0);
    }

    #[test]
    fn a_failing_disk_pauses_publications_to_one_try_a_second_and_loses_no_version() {
        let t0 = Instant::now();
        let mut l = learner(small(), setup(1, 1000), t0);
        assert_eq!(l.publication(t0), Some(1));
        let said = l.wrote("the weights version file", Err("No space left on device"));
        assert!(
            said.unwrap()
                .contains("cannot write the weights version file (No space left")
        );
        // Still owed, but not again within the second; a second failure
        // says nothing more.
        assert_eq!(l.publication(t0 + PERIOD / 2), None);
        assert_eq!(l.publication(t0 + PERIOD), Some(1));
        assert_eq!(l.wrote("the weights version file", Err("full")), None);
        assert_eq!(l.publication(t0 + PERIOD + PERIOD / 3), None);
        assert_eq!(l.publication(t0 + 2 * PERIOD), Some(1));
        let said = l.wrote("the weights version file", Ok::<(), String>(()));
        assert!(said.unwrap().contains("written again"));
        l.published();
        assert_eq!(l.weights_version(), 1);
        assert_eq!(l.report(t0 + 3 * PERIOD).unwrap().disk_errors, 2);
        // With the disk sound again, the next is at once.
        l.owed = true;
        assert_eq!(l.publication(t0 + 2 * PERIOD), Some(2));
    }

    #[test]
    fn checkpoints_are_due_by_count_and_by_time_and_a_failed_one_waits_for_the_next() {
        let t0 = Instant::now();
        let cfg = small();
        let s = Setup {
            checkpoint_interval: Some(Duration::from_secs(30)),
            ..setup(100, 4)
        };
        let mut l = learner(cfg.clone(), s, t0);
        let (h, data) = batch(&cfg, 0, 16, false);
        l.ingest(&h, &data).unwrap();
        let due: Vec<bool> = (0..8).map(|_| l.learn(t0)).collect();
        assert_eq!(due, [false, false, false, true, true, true, true, true]);
        assert!(l.saved("the checkpoint", Err("read-only"), t0).is_some());
        // Not at every update after a failure: at the next multiple.
        let due: Vec<bool> = (0..4).map(|_| l.learn(t0)).collect();
        assert_eq!(due, [false, false, false, true]);
        l.saved("the checkpoint", Ok::<(), String>(()), t0);
        // And by time, with progress since.
        assert!(l.learn(t0 + Duration::from_secs(31)));
    }

    #[test]
    fn a_checkpoint_resumes_its_counts_memory_and_versions_above_what_actors_may_hold() {
        let t0 = Instant::now();
        let cfg = small();
        let s = setup(10, 25);
        let mut l = learner(cfg.clone(), s, t0);
        let (h, data) = batch(&cfg, 0, 20, true);
        l.ingest(&h, &data).unwrap();
        for _ in 0..30 {
            l.learn(t0);
            if l.publication(t0).is_some() {
                l.published();
            }
        }
        assert_eq!(l.weights_version(), 4);
        for keep in [false, true] {
            let resumed = decode_checkpoint(&l.checkpoint(keep).unwrap(), [&room()]).unwrap();
            assert_eq!(
                (
                    resumed.header.updates,
                    resumed.header.weights_version,
                    resumed.header.transitions
                ),
                (30, 4, 20)
            );
            assert_eq!(resumed.memory.as_ref().map(|m| m.len()), keep.then_some(20));
            // Up to three publications (25 updates at one per 10) may have
            // followed the checkpoint: start above them, or above the
            // version file where it is further.
            let first = first_version(Some(resumed.header.weights_version), &s, 0);
            assert_eq!(first, 4 + 3 + 1);
            assert_eq!(first_version(Some(4), &s, 12), 12);
            assert_eq!(first_version(None, &s, 0), 0);
            let mut back = Learner::new(
                TrainConfig::default(),
                [&room()],
                s,
                Some(resumed),
                first,
                t0,
            );
            // The checkpoint's settings, not the ones given.
            assert_eq!(back.cfg(), &cfg);
            assert_eq!((back.updates(), back.counts().transitions), (30, 20));
            assert_eq!(back.memory().len(), if keep { 20 } else { 0 });
            assert_eq!(back.publication(t0), Some(9));
        }
        // A damaged checkpoint is an error, not a panic.
        let mut bytes = l.checkpoint(true).unwrap();
        bytes.truncate(bytes.len() - 7);
        assert!(decode_checkpoint(&bytes, [&room()]).is_err());
        assert!(decode_checkpoint(b"not a checkpoint", [&room()]).is_err());

        // A tampered memory: one stored reward, finite but beyond any the
        // run's world gives, fails the checkpoint as the live check would
        // refuse the batch; the untouched file loads.
        let bytes = l.checkpoint(true).unwrap();
        let (header, mut sections): (CheckpointHeader, _) =
            common::container::read(CHECKPOINT_KIND, &bytes).unwrap();
        let reward = crate::replay::REPLAY_SECTIONS[3];
        let (_, b) = sections.iter_mut().find(|(n, _)| n == reward).unwrap();
        b[4..8].copy_from_slice(&1.0e5f32.to_le_bytes());
        let named: Vec<(&str, &[u8])> = sections
            .iter()
            .map(|(n, b)| (n.as_str(), b.as_slice()))
            .collect();
        let tampered = common::container::write(CHECKPOINT_KIND, &header, &named).unwrap();
        let e = decode_checkpoint(&tampered, [&room()])
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("stored transition 1") && e.contains("reward = 100000"),
            "{e}"
        );
        assert!(decode_checkpoint(&bytes, [&room()]).is_ok());
    }
}
