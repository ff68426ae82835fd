//! One actor of the process graph as a handler per message, free of IPC:
//! the `planner-proc` binary receives the messages and sends what the
//! handlers return, and a test drives the same code with hand-made ones.
//!
//! - [`Actor::on_weights`]: the learner's latest policy.
//! - [`Actor::on_map`]: the static map of the slot's next episode, which
//!   the simulator sends before the episode's first observation.
//! - [`Actor::on_observation`]: the next command ([`Step::Command`]); at an
//!   episode's end its report, planning times and recording
//!   ([`Step::Ended`]); [`Step::Wait`] until the first weights or the
//!   episode's map arrive.
//! - [`Actor::take_batch`]: n-step transitions for the learner, a full
//!   batch at a time, with their priorities.
//!
//! Train and eval mode share it: in train mode the policy acts with
//! exploration and its transitions are kept; in eval mode any planner acts
//! greedily and its planning times are kept.

use common::config::ScenarioConfig;
use common::encoding::action_to_twist;
use common::graph::{Command, MapHeader, Observation, Outcome, WireObstacle};
use common::graph::{
    EpisodeReport, GRAPH_VERSION, PlanHeader, SlotMode, Transition, TransitionHeader,
};
use common::kinematics::{Twist, VelocityLimits};
use common::map::{EpisodeMap, MapError};
use common::nets::PolicyKind;
use common::planner_config::PlannerConfig;
use rand::rngs::StdRng;
use std::time::Instant;

use crate::explore::{
    Explorer, NStep, apex_epsilon, encode_observation, episode_rng, epsilon_schedule, fused_action,
};
use crate::global::Route;
use crate::learned::Policy;
use crate::record::{EpisodeInfo, Recorder};
use crate::{Deliberation, EpisodeStart, MakeError, Planner, PlannerName};

/// Training exploration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EpsilonSchedule {
    /// The paper's: a start, a decay per episode of this actor, a floor
    /// (1.0, 0.992, 0.05 in the paper; [`ActorSettings::epsilon_start`]...).
    Paper,
    /// Ape-X's constant 0.4^(1 + 7 i / (N - 1)) for actor i of N.
    Apex,
}

impl EpsilonSchedule {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Apex => "apex",
        }
    }
}

/// An actor's settings (the binary's command line).
#[derive(Debug, Clone)]
pub struct ActorSettings {
    /// This actor's index and the number of actors.
    pub actor: usize,
    pub actors: usize,
    pub slot: usize,
    pub mode: SlotMode,
    pub planner: PlannerName,
    /// The scenario the simulator serves: the robot, the control period
    /// and the episode length (the maps come from the simulator).
    pub scenario: ScenarioConfig,
    pub planner_config: PlannerConfig,
    pub epsilon: EpsilonSchedule,
    /// The paper's schedule: epsilon at this actor's first episode, its
    /// decay per episode and its floor.
    pub epsilon_start: f32,
    pub epsilon_decay: f32,
    pub epsilon_min: f32,
    /// Episodes this actor ran before it was started (again): a restarted
    /// actor goes on with its schedule where it left it.
    pub first_episode: u64,
    /// Transitions per batch to the learner.
    pub batch: usize,
    pub n_step: usize,
    pub gamma: f32,
    /// Gaussian noise on a continuous policy's action (window coordinates).
    pub action_noise: f32,
    pub seed: u64,
    /// Record every Nth episode of this actor (the first, the (N+1)-th...).
    pub record_every: Option<u64>,
    /// Train mode: the actors together take at most this many steps per
    /// learner update, beyond the learner's `warmup` (this actor its
    /// 1/`actors` share), and wait for the learner's next weights
    /// otherwise: a rate limiter, so the ratio of data to updates is the
    /// configuration's and not the machine's. `None`: as fast as they can.
    pub pace: Option<Pace>,
}

/// A training actor's rate limit (see [`ActorSettings::pace`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pace {
    pub transitions_per_update: f32,
    pub warmup: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error(
        "--mode train trains a policy: --planner td3 or dqn (the policy acts), td3-dwa or dqn-dwa (the fusion acts), td3-search (the search acts), not {0}"
    )]
    TrainsNoPolicy(PlannerName),
    #[error("{what} {value}: must lie in {range}")]
    Setting {
        what: &'static str,
        value: String,
        range: String,
    },
    #[error(transparent)]
    Make(#[from] MakeError),
}

