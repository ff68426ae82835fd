//! One environment slot of the simulator process, without the IPC: the
//! observation it stands at, and a command checked before it is applied.
//! `sim-proc`'s binary moves these over iceoryx2, writing each observation
//! straight into shared memory ([`Slot::observe`]).

use common::config::ScenarioConfig;
use common::graph::{Command, GRAPH_VERSION, MapHeader, Observation, WireObstacle};
use common::map::MapError;
use common::mixture::Mixture;

use crate::env::{Env, EpisodeMetrics, Mode};
use crate::scenario::ScenarioError;

/// Why a command was not applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejected {
    /// Another protocol version.
    Version,
    /// An answer to an earlier observation.
    Stale,
    /// NaN or infinite.
    NotFinite,
}

/// What applying a command did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    /// The episode ended with this step; the slot has started the next one.
    pub ended: bool,
}

pub struct Slot {
    pub env: Env,
    /// The observation at the end of the last finished episode.
    last_terminal: Option<Observation>,
    /// The metrics of the last finished episode.
    last_metrics: Option<EpisodeMetrics>,
    /// Evaluation episodes still to run; training slots never finish.
    left: Option<usize>,
}

/// The configuration slot `slot` runs: its own training seeds, so slots
/// do not repeat each other's episodes.
pub fn slot_config(cfg: &ScenarioConfig, slot: usize) -> ScenarioConfig {
    let mut c = cfg.clone();
    c.seeds.train = c.seeds.train.wrapping_add(slot as u64);
    c
}

impl Slot {
    /// A slot of `mode`'s episodes. An evaluation slot runs each of its
    /// seeds once and then is [`finished`](Self::finished).
    pub fn new(cfg: ScenarioConfig, mode: Mode) -> Result<Self, ScenarioError> {
        let left = match &mode {
            Mode::Train => None,
            Mode::Eval(seeds) => Some(seeds.len().max(1)),
        };
        Ok(Self::of(Env::new(cfg, mode)?, left))
    }

    /// A training slot on a mixture of scenarios (see [`Env::mixed`]),
    /// each entry with the slot's own training seeds (those of `slot`),
    /// at episode `episode` of its sequence.
    pub fn mixed(mixture: &Mixture, slot: usize, episode: u64) -> Result<Self, ScenarioError> {
        let env = Env::mixed(mixture.map(|c| slot_config(c, slot)), episode)?;
        Ok(Self::of(env, None))
    }

    fn of(env: Env, left: Option<usize>) -> Self {
        Self {
            env,
            last_terminal: None,
            last_metrics: None,
            left,
        }
    }

    /// Whether an evaluation slot has run all its seeds.
    pub fn finished(&self) -> bool {
        self.left == Some(0)
    }

    /// The metrics of the episode that just ended, once.
    pub fn take_metrics(&mut self) -> Option<EpisodeMetrics> {
        self.last_metrics.take()
    }

    /// Writes the observation waiting for a command into `out` (every
    /// field but the unused tails of the scan and the pedestrian list).
    pub fn observe(&self, out: &mut Observation) {
        self.env.observe(out);
    }

    /// The observation waiting for a command.
    pub fn observation(&self) -> Observation {
        self.env.observation()
    }

    /// The current episode's static map as the slot sends it, before the
    /// episode's first observation.
    pub fn map_message(&self) -> Result<(MapHeader, Vec<WireObstacle>), MapError> {
        let (mut header, obstacles) = self.env.scenario().episode_map().to_wire()?;
        let obs = self.env.observation();
        header.episode = obs.episode;
        header.eval = obs.eval;
        header.eval_seed = obs.eval_seed;
        Ok((header, obstacles))
    }

    /// The final observation of the episode that just ended (its outcome
    /// and last reward), once, after [`Applied::ended`].
    pub fn take_terminal(&mut self) -> Option<Observation> {
        self.last_terminal.take()
    }

    /// Abandons the current episode (its actor went away) and starts the
    /// next.
    pub fn restart(&mut self) -> Result<(), ScenarioError> {
        if self.finished() {
            return Ok(());
        }
        self.env.reset()?;
        self.last_terminal = None;
        Ok(())
    }