/// What an observation asks of the actor's process.
#[derive(Debug)]
pub enum Step {
    /// Nothing yet: keep the observation and offer it again after the next
    /// weights or map arrive.
    Wait,
    /// Nothing to send: a stale, repeated or foreign observation.
    Skip,
    Command(Command),
    Ended(Box<EpisodeEnd>),
}

/// An ended episode, for the launcher and the recordings.
#[derive(Debug)]
pub struct EpisodeEnd {
    pub report: EpisodeReport,
    /// Eval mode: the planning time of each step (ms), at least one value.
    pub plans: Option<(PlanHeader, Vec<f32>)>,
    /// The recording so far, to finish with the simulator's result.
    pub recorder: Option<Recorder>,
    /// The planner found no global path: the robot stood.
    pub no_path: bool,
}

/// The current episode.
struct Episode {
    id: u64,
    route: Option<Route>,
    no_path: bool,
    return_: f32,
    nstep: NStep,
    /// The state and action of the step whose reward comes next.
    pending: Option<(Vec<f32>, [f32; 2])>,
    rng: StdRng,
    epsilon: f32,
    plan_ms: Vec<f32>,
    /// Steps on which a fused planner chose its learned candidate, and had
    /// the choice.
    choices: (u32, u32),
    recorder: Option<Recorder>,
}

pub struct Actor {
    s: ActorSettings,
    limits: VelocityLimits,
    policy: Option<Policy>,
    weights_version: u64,
    /// An eval planner takes new weights at its next episode.
    rebuild: bool,
    planner: Option<Box<dyn Planner>>,
    map: Option<(MapHeader, EpisodeMap)>,
    episode: Option<Episode>,
    /// The (episode, step) last answered.
    last: Option<(u64, u32)>,
    episodes_done: u64,
    dropped: u64,
    outgoing: Vec<Transition>,
    deliberation: Deliberation,
    /// The learner's updates behind the latest weights.
    learner_updates: u64,
    /// Training steps this actor has taken.
    steps: u64,
}

impl Actor {
    /// An actor with `settings`, acting with `policy` (a `--weights` file)
    /// until the learner publishes one.
    pub fn new(settings: ActorSettings, policy: Option<Policy>) -> Result<Self, ActorError> {
        let s = settings;
        if s.mode == SlotMode::Train && s.planner.policy_kind().is_none() {
            return Err(ActorError::TrainsNoPolicy(s.planner));
        }
        let check = |what, value: usize, max: usize| {
            if (1..=max).contains(&value) {
                Ok(())
            } else {
                Err(ActorError::Setting {
                    what,
                    value: value.to_string(),
                    range: format!("1..={max}"),
                })
            }
        };
        check("--batch", s.batch, common::graph::MAX_BATCH)?;
        check("--n-step", s.n_step, 100)?;
        if let Some(k) = s.record_every {
            check("--record-every", k as usize, usize::MAX)?;
        }
        for (what, v) in [
            ("--epsilon-start", s.epsilon_start),
            ("--epsilon-decay", s.epsilon_decay),
            ("--epsilon-min", s.epsilon_min),
            ("--gamma", s.gamma),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(ActorError::Setting {
                    what,
                    value: v.to_string(),
                    range: "[0, 1]".into(),
                });
            }
        }
        if !(s.action_noise.is_finite() && s.action_noise >= 0.0) {
            return Err(ActorError::Setting {
                what: "--action-noise",
                value: s.action_noise.to_string(),
                range: "[0, inf)".into(),
            });
        }
        Ok(Self {
            limits: s.scenario.robot.limits(),
            episodes_done: s.first_episode,
            s,
            policy,
            weights_version: 0,
            rebuild: false,
            planner: None,
            map: None,
            episode: None,
            last: None,
            dropped: 0,
            outgoing: Vec::new(),
            deliberation: Deliberation::default(),
            learner_updates: 0,
            steps: 0,
        })
    }

    fn train(&self) -> bool {
        self.s.mode == SlotMode::Train
    }

    /// Whether a planner runs the episodes: always in eval mode; in train
    /// mode when training inside the fusion (`--planner td3-dwa` or
    /// `dqn-dwa`) or the search (`td3-search`), where the planner's
    /// command is executed and stored as the action.
    fn plans(&self) -> bool {
        !self.train()
            || matches!(
                self.s.planner,
                PlannerName::Td3Dwa | PlannerName::DqnDwa | PlannerName::Td3Search
            )
    }

    pub fn weights_version(&self) -> u64 {
        self.weights_version
    }

    pub fn episodes_done(&self) -> u64 {
        self.episodes_done
    }

    /// Messages dropped: foreign versions, impossible values, weights of
    /// another kind of policy.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The learner published weights `version`; an older or equal version
    /// is ignored. Returns whether they were taken.
    pub fn on_weights(&mut self, version: u64, bytes: &[u8]) -> bool {
        if version <= self.weights_version {
            return false;
        }
        let want = self.s.planner.policy_kind().unwrap_or(PolicyKind::Td3);
        match Policy::from_bytes(bytes) {
            Ok(p) if p.kind() == want => {
                self.weights_version = version;
                self.policy = Some(p);
                self.rebuild = self.plans() && self.s.planner.policy_kind().is_some();
                true
            }
            _ => {
                self.dropped += 1;
                false
            }
        }
    }

    /// The learner's update count behind the weights it published last
    /// (their header's): what the rate limit allows.
    pub fn on_learner_updates(&mut self, updates: u64) {
        self.learner_updates = self.learner_updates.max(updates);
    }

    /// Whether the rate limit holds this actor back until the learner
    /// has done more updates.
    fn held_back(&self) -> bool {
        match self.s.pace {
            Some(p) if self.train() => {
                let all =
                    p.warmup as f64 + p.transitions_per_update as f64 * self.learner_updates as f64;
                // Beyond its share, a batch and an n-step return: what it
                // holds back unsent, so the learner always gets its
                // warmup.
                let slack = (self.s.batch + self.s.n_step) as f64;
                self.steps as f64 >= all / self.s.actors.max(1) as f64 + slack
            }
            _ => false,
        }
    }

    /// The simulator's map of the slot's next (or current) episode.
    pub fn on_map(
        &mut self,
        header: &MapHeader,
        obstacles: &[WireObstacle],
    ) -> Result<(), MapError> {
        match EpisodeMap::from_wire(header, obstacles) {
            Ok(map) => {
                self.map = Some((*header, map));
                Ok(())
            }
            Err(e) => {
                self.dropped += 1;
                Err(e)
            }
        }
    }

    pub fn on_observation(&mut self, obs: &Observation) -> Result<Step, ActorError> {
        let Some(outcome) = obs.outcome().filter(|_| obs.version == GRAPH_VERSION) else {
            self.dropped += 1;
            return Ok(Step::Skip);
        };
        let answered = self
            .last
            .is_some_and(|last| (obs.episode, obs.step) <= last);
        if answered && outcome == Outcome::Running {
            return Ok(Step::Skip);
        }
        let needs_policy = self.train() || self.s.planner.policy_kind().is_some();
        if needs_policy && self.policy.is_none() {
            return Ok(Step::Wait); // until the learner's first weights
        }
        let current = self.episode.as_ref().is_some_and(|e| e.id == obs.episode);
        if outcome.is_terminal() {
            return Ok(match self.episode.take() {
                Some(ep) if current => Step::Ended(Box::new(self.end(ep, obs, outcome))),
                other => {
                    self.episode = other;
                    Step::Skip
                }
            });
        }
        if self.held_back() {
            return Ok(Step::Wait); // until the learner's next weights
        }
        if current {
            if let Some(mut ep) = self.episode.take() {
                self.close_transition(&mut ep, obs, None);
                self.episode = Some(ep);
            }
        } else {
            let map = match &self.map {
                Some((h, m)) if h.is_for(obs) => m.clone(),
                _ => return Ok(Step::Wait), // its map is on the way
            };
            self.begin(obs, &map)?;
        }
        self.last = Some((obs.episode, obs.step));
        Ok(match self.act(obs) {
            Some(twist) => {
                self.steps += self.train() as u64;
                Step::Command(Command::reply(obs, twist))
            }
            None => Step::Skip,
        })
    }

    /// The floats of the next full batch of transitions for the learner,
    /// when one is ready ([`Actor::write_batch`] writes it).
    pub fn batch_len(&self) -> Option<usize> {
        let first = self.outgoing.first()?;
        (self.outgoing.len() >= self.s.batch)
            .then(|| self.s.batch * common::graph::stride(first.state.len()))
    }

    /// Writes the next full batch into `out` (of [`Actor::batch_len`]
    /// floats: a loaned shared-memory slice), each transition with its
    /// |TD error| under the current weights as its priority, and returns
    /// its header. Panics without a full batch.
    pub fn write_batch(&mut self, out: &mut [std::mem::MaybeUninit<f32>]) -> TransitionHeader {
        let len = self.batch_len().expect("a full batch");
        assert_eq!(out.len(), len, "the batch's floats");
        let batch: Vec<Transition> = self.outgoing.drain(..self.s.batch).collect();
        let obs_dim = batch[0].state.len();
        let td = self.policy.as_ref().and_then(|p| p.td_errors(&batch));
        for (i, (t, place)) in batch
            .iter()
            .zip(out.chunks_exact_mut(common::graph::stride(obs_dim)))
            .enumerate()
        {
            let priority = td.as_ref().map(|e| e[i].abs()).filter(|p| p.is_finite());
            t.wire(priority).write_into(place);
        }
        TransitionHeader {
            version: GRAPH_VERSION,
            actor: self.s.actor as u32,
            count: batch.len() as u32,
            obs_dim: obs_dim as u32,
        }
    }

    /// [`Actor::write_batch`] into a vector of its own.
    pub fn take_batch(&mut self) -> Option<(TransitionHeader, Vec<f32>)> {
        let n = self.batch_len()?;
        let mut flat = vec![std::mem::MaybeUninit::uninit(); n];
        let header = self.write_batch(&mut flat);
        // SAFETY: `write_batch` initialised every element.
        let flat = flat
            .into_iter()
            .map(|x| unsafe { x.assume_init() })
            .collect();
        Some((header, flat))
    }

    /// The encoded state of `obs` with the policy's encoding.
    fn state(&self, obs: &Observation, route: &Route) -> Vec<f32> {
        let enc = self
            .policy
            .as_ref()
            .map(|p| p.header.encoding.clone())
            .unwrap_or_default();
        encode_observation(&enc, &self.limits, obs, route)
    }

    /// Adds the reward `obs` brings and, in train mode, turns the pending
    /// step into a transition that ends at `obs` (`end`: terminal or not).
    fn close_transition(&mut self, ep: &mut Episode, obs: &Observation, end: Option<bool>) {
        ep.return_ += obs.reward;
        if let (true, Some((s, a)), Some(route)) = (self.train(), ep.pending.take(), &ep.route) {
            let next = self.state(obs, route);
            let out = &mut self.outgoing;
            ep.nstep.push(
                (s, a, obs.reward),
                &next,
                self.s.n_step,
                self.s.gamma,
                end,
                |t| out.push(t),
            );
        }
    }

    /// A new episode: its route, the planner's reset, its recording.
    fn begin(&mut self, obs: &Observation, map: &EpisodeMap) -> Result<(), ActorError> {
        let pcfg = &self.s.planner_config;
        let start = EpisodeStart::new(map, pcfg.path.resolution);
        let route = Route::for_episode(&start, self.s.scenario.robot.radius, &pcfg.path).ok();
        if self.plans() && (self.planner.is_none() || self.rebuild) {
            self.rebuild = false;
            self.planner = Some(crate::by_name(
                self.s.planner,
                &self.s.scenario.robot,
                self.s.scenario.episode.dt,
                pcfg,
                self.policy.clone(),
            )?);
        }
        // Without a path the robot stands until the episode ends; the
        // episode counts as one without a path.
        let no_path = match self.planner.as_mut() {
            Some(p) => p.reset(&start).is_err(),
            None => false,
        };
        let recorder = match self.s.record_every {
            Some(k) if self.episodes_done.is_multiple_of(k) => {
                let (name, route) = match self.planner.as_ref() {
                    Some(p) => (p.name().to_string(), p.route()),
                    None => (self.s.planner.to_string(), route.as_ref()),
                };
                let (seed, mode) = match obs.eval {
                    1 => (obs.eval_seed, SlotMode::Eval),
                    _ => (obs.episode, SlotMode::Train),
                };
                Some(Recorder::new(EpisodeInfo {
                    source: format!("actor {}", self.s.actor),
                    ..EpisodeInfo::new(&self.s.scenario, map, &name, route, &obs.scan, seed, mode)
                }))
            }
            _ => None,
        };
        let n = self.episodes_done;
        self.episode = Some(Episode {
            id: obs.episode,
            route,
            no_path,
            return_: 0.0,
            nstep: NStep::default(),
            pending: None,
            rng: episode_rng(self.s.seed ^ ((self.s.actor as u64) << 32), n),
            epsilon: match self.s.epsilon {
                EpsilonSchedule::Apex => apex_epsilon(self.s.actor, self.s.actors, 0.4, 7.0),
                EpsilonSchedule::Paper => epsilon_schedule(
                    self.s.epsilon_start,
                    self.s.epsilon_decay,
                    self.s.epsilon_min,
                    n,
                ),
            },
            plan_ms: Vec::new(),
            choices: (0, 0),
            recorder,
        });
        Ok(())
    }

    /// The command for `obs`; `None` when there is none to give (training
    /// without a path).
    fn act(&mut self, obs: &Observation) -> Option<Twist> {
        let dt = self.s.scenario.episode.dt;
        let mut ep = self.episode.take()?;
        let twist = if self.train() {
            let policy = self.policy.as_ref()?;
            match &ep.route {
                None => None,
                Some(route) => {
                    let s = self.state(obs, route);
                    let explorer = Explorer {
                        epsilon: ep.epsilon,
                        action_noise: self.s.action_noise,
                        discrete: match policy.kind() {
                            PolicyKind::Td3 => None,
                            PolicyKind::Dqn => policy.header.actions,
                        },
                    };
                    let t0 = Instant::now();
                    let window = self.limits.window(obs.velocity, dt);
                    let grid = explorer.discrete;
                    let fused = self.planner.as_mut();
                    let a = explorer.act(&mut ep.rng, || match fused {
                        Some(p) => fused_action(p.plan(obs), &window, grid),
                        None => policy.act(&s),
                    });
                    ep.pending = Some((s, a));
                    let twist = action_to_twist(a, &self.limits.window(obs.velocity, dt));
                    if let Some(r) = ep.recorder.as_mut() {
                        let ms = t0.elapsed().as_secs_f32() * 1e3;
                        r.step(obs, &Deliberation::default(), twist, ms);
                    }
                    Some(twist)
                }
            }
        } else {
            self.planner.as_mut().map(|p| {
                if ep.no_path {
                    let stand = Twist::new(0.0, 0.0);
                    if let Some(r) = ep.recorder.as_mut() {
                        r.step(obs, &Deliberation::default(), stand, 0.0);
                    }
                    return stand;
                }
                let t0 = Instant::now();
                let twist = match ep.recorder {
                    Some(_) => p.plan_explained(obs, &mut self.deliberation),
                    None => p.plan(obs),
                };
                let ms = t0.elapsed().as_secs_f32() * 1e3;
                ep.plan_ms.push(ms);
                if let Some(learned) = p.learned_chosen() {
                    ep.choices.0 += learned as u32;
                    ep.choices.1 += 1;
                }
                if let Some(r) = ep.recorder.as_mut() {
                    r.step(obs, &self.deliberation, twist, ms);
                }
                twist
            })
        };
        self.episode = Some(ep);
        twist
    }

    /// The episode `ep` ended at `obs`.
    fn end(&mut self, mut ep: Episode, obs: &Observation, outcome: Outcome) -> EpisodeEnd {
        let terminal = matches!(outcome, Outcome::Goal | Outcome::Collision);
        self.close_transition(&mut ep, obs, Some(terminal));
        let train = self.train();
        let report = EpisodeReport {
            version: GRAPH_VERSION,
            actor: self.s.actor as u32,
            episode: obs.episode,
            outcome: outcome.code(),
            steps: obs.step,
            return_: ep.return_,
            epsilon: if train { ep.epsilon } else { 0.0 },
            weights_version: self.weights_version,
        };
        let plans = (!train).then(|| {
            // At least one value (nothing was planned without a path; the
            // launcher ignores the times then).
            if ep.plan_ms.is_empty() {
                ep.plan_ms.push(0.0);
            }
            ep.plan_ms
                .truncate(self.s.scenario.episode.max_steps as usize + 1);
            let header = PlanHeader {
                version: GRAPH_VERSION,
                slot: self.s.slot as u32,
                episode: obs.episode,
                no_path: ep.no_path as u32,
                learned_steps: ep.choices.0,
                fused_steps: ep.choices.1,
            };
            (header, std::mem::take(&mut ep.plan_ms))
        });
        self.episodes_done += 1;
        self.last = Some((obs.episode, obs.step));
        EpisodeEnd {
            report,
            plans,
            recorder: ep.recorder.take(),
            no_path: ep.no_path,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::kinematics::{Point2, Pose2};
    use common::map::{MapObstacle, ObstacleShape};

    fn settings(mode: SlotMode, planner: PlannerName) -> ActorSettings {
        let mut scenario = ScenarioConfig::room_10x15();
        scenario.episode.max_steps = 50;
        ActorSettings {
            actor: 0,
            actors: 1,
            slot: 0,
            mode,
            planner,
            scenario,
            planner_config: PlannerConfig::default(),
            epsilon: EpsilonSchedule::Paper,
            epsilon_start: 1.0,
            epsilon_decay: 0.992,
            epsilon_min: 0.05,
            first_episode: 0,
            batch: 4,
            n_step: 3,
            gamma: 0.99,
            action_noise: 0.1,
            seed: 0,
            record_every: Some(1),
            pace: None,
        }
    }

    fn map(episode: u64) -> (MapHeader, Vec<WireObstacle>) {
        let m = EpisodeMap {
            width: 10.0,
            height: 15.0,
            obstacles: vec![MapObstacle {
                shape: ObstacleShape::Circle { radius: 0.5 },
                pose: Pose2::new(5.0, 7.0, 0.0),
            }],
            start: Pose2::new(2.0, 2.0, 0.0),
            goal: Point2::new(8.0, 13.0),
        };
        let (mut h, o) = m.to_wire().unwrap();
        h.episode = episode;
        (h, o)
    }

    fn obs(episode: u64, step: u32, outcome: Outcome) -> Observation {
        let mut o = Observation::empty();
        o.episode = episode;
        o.step = step;
        o.outcome = outcome.code();
        o.reward = 0.5;
        o.pose = Pose2::new(2.0, 2.0, 0.0);
        o.goal = Point2::new(8.0, 13.0);
        o
    }

    #[test]
    fn an_eval_actor_waits_for_the_map_answers_each_step_once_and_reports_the_end() {
        let mut a = Actor::new(settings(SlotMode::Eval, PlannerName::Dwa), None).unwrap();
        assert!(matches!(
            a.on_observation(&obs(0, 0, Outcome::Running)).unwrap(),
            Step::Wait
        ));
        let (h, o) = map(0);
        a.on_map(&h, &o).unwrap();
        for step in 0..3 {
            let s = a.on_observation(&obs(0, step, Outcome::Running)).unwrap();
            let Step::Command(c) = s else { panic!("{s:?}") };
            assert_eq!((c.episode, c.step), (0, step));
        }
        // The same step again, and an older one: nothing to send.
        assert!(matches!(
            a.on_observation(&obs(0, 2, Outcome::Running)).unwrap(),
            Step::Skip
        ));
        assert!(matches!(
            a.on_observation(&obs(0, 1, Outcome::Running)).unwrap(),
            Step::Skip
        ));
        let Step::Ended(end) = a.on_observation(&obs(0, 3, Outcome::Goal)).unwrap() else {
            panic!("no end");
        };
        assert_eq!(
            (end.report.steps, end.report.outcome),
            (3, Outcome::Goal.code())
        );
        // Rewards of steps 1, 2 and the last.
        assert!((end.report.return_ - 1.5).abs() < 1e-6);
        let (ph, ms) = end.plans.unwrap();
        assert_eq!((ph.episode, ms.len()), (0, 3));
        assert!(end.recorder.is_some() && !end.no_path);
        // The end again (a late copy): reported once.
        assert!(matches!(
            a.on_observation(&obs(0, 3, Outcome::Goal)).unwrap(),
            Step::Skip
        ));
        assert_eq!(a.episodes_done(), 1);
        // The next episode waits for its own map.
        assert!(matches!(
            a.on_observation(&obs(1, 0, Outcome::Running)).unwrap(),
            Step::Wait
        ));
    }

    #[test]
    fn a_training_actor_waits_for_weights_and_sends_full_batches() {
        let mut a = Actor::new(settings(SlotMode::Train, PlannerName::Td3), None).unwrap();
        let (h, o) = map(0);
        a.on_map(&h, &o).unwrap();
        assert!(matches!(
            a.on_observation(&obs(0, 0, Outcome::Running)).unwrap(),
            Step::Wait
        ));
        let bytes = Policy::constant_bytes([0.5, 0.0]);
        assert!(a.on_weights(1, &bytes));
        assert!(!a.on_weights(1, &bytes), "the same version twice");
        for step in 0..6 {
            assert!(matches!(
                a.on_observation(&obs(0, step, Outcome::Running)).unwrap(),
                Step::Command(_)
            ));
        }
        // Six steps: three 3-step transitions complete, not yet a batch of 4.
        assert!(a.take_batch().is_none());
        let Step::Ended(end) = a.on_observation(&obs(0, 6, Outcome::Collision)).unwrap() else {
            panic!("no end");
        };
        assert_eq!(end.report.weights_version, 1);
        assert!(end.plans.is_none());
        // The terminal step flushes the rest: 6 transitions, one batch of 4.
        let (th, flat) = a.take_batch().unwrap();
        assert_eq!(th.count, 4);
        assert_eq!(flat.len(), 4 * common::graph::stride(th.obs_dim as usize));
        assert!(a.take_batch().is_none());
    }

    /// A simulator started again mid-episode (`sim-proc --state`) goes on
    /// at a later episode without ending the one in flight: the actor
    /// starts the new one, keeps the abandoned episode's complete n-step
    /// transitions, and drops its open windows, so that no transition
    /// spans the two episodes. The abandoned episode is not reported.
    #[test]
    fn an_episode_abandoned_by_a_restarted_simulator_spans_no_transition() {
        let mut s = settings(SlotMode::Train, PlannerName::Td3);
        s.batch = 1;
        let mut a = Actor::new(s, None).unwrap();
        let bytes = Policy::constant_bytes([0.5, 0.0]);
        assert!(a.on_weights(1, &bytes));
        let (h, o) = map(0);
        a.on_map(&h, &o).unwrap();
        // Steps 0..=3 answered: one 3-step transition (0 -> 3) complete,
        // three windows open.
        for step in 0..4 {
            let s = a.on_observation(&obs(0, step, Outcome::Running)).unwrap();
            assert!(matches!(s, Step::Command(_)), "{s:?}");
        }
        let mut sent = 0;
        while a.take_batch().is_some() {
            sent += 1;
        }
        assert_eq!(sent, 1);
        // The new simulator's episode 5 (its map first).
        assert!(matches!(
            a.on_observation(&obs(5, 0, Outcome::Running)).unwrap(),
            Step::Wait
        ));
        let (h, o) = map(5);
        a.on_map(&h, &o).unwrap();
        for step in 0..4 {
            let s = a.on_observation(&obs(5, step, Outcome::Running)).unwrap();
            let Step::Command(c) = s else { panic!("{s:?}") };
            assert_eq!((c.episode, c.step), (5, step));
        }
        // Episode 5's first window closes at its own step 3, not earlier.
        while a.take_batch().is_some() {
            sent += 1;
        }
        assert_eq!(sent, 2, "the abandoned windows were dropped");
        let Step::Ended(end) = a.on_observation(&obs(5, 4, Outcome::Collision)).unwrap() else {
            panic!("no end");
        };
        assert_eq!((end.report.episode, end.report.steps), (5, 4));
        // The end flushes episode 5's remaining three windows.
        while a.take_batch().is_some() {
            sent += 1;
        }
        assert_eq!(sent, 2 + 4 - 1);
        assert_eq!(a.episodes_done(), 1, "only episode 5 was reported");
        // A late observation of the abandoned episode is not taken.
        assert!(matches!(
            a.on_observation(&obs(0, 4, Outcome::Running)).unwrap(),
            Step::Skip
        ));
    }

    /// `--mode train --planner td3-dwa` (or `td3-search`): the planner
    /// acts, and its commands, in window coordinates, are the stored
    /// actions.
    #[test]
    fn a_training_actor_inside_the_fusion_stores_the_fused_commands() {
        for name in [PlannerName::Td3Dwa, PlannerName::Td3Search] {
            stores_the_planners_commands(name);
        }
        // An eval-only planner still cannot train.
        let e = Actor::new(settings(SlotMode::Train, PlannerName::Teb), None)
            .err()
            .unwrap();
        assert!(e.to_string().contains("td3-dwa or dqn-dwa"), "{e}");
    }

    fn stores_the_planners_commands(name: PlannerName) {
        let mut s = settings(SlotMode::Train, name);
        (s.epsilon_start, s.epsilon_min, s.action_noise) = (0.0, 0.0, 0.0);
        let mut a = Actor::new(s.clone(), None).unwrap();
        let (h, o) = map(0);
        a.on_map(&h, &o).unwrap();
        let bytes = Policy::constant_bytes([0.5, 0.0]);
        a.on_weights(1, &bytes);
        let mut fused = crate::by_name(
            name,
            &s.scenario.robot,
            s.scenario.episode.dt,
            &s.planner_config,
            Some(Policy::from_bytes(&bytes).unwrap()),
        )
        .unwrap();
        let m = EpisodeMap::from_wire(&h, &o).unwrap();
        fused
            .reset(&EpisodeStart::new(&m, s.planner_config.path.resolution))
            .unwrap();
        let mut want = Vec::new();
        for step in 0..6 {
            let mut ob = obs(0, step, Outcome::Running);
            ob.velocity = Twist::new(0.1 * step as f32, 0.0);
            let window = a.limits.window(ob.velocity, s.scenario.episode.dt);
            want.push(fused_action(fused.plan(&ob), &window, None));
            let Step::Command(c) = a.on_observation(&ob).unwrap() else {
                panic!("no command");
            };
            let executed = common::encoding::twist_to_action(c.twist, &window);
            assert!(
                (executed[0] - want[step as usize][0]).abs() < 1e-4,
                "{name}: {executed:?}"
            );
        }
        a.on_observation(&obs(0, 6, Outcome::Goal)).unwrap();
        let stored: Vec<[f32; 2]> = a.outgoing.iter().map(|t| t.action).collect();
        assert_eq!(stored.len(), 6);
        for (s, w) in stored.iter().zip(&want) {
            assert!(
                (s[0] - w[0]).abs() < 1e-4 && (s[1] - w[1]).abs() < 1e-4,
                "{name}: {stored:?} {want:?}"
            );
        }
    }

    #[test]
    fn a_restarted_actor_goes_on_with_its_schedule() {
        // Once an actor started again began at epsilon 1.0.
        let mut s = settings(SlotMode::Train, PlannerName::Td3);
        (s.first_episode, s.epsilon_decay) = (100, 0.99);
        let mut a = Actor::new(s, None).unwrap();
        a.on_weights(1, &Policy::constant_bytes([0.5, 0.0]));
        let (h, o) = map(0);
        a.on_map(&h, &o).unwrap();
        a.on_observation(&obs(0, 0, Outcome::Running)).unwrap();
        let Step::Ended(end) = a.on_observation(&obs(0, 1, Outcome::Goal)).unwrap() else {
            panic!("no end");
        };
        assert!((end.report.epsilon - 0.99f32.powi(100)).abs() < 1e-4);
        assert_eq!(a.episodes_done(), 101);
    }

    #[test]
    fn bad_settings_are_errors() {
        let e = Actor::new(settings(SlotMode::Train, PlannerName::Dwa), None)
            .err()
            .unwrap();
        assert!(e.to_string().contains("td3 or dqn"), "{e}");
        let mut s = settings(SlotMode::Eval, PlannerName::Dwa);
        s.batch = 0;
        let e = Actor::new(s, None).err().unwrap();
        assert!(e.to_string().contains("--batch 0"), "{e}");
        let mut s = settings(SlotMode::Train, PlannerName::Td3);
        s.epsilon_decay = 1.5;
        let e = Actor::new(s, None).err().unwrap();
        assert!(e.to_string().contains("--epsilon-decay 1.5"), "{e}");
    }

    /// A paced actor takes its share of `warmup + ratio x updates` steps
    /// and then waits for the learner, going on as its updates come.
    #[test]
    fn a_paced_actor_waits_for_the_learner() {
        let mut s = settings(SlotMode::Train, PlannerName::Td3);
        (s.actors, s.actor) = (2, 1);
        s.pace = Some(Pace {
            transitions_per_update: 2.0,
            warmup: 6,
        });
        let mut a = Actor::new(s, None).unwrap();
        a.on_weights(1, &Policy::constant_bytes([0.5, 0.0]));
        let (h, o) = map(0);
        a.on_map(&h, &o).unwrap();
        // Its share of the warmup, 3 steps, and a batch (4) and an n-step
        // return (3) more: 10 (without that slack the learner never got its
        // warmup: what a batch and the n-step window hold back was never
        // sent).
        for step in 0..10 {
            let got = a.on_observation(&obs(0, step, Outcome::Running)).unwrap();
            assert!(matches!(got, Step::Command(_)), "{got:?}");
        }
        assert!(matches!(
            a.on_observation(&obs(0, 10, Outcome::Running)).unwrap(),
            Step::Wait
        ));
        // 4 updates allow 8 more between both actors: 4 for this one.
        a.on_learner_updates(4);
        for step in 10..14 {
            let got = a.on_observation(&obs(0, step, Outcome::Running)).unwrap();
            assert!(matches!(got, Step::Command(_)), "{got:?}");
        }
        assert!(matches!(
            a.on_observation(&obs(0, 14, Outcome::Running)).unwrap(),
            Step::Wait
        ));
        // An episode's end is never held back, and what it flushes (the
        // 14 transitions) fills 3 batches of 4: at least the actor's share
        // of the warmup went out.
        assert!(matches!(
            a.on_observation(&obs(0, 14, Outcome::Goal)).unwrap(),
            Step::Ended(_)
        ));
        let mut sent = 0;
        while let Some((h, _)) = a.take_batch() {
            sent += h.count;
        }
        assert!(sent >= 3, "{sent}");
    }
}