    /// Applies `cmd` if it answers the current observation; on the end of
    /// an episode starts the next.
    pub fn apply(&mut self, cmd: &Command) -> Result<Result<Applied, Rejected>, ScenarioError> {
        if self.finished() {
            return Ok(Err(Rejected::Stale));
        }
        if cmd.version != GRAPH_VERSION {
            return Ok(Err(Rejected::Version));
        }
        if cmd.episode != self.env.episode() || cmd.step != self.env.step_count() {
            return Ok(Err(Rejected::Stale));
        }
        if !cmd.twist.is_finite() {
            return Ok(Err(Rejected::NotFinite));
        }
        let out = match self.env.step(cmd.twist) {
            Ok(out) => out,
            // Finite commands on a running episode step; anything else is a
            // command the slot does not take.
            Err(_) => return Ok(Err(Rejected::NotFinite)),
        };
        let ended = out.outcome.is_terminal();
        if ended {
            self.last_terminal = Some(self.env.observation());
            self.last_metrics = Some(*self.env.metrics());
            if let Some(left) = &mut self.left {
                *left -= 1;
            }
            if !self.finished() {
                self.env.reset()?;
            }
        }
        Ok(Ok(Applied { ended }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::kinematics::Twist;

    #[test]
    fn takes_only_fresh_finite_commands_and_rolls_episodes_over() {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.episode.max_steps = 3;
        let mut s = Slot::new(cfg, Mode::Train).unwrap();
        let o = s.observation();
        assert_eq!((o.episode, o.step), (0, 0));
        let mut stale = Command::reply(&o, Twist::new(0.1, 0.0));
        stale.step = 7;
        assert_eq!(s.apply(&stale).unwrap(), Err(Rejected::Stale));
        let mut old = Command::reply(&o, Twist::new(0.1, 0.0));
        old.version = 99;
        assert_eq!(s.apply(&old).unwrap(), Err(Rejected::Version));
        let nan = Command::reply(&o, Twist::new(f32::NAN, 0.0));
        assert_eq!(s.apply(&nan).unwrap(), Err(Rejected::NotFinite));
        assert_eq!(s.observation().step, 0);
        for k in 1..=3 {
            let c = Command::reply(&s.observation(), Twist::new(0.0, 0.0));
            let a = s.apply(&c).unwrap().unwrap();
            assert_eq!(a.ended, k == 3);
        }
        let end = s.take_terminal().unwrap();
        assert_eq!((end.episode, end.step), (0, 3));
        assert_eq!(end.outcome(), Some(common::graph::Outcome::Timeout));
        assert_eq!((s.observation().episode, s.observation().step), (1, 0));
        assert!(s.take_terminal().is_none());
    }

    #[test]
    fn the_map_message_is_the_current_episodes_map() {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.episode.max_steps = 2;
        let mut s = Slot::new(cfg, Mode::Eval(vec![4, 9])).unwrap();
        for seed in [4, 9] {
            let (h, o) = s.map_message().unwrap();
            assert!(h.is_for(&s.observation()));
            assert_eq!((h.eval, h.eval_seed), (1, seed));
            let map = common::map::EpisodeMap::from_wire(&h, &o).unwrap();
            assert_eq!(map, s.env.scenario().episode_map());
            assert_eq!(map.obstacles.len(), 20);
            // Two steps end the episode; the next one has its own map.
            for _ in 0..2 {
                let cmd = Command::reply(&s.observation(), Twist::new(0.0, 0.0));
                s.apply(&cmd).unwrap().unwrap();
            }
        }
    }

    #[test]
    fn an_eval_slot_runs_its_seeds_once_and_reports_them() {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.episode.max_steps = 2;
        let mut s = Slot::new(cfg, Mode::Eval(vec![4, 9])).unwrap();
        let mut seeds = Vec::new();
        while !s.finished() {
            let o = s.observation();
            assert_eq!(o.eval, 1);
            let c = Command::reply(&o, Twist::new(0.0, 0.0));
            if s.apply(&c).unwrap().unwrap().ended {
                let m = s.take_metrics().unwrap();
                assert_eq!(m.steps, 2);
                assert_eq!(Some(o.eval_seed), m.eval_seed);
                seeds.push(o.eval_seed);
            }
        }
        assert_eq!(seeds, vec![4, 9]);
        // Nothing more is taken.
        let c = Command::reply(&s.observation(), Twist::new(0.0, 0.0));
        assert_eq!(s.apply(&c).unwrap(), Err(Rejected::Stale));
    }

    #[test]
    fn slots_draw_different_training_episodes() {
        let cfg = ScenarioConfig::room_10x15();
        let a = Slot::new(slot_config(&cfg, 0), Mode::Train).unwrap();
        let b = Slot::new(slot_config(&cfg, 1), Mode::Train).unwrap();
        assert_ne!(a.env.scenario().start, b.env.scenario().start);
        let again = Env::scenario_of(&slot_config(&cfg, 1), &Mode::Train, 0).unwrap();
        assert_eq!(again.start, b.env.scenario().start);
        assert_eq!(again.goal, b.env.scenario().goal);
    }
}
