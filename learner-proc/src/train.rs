//! Training in one process, TD3 or DQN: the simulator, the global path,
//! the encoding, exploration, the replay memory and the updates, episode
//! after episode. The process graph runs the same pieces split across
//! processes.
//!
//! Per step: encode the observation (the scan's points, the carrot on the
//! global path, the velocity); act (with probability epsilon a uniform
//! random action, else the policy's: TD3's actor plus Gaussian noise, the
//! DQN's greedy grid point), map the action onto the dynamic window, step;
//! store the transition (a timeout is not a terminal state for the
//! bootstrap); once the memory holds `warmup` transitions, one update every
//! `update_every` steps on a prioritized batch. Per episode epsilon decays
//! by `epsilon_decay` down to `epsilon_min` (the paper's schedule: 1.0,
//! 0.992, 0.05).
//!
//! Exploration draws from a generator seeded by (seed, episode), so a run
//! resumed from a [`Trainer::checkpoint`] explores as the uninterrupted run
//! would have. The checkpoint holds the networks, the optimiser state, the
//! counters and the resolved configuration, not the replay memory (up to
//! hundreds of MB): a resumed run refills it through `warmup` first.

use common::config::ScenarioConfig;
use common::encoding::{EncodingConfig, action_to_twist};
use common::kinematics::Twist;
use common::msg::{Observation, Outcome};
use common::planner_config::PathConfig;
use planner_proc::EpisodeStart;
use planner_proc::global::Route;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};
use sim_proc::env::{Env, Mode};
use sim_proc::scenario::ScenarioError;

use common::encoding::ActionGrid;
use common::nets::{
    PolicyHeader, PolicyKind, WeightsError, module_to_bytes, policy_with_critic_to_bytes,
};

use planner_proc::Deliberation;
pub use planner_proc::actor::Transition;
use planner_proc::actor::{Explorer, NStep, encode_observation, episode_rng, epsilon_schedule};
use planner_proc::eval::{EpisodeResult, step_record};
use planner_proc::record::{EpisodeInfo, Recording, ResultRecord, q};

use crate::dqn::{Dqn, DqnConfig};
use crate::replay::{PrioritizedReplay, beta_at};
use crate::td3::{Td3, Td3Checkpoint, Td3Config};

/// Which learner trains the policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// TD3: continuous actions in the window (for TD3-DWA and pure TD3).
    #[default]
    Td3,
    /// Double DQN over the window's sample grid (for DQN-DWA).
    Dqn,
}

impl Algorithm {
    pub fn as_str(self) -> &'static str {
        match self {
            Algorithm::Td3 => "td3",
            Algorithm::Dqn => "dqn",
        }
    }
}

/// Training settings; defaults are the paper's protocol where it has one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// TD3 or DQN. Default TD3.
    pub algorithm: Algorithm,
    /// Episodes to run. Default 3300.
    pub episodes: u64,
    /// Exploration: epsilon starts here... Default 1.0.
    pub epsilon_start: f32,
    /// ...is multiplied by this after every episode... Default 0.992.
    pub epsilon_decay: f32,
    /// ...and never drops below this. Default 0.05.
    pub epsilon_min: f32,
    /// Standard deviation of the Gaussian noise on the actor's actions
    /// (in window coordinates, [-1, 1]). Default 0.1.
    pub action_noise: f32,
    /// Transitions stored before updates start. Default 2000.
    pub warmup: usize,
    /// Batch size. Default 128.
    ///
    /// The defaults for the batch and the hidden widths (`td3.hidden`,
    /// `dqn.hidden`: 128, where the TD3 paper has 256) are what trains the
    /// shipped weights in reasonable time on a CPU: an update at 128 x 128
    /// costs about a third of one at 256 x 256.
    pub batch: usize,
    /// One update every this many environment steps. Default 1.
    pub update_every: u32,
    /// Steps of reward summed before bootstrapping (n-step returns).
    /// Default 3, Ape-X's choice: with one step the DQN's greedy policy
    /// settled on standing still in `room-10x15`, and TD3 learned more
    /// slowly.
    pub n_step: u32,
    /// Replay capacity. Default 1,000,000.
    pub capacity: usize,
    /// Prioritized replay exponent. Default 0.6.
    pub alpha: f64,
    /// Importance-weight exponent at the start, annealed to 1 over
    /// `beta_steps` updates. Defaults 0.4 and 1,000,000.
    pub beta_start: f64,
    pub beta_steps: u64,
    /// Seeds exploration. Default 0.
    pub seed: u64,
    pub td3: Td3Config,
    pub dqn: DqnConfig,
    pub encoding: EncodingConfig,
    pub path: PathConfig,
}

impl TrainConfig {
    /// Checks ranges the types cannot express.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |field, value: String, reason| {
            Err(TrainError::Config {
                field,
                value,
                reason,
            })
        };
        let unit = [
            ("epsilon_start", self.epsilon_start as f64),
            ("epsilon_decay", self.epsilon_decay as f64),
            ("epsilon_min", self.epsilon_min as f64),
            ("alpha", self.alpha),
            ("beta_start", self.beta_start),
            ("td3.gamma", self.td3.gamma as f64),
            ("td3.tau", self.td3.tau as f64),
            ("dqn.gamma", self.dqn.gamma as f64),
            ("dqn.tau", self.dqn.tau as f64),
        ];
        for (field, v) in unit {
            if !(0.0..=1.0).contains(&v) {
                return bad(field, v.to_string(), "must lie in [0, 1]");
            }
        }
        let non_negative = [
            ("action_noise", self.action_noise as f64),
            ("td3.policy_noise", self.td3.policy_noise as f64),
            ("td3.noise_clip", self.td3.noise_clip as f64),
        ];
        for (field, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, v.to_string(), "must be a finite number >= 0");
            }
        }
        for (field, v) in [
            ("td3.actor_lr", self.td3.actor_lr),
            ("td3.critic_lr", self.td3.critic_lr),
            ("dqn.lr", self.dqn.lr),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, v.to_string(), "must be a finite number > 0");
            }
        }
        if !(1..=65_536).contains(&self.batch) {
            return bad("batch", self.batch.to_string(), "must lie in 1..=65536");
        }
        if !(1..=10_000_000).contains(&self.capacity) {
            return bad(
                "capacity",
                self.capacity.to_string(),
                "must lie in 1..=10000000",
            );
        }
        for (field, v) in [
            ("td3.hidden", self.td3.hidden),
            ("dqn.hidden", self.dqn.hidden),
        ] {
            if !(1..=4096).contains(&v) {
                return bad(field, v.to_string(), "must lie in 1..=4096");
            }
        }
        let grid = self.dqn.actions;
        if !(1..=32).contains(&grid.n_v) || !(1..=32).contains(&grid.n_w) {
            return bad(
                "dqn.actions",
                format!("{} x {}", grid.n_v, grid.n_w),
                "n_v and n_w must lie in 1..=32",
            );
        }
        if !(1..=100).contains(&self.n_step) {
            return bad("n_step", self.n_step.to_string(), "must lie in 1..=100");
        }
        if !(1..=1000).contains(&self.update_every) {
            return bad(
                "update_every",
                self.update_every.to_string(),
                "must lie in 1..=1000",
            );
        }
        if !(1..=360).contains(&self.encoding.sectors) {
            return bad(
                "encoding.sectors",
                self.encoding.sectors.to_string(),
                "must lie in 1..=360",
            );
        }
        if !(self.encoding.scan_range.is_finite() && self.encoding.scan_range > 0.0) {
            return bad(
                "encoding.scan_range",
                self.encoding.scan_range.to_string(),
                "must be a finite number > 0",
            );
        }
        if !(self.encoding.distance_scale.is_finite() && self.encoding.distance_scale > 0.0) {
            return bad(
                "encoding.distance_scale",
                self.encoding.distance_scale.to_string(),
                "must be a finite number > 0",
            );
        }
        Ok(())
    }
}

impl TrainConfig {
    /// The per-step discount of the algorithm.
    pub fn gamma(&self) -> f32 {
        match self.algorithm {
            Algorithm::Td3 => self.td3.gamma,
            Algorithm::Dqn => self.dqn.gamma,
        }
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            algorithm: Algorithm::Td3,
            episodes: 3300,
            epsilon_start: 1.0,
            epsilon_decay: 0.992,
            epsilon_min: 0.05,
            action_noise: 0.1,
            warmup: 2000,
            batch: 128,
            update_every: 1,
            n_step: 3,
            capacity: 1_000_000,
            alpha: 0.6,
            beta_start: 0.4,
            beta_steps: 1_000_000,
            seed: 0,
            td3: Td3Config::new(EncodingConfig::default().dims(), 128),
            dqn: DqnConfig::new(EncodingConfig::default().dims(), 128),
            encoding: EncodingConfig::default(),
            path: PathConfig::default(),
        }
    }
}

/// A line of the training log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeLog {
    pub episode: u64,
    pub steps: u32,
    pub return_: f32,
    pub outcome: Outcome,
    pub epsilon: f32,
    /// Mean losses over the episode's updates (NaN without updates).
    pub critic_loss: f32,
    pub actor_loss: f32,
    pub updates: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("training config: field `{field}` = {value}: {reason}")]
    Config {
        field: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("training episode {episode}: no global path ({source})")]
    NoPath {
        episode: u64,
        source: planner_proc::global::PathError,
    },
    #[error("training episode {episode}: {source}")]
    Step {
        episode: u64,
        source: sim_proc::env::StepError,
    },
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error("checkpoint: {0}")]
    Checkpoint(String),
}

/// The learning agent: TD3 or DQN. Both act in window coordinates.
#[derive(Debug)]
pub enum Agent {
    Td3(Box<Td3>),
    Dqn(Box<Dqn>),
}

impl Agent {
    pub fn new(cfg: &TrainConfig) -> Self {
        let obs_dim = cfg.encoding.dims();
        match cfg.algorithm {
            Algorithm::Td3 => Agent::Td3(Box::new(Td3::new(Td3Config {
                obs_dim,
                ..cfg.td3.clone()
            }))),
            Algorithm::Dqn => Agent::Dqn(Box::new(Dqn::new(DqnConfig {
                obs_dim,
                ..cfg.dqn.clone()
            }))),
        }
    }

    /// Updates done so far.
    pub fn updates(&self) -> u64 {
        match self {
            Agent::Td3(a) => a.updates,
            Agent::Dqn(a) => a.updates,
        }
    }

    /// The greedy action for one encoded state.
    pub fn greedy(&self, state: &[f32]) -> [f32; 2] {
        match self {
            Agent::Td3(a) => {
                let v = a.act(state, 1);
                [v[0], v[1]]
            }
            Agent::Dqn(a) => a.cfg.actions.action(a.act(state, 1)[0]),
        }
    }

    /// The planner's view of the current policy: a policy file's bytes.
    pub fn policy_bytes(
        &self,
        cfg: &TrainConfig,
        provenance: String,
    ) -> Result<Vec<u8>, TrainError> {
        self.policy_bytes_with(cfg, provenance, false)
    }

    /// [`Agent::policy_bytes`], with `critic` also TD3's first critic: the
    /// graph's actors compute their transitions' priorities with it. (A
    /// DQN's policy is its Q network, enough for that.)
    pub fn policy_bytes_with(
        &self,
        cfg: &TrainConfig,
        provenance: String,
        critic: bool,
    ) -> Result<Vec<u8>, TrainError> {
        let (kind, hidden, actions, weights) = match self {
            Agent::Td3(a) => (
                PolicyKind::Td3,
                a.cfg.hidden,
                None,
                module_to_bytes(&a.actor)?,
            ),
            Agent::Dqn(a) => (
                PolicyKind::Dqn,
                a.cfg.hidden,
                Some(a.cfg.actions),
                module_to_bytes(&a.online)?,
            ),
        };
        let header = PolicyHeader {
            kind,
            obs_dim: cfg.encoding.dims(),
            hidden,
            actions,
            encoding: cfg.encoding.clone(),
            provenance,
        };
        let critic = match self {
            Agent::Td3(a) if critic => Some(module_to_bytes(&a.critic1)?),
            _ => None,
        };
        Ok(policy_with_critic_to_bytes(
            &header,
            &weights,
            critic.as_deref(),
        )?)
    }

    /// A container of `kind` (see [`common::container`]) holding `header`
    /// and every network and optimiser: a checkpoint.
    pub fn to_container<H: Serialize>(
        &self,
        kind: &str,
        header: &H,
    ) -> Result<Vec<u8>, TrainError> {
        let blobs = self.blobs()?;
        let names: Vec<String> = (0..blobs.len()).map(|i| format!("blob{i}")).collect();
        let sections: Vec<(&str, &[u8])> = names
            .iter()
            .zip(&blobs)
            .map(|(n, b)| (n.as_str(), b.as_slice()))
            .collect();
        common::container::write(kind, header, &sections)
            .map_err(|e| TrainError::Checkpoint(e.to_string()))
    }

    /// Every network and optimiser as bytes (see [`Agent::restore`]).
    pub fn blobs(&self) -> Result<Vec<Vec<u8>>, WeightsError> {
        match self {
            Agent::Td3(a) => Ok(a.checkpoint()?.blobs),
            Agent::Dqn(a) => a.checkpoint(),
        }
    }

    pub fn restore(&mut self, blobs: Vec<Vec<u8>>, updates: u64) -> Result<(), WeightsError> {
        match self {
            Agent::Td3(a) => {
                let noise_seed = a.noise_seed;
                a.restore(&Td3Checkpoint {
                    blobs,
                    updates,
                    noise_seed,
                })
            }
            Agent::Dqn(a) => a.restore(&blobs, updates),
        }
    }
}

/// The header of a checkpoint file (see [`common::container`]): the
/// counters and the resolved configuration.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CheckpointHeader {
    algorithm: Algorithm,
    episodes_done: u64,
    epsilon: f32,
    updates: u64,
    train: TrainConfig,
    scenario: ScenarioConfig,
}

/// The trainer: an environment in training mode, the agent and its memory.
pub struct Trainer {
    pub cfg: TrainConfig,
    pub env: Env,
    pub agent: Agent,
    pub memory: PrioritizedReplay<Transition>,
    pub epsilon: f32,
    rng: StdRng,
    route: Route,
    episodes_done: u64,
    steps: u64,
}

impl Trainer {
    pub fn new(scenario: ScenarioConfig, cfg: TrainConfig) -> Result<Self, TrainError> {
        Self::starting_at(scenario, cfg, 0)
    }

    fn starting_at(
        scenario: ScenarioConfig,
        cfg: TrainConfig,
        episode: u64,
    ) -> Result<Self, TrainError> {
        cfg.validate()?;
        let env = Env::starting_at(scenario, Mode::Train, episode)?;
        let route = episode_route(&env, &cfg.path, episode)?;
        let epsilon = epsilon_schedule(
            cfg.epsilon_start,
            cfg.epsilon_decay,
            cfg.epsilon_min,
            episode,
        );
        Ok(Self {
            agent: Agent::new(&cfg),
            memory: PrioritizedReplay::new(cfg.capacity, cfg.alpha),
            epsilon,
            rng: episode_rng(cfg.seed, episode),
            route,
            episodes_done: episode,
            steps: 0,
            env,
            cfg,
        })
    }

    /// Training episodes finished so far.
    pub fn episodes_done(&self) -> u64 {
        self.episodes_done
    }

    /// Everything needed to resume: a checkpoint file's bytes.
    pub fn checkpoint(&self) -> Result<Vec<u8>, TrainError> {
        let header = CheckpointHeader {
            algorithm: self.cfg.algorithm,
            episodes_done: self.episodes_done,
            epsilon: self.epsilon,
            updates: self.agent.updates(),
            train: self.cfg.clone(),
            scenario: self.env.config().clone(),
        };
        self.agent.to_container("checkpoint", &header)
    }

    /// A trainer that continues the run `bytes` was checkpointed from,
    /// with its configuration, at its next episode.
    pub fn resume(bytes: &[u8]) -> Result<Self, TrainError> {
        let (h, sections): (CheckpointHeader, _) = common::container::read("checkpoint", bytes)
            .map_err(|e| TrainError::Checkpoint(e.to_string()))?;
        if h.algorithm != h.train.algorithm {
            return Err(TrainError::Checkpoint(format!(
                "header says {} but its config says {}",
                h.algorithm.as_str(),
                h.train.algorithm.as_str()
            )));
        }
        h.scenario
            .validate()
            .map_err(|e| TrainError::Checkpoint(format!("scenario: {e}")))?;
        let mut t = Self::starting_at(h.scenario, h.train, h.episodes_done)?;
        t.agent
            .restore(sections.into_iter().map(|(_, b)| b).collect(), h.updates)?;
        t.epsilon = h.epsilon;
        Ok(t)
    }

    /// The encoded state of `obs`.
    pub fn state(&self, obs: &Observation, route: &Route) -> Vec<f32> {
        encode_observation(
            &self.cfg.encoding,
            &self.env.config().robot.limits(),
            obs,
            route,
        )
    }

    /// The action for `state`: random with probability epsilon, else the
    /// policy's with its exploration.
    fn explore(&mut self, state: &[f32]) -> [f32; 2] {
        let explorer = Explorer {
            epsilon: self.epsilon,
            action_noise: self.cfg.action_noise,
            discrete: match &self.agent {
                Agent::Td3(_) => None,
                Agent::Dqn(d) => Some(d.cfg.actions),
            },
        };
        let agent = &self.agent;
        explorer.act(&mut self.rng, || agent.greedy(state))
    }

    /// Runs one training episode and starts the next.
    pub fn episode(&mut self) -> Result<EpisodeLog, TrainError> {
        self.episode_recorded(false).map(|(log, _)| log)
    }

    /// [`Trainer::episode`], and with `record` the episode's recording
    /// (every pedestrian; no candidates: the policy acts alone).
    pub fn episode_recorded(
        &mut self,
        record: bool,
    ) -> Result<(EpisodeLog, Option<Recording>), TrainError> {
        let episode = self.env.episode();
        self.rng = episode_rng(self.cfg.seed, episode);
        let limits = self.env.config().robot.limits();
        let dt = self.env.config().episode.dt;
        let mut obs = self.env.observation();
        let mut state = self.state(&obs, &self.route);
        let (mut ret, mut closs, mut aloss, mut n_c, mut n_a) =
            (0.0f32, 0.0f32, 0.0f32, 0u32, 0u32);
        let updates_before = self.agent.updates();
        let (n, gamma) = (self.cfg.n_step as usize, self.cfg.gamma());
        let mut nstep = NStep::default();
        let none = Deliberation::default();
        let mut recording = record.then(|| Recording {
            info: EpisodeInfo {
                source: "launch train".into(),
                ..EpisodeInfo::new(
                    self.env.config(),
                    self.env.scenario(),
                    self.cfg.algorithm.as_str(),
                    Some(&self.route),
                    &obs.scan,
                    episode,
                    "train",
                )
            },
            steps: Vec::new(),
            result: ResultRecord::new(&EpisodeResult::no_path(episode, 0.0), 0.0),
        });
        loop {
            let action = self.explore(&state);
            let window = limits.window(obs.velocity, dt);
            let twist: Twist = action_to_twist(action, &window);
            let mut step = recording
                .as_ref()
                .map(|_| step_record(&self.env, &obs, &none, 0.0));
            let out = self
                .env
                .step(twist)
                .map_err(|source| TrainError::Step { episode, source })?;
            if let (Some(rec), Some(mut s)) = (recording.as_mut(), step.take()) {
                s.cmd = Some(Twist::new(q(twist.v), q(twist.w)));
                s.reward = q(out.reward);
                rec.steps.push(s);
            }
            obs = self.env.observation();
            let next = self.state(&obs, &self.route);
            ret += out.reward;
            let end = out
                .outcome
                .is_terminal()
                .then_some(matches!(out.outcome, Outcome::Goal | Outcome::Collision));
            let memory = &mut self.memory;
            nstep.push(
                (
                    std::mem::replace(&mut state, next.clone()),
                    action,
                    out.reward,
                ),
                &next,
                n,
                gamma,
                end,
                |t| memory.push(t, None),
            );
            self.steps += 1;
            if self.memory.len() >= self.cfg.warmup.max(self.cfg.batch)
                && self.steps.is_multiple_of(self.cfg.update_every as u64)
            {
                let (c, a) = self.update();
                closs += c;
                n_c += 1;
                if let Some(a) = a {
                    aloss += a;
                    n_a += 1;
                }
            }
            if out.outcome.is_terminal() {
                break;
            }
        }
        let m = *self.env.metrics();
        if let Some(rec) = recording.as_mut() {
            let obs = self.env.observation();
            rec.steps.push(step_record(&self.env, &obs, &none, 0.0));
            let result = EpisodeResult::driven(episode, &m, Vec::new());
            rec.result = ResultRecord::new(&result, m.return_);
        }
        let log = EpisodeLog {
            episode,
            steps: m.steps,
            return_: ret,
            outcome: m.outcome,
            epsilon: self.epsilon,
            critic_loss: if n_c > 0 {
                closs / n_c as f32
            } else {
                f32::NAN
            },
            actor_loss: if n_a > 0 {
                aloss / n_a as f32
            } else {
                f32::NAN
            },
            updates: self.agent.updates() - updates_before,
        };
        self.epsilon = (self.epsilon * self.cfg.epsilon_decay).max(self.cfg.epsilon_min);
        self.episodes_done += 1;
        self.env.reset()?;
        self.route = episode_route(&self.env, &self.cfg.path, self.env.episode())?;
        Ok((log, recording))
    }

    /// One update on a prioritized batch.
    fn update(&mut self) -> (f32, Option<f32>) {
        learn(&self.cfg, &mut self.agent, &mut self.memory, &mut self.rng)
    }

    /// Greedy (no exploration) success rate of the current policy, acting
    /// directly, on `seeds` of the scenario's evaluation domain.
    pub fn evaluate(&self, seeds: &[u64]) -> Result<f32, TrainError> {
        let cfg = self.env.config().clone();
        let limits = cfg.robot.limits();
        let mut goals = 0;
        for &seed in seeds {
            let mut env = Env::eval(cfg.clone(), seed)?;
            let route = episode_route(&env, &self.cfg.path, seed)?;
            while !env.outcome().is_terminal() {
                let obs = env.observation();
                let a = self.agent.greedy(&self.state(&obs, &route));
                let twist = action_to_twist(a, &limits.window(obs.velocity, cfg.episode.dt));
                env.step(twist).map_err(|source| TrainError::Step {
                    episode: seed,
                    source,
                })?;
            }
            goals += (env.outcome() == Outcome::Goal) as usize;
        }
        Ok(goals as f32 / seeds.len().max(1) as f32)
    }
}

/// One update of `agent` on a prioritized batch from `memory`; the batch's
/// priorities become its |TD errors|. Returns the (critic or Q) loss and
/// TD3's actor loss when the actor was updated. The one-process trainer
/// and the learner process both learn through this.
pub fn learn(
    cfg: &TrainConfig,
    agent: &mut Agent,
    memory: &mut PrioritizedReplay<Transition>,
    rng: &mut StdRng,
) -> (f32, Option<f32>) {
    let b = cfg.batch;
    let beta = beta_at(cfg.beta_start, cfg.beta_steps, agent.updates());
    let batch = memory.sample(b, beta, rng);
    let d = cfg.encoding.dims();
    let (mut s, mut a, mut r, mut n, mut discount) = (
        Vec::with_capacity(b * d),
        Vec::with_capacity(2 * b),
        Vec::with_capacity(b),
        Vec::with_capacity(b * d),
        Vec::with_capacity(b),
    );
    for &i in &batch.indices {
        let t = memory.get(i);
        s.extend_from_slice(&t.state);
        a.extend_from_slice(&t.action);
        r.push(t.reward);
        n.extend_from_slice(&t.next);
        discount.push(t.discount);
    }
    let (loss, aux, td) = match agent {
        Agent::Td3(agent) => agent.update(&s, &a, &r, &n, &discount, b, &batch.weights),
        Agent::Dqn(agent) => {
            let grid: ActionGrid = agent.cfg.actions;
            let idx: Vec<usize> = a.chunks(2).map(|p| grid.index([p[0], p[1]])).collect();
            let (l, td) = agent.update(&s, &idx, &r, &n, &discount, b, &batch.weights);
            (l, None, td)
        }
    };
    memory.update(&batch.indices, &td);
    (loss, aux)
}

fn episode_route(env: &Env, cfg: &PathConfig, episode: u64) -> Result<Route, TrainError> {
    let s = env.scenario();
    let start = EpisodeStart {
        map: s.map_grid(cfg.resolution),
        start: s.start,
        goal: s.goal,
    };
    Route::for_episode(&start, env.config().robot.radius, cfg)
        .map_err(|source| TrainError::NoPath { episode, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An empty 6 x 6 m room, goals 2-4 m away.
    fn empty_room() -> ScenarioConfig {
        let mut c = ScenarioConfig::room_10x15();
        c.name = "empty".into();
        c.room.width = 6.0;
        c.room.height = 6.0;
        c.obstacles.count = 0;
        c.obstacles.size_max = 1.0;
        c.pedestrians.count = 0;
        c.episode.min_start_goal_distance = 2.0;
        c.episode.max_steps = 100;
        c
    }

    fn small() -> TrainConfig {
        let mut t = TrainConfig {
            epsilon_decay: 0.95,
            warmup: 500,
            batch: 64,
            capacity: 50_000,
            beta_steps: 20_000,
            ..TrainConfig::default()
        };
        t.td3.hidden = 64;
        t.td3.actor_lr = 1e-3;
        t.td3.critic_lr = 1e-3;
        // The whole 6 m room in view: with the default 3 m the far walls
        // read as nothing, and seed 0 needed 400 episodes instead of 75.
        t.encoding.scan_range = 10.0;
        t
    }

    #[test]
    fn episodes_log_and_fill_the_memory() {
        let mut t = Trainer::new(
            empty_room(),
            TrainConfig {
                warmup: 50,
                batch: 16,
                ..small()
            },
        )
        .unwrap();
        let a = t.episode().unwrap();
        let b = t.episode().unwrap();
        assert_eq!((a.episode, b.episode), (0, 1));
        assert!(a.steps > 0 && a.steps <= 100);
        assert_eq!(t.memory.len() as u32, a.steps + b.steps);
        assert!((b.epsilon - 0.95).abs() < 1e-6);
        assert!(b.updates > 0 && b.critic_loss.is_finite());
    }

    #[test]
    fn bad_settings_are_errors_naming_the_field() {
        for (cfg, field) in [
            (
                TrainConfig {
                    batch: 0,
                    ..small()
                },
                "batch",
            ),
            (
                TrainConfig {
                    alpha: f64::NAN,
                    ..small()
                },
                "alpha",
            ),
            (
                TrainConfig {
                    capacity: 1 << 40,
                    ..small()
                },
                "capacity",
            ),
            (
                TrainConfig {
                    action_noise: f32::NAN,
                    ..small()
                },
                "action_noise",
            ),
        ] {
            let e = Trainer::new(empty_room(), cfg)
                .err()
                .expect("an error")
                .to_string();
            assert!(e.contains(field), "{e}");
        }
        let mut c = small();
        c.td3.noise_clip = -1.0;
        assert!(
            Trainer::new(empty_room(), c)
                .err()
                .unwrap()
                .to_string()
                .contains("td3.noise_clip")
        );
        let mut c = small();
        c.encoding.sectors = 0;
        assert!(
            Trainer::new(empty_room(), c)
                .err()
                .unwrap()
                .to_string()
                .contains("encoding.sectors")
        );
    }

    #[test]
    fn a_resumed_run_continues_where_the_checkpoint_was_taken() {
        let mut a = Trainer::new(
            empty_room(),
            TrainConfig {
                warmup: 60,
                batch: 16,
                ..small()
            },
        )
        .unwrap();
        for _ in 0..3 {
            a.episode().unwrap();
        }
        assert!(a.agent.updates() > 0);
        let bytes = a.checkpoint().unwrap();
        let mut b = Trainer::resume(&bytes).unwrap();
        assert_eq!(b.episodes_done(), 3);
        assert_eq!(b.env.episode(), 3);
        assert_eq!(b.epsilon.to_bits(), a.epsilon.to_bits());
        assert_eq!(b.agent.updates(), a.agent.updates());
        assert_eq!(b.cfg, a.cfg);
        let obs = a.env.observation();
        let s = a.state(&obs, &a.route);
        assert_eq!(a.agent.greedy(&s), b.agent.greedy(&s));
        assert_eq!(b.env.scenario().start, a.env.scenario().start);
        // Without updates in between (the resumed memory is empty and
        // refills first), the next episode is the same step for step.
        b.cfg.warmup = usize::MAX;
        a.cfg.warmup = usize::MAX;
        let (la, lb) = (a.episode().unwrap(), b.episode().unwrap());
        assert_eq!(
            (la.steps, la.return_.to_bits(), la.outcome, la.updates),
            (lb.steps, lb.return_.to_bits(), lb.outcome, lb.updates)
        );
        assert_eq!(a.env.robot().pose, b.env.robot().pose);
        // Damage is an error, not a panic.
        for cut in [0, 10, bytes.len() / 2, bytes.len() - 1] {
            assert!(Trainer::resume(&bytes[..cut]).is_err());
        }
    }

    #[test]
    fn a_dqn_run_checkpoints_and_resumes() {
        let cfg = TrainConfig {
            algorithm: Algorithm::Dqn,
            warmup: 60,
            batch: 16,
            ..small()
        };
        let mut a = Trainer::new(empty_room(), cfg).unwrap();
        for _ in 0..2 {
            a.episode().unwrap();
        }
        let b = Trainer::resume(&a.checkpoint().unwrap()).unwrap();
        let obs = a.env.observation();
        let s = a.state(&obs, &a.route);
        let act = b.agent.greedy(&s);
        assert_eq!(a.agent.greedy(&s), act);
        // A DQN acts on its grid.
        let grid = ActionGrid::default();
        assert_eq!(grid.action(grid.index(act)), act);
        assert!(matches!(b.agent, Agent::Dqn(_)));
    }

    /// Trains on the empty room for at most `budget` episodes, evaluating
    /// greedily on 20 seeds every 25; asserts success goes from below 0.3
    /// to above 0.9.
    fn learns_the_empty_room(cfg: TrainConfig, budget: usize) {
        let mut t = Trainer::new(empty_room(), cfg).unwrap();
        let seeds: Vec<u64> = (0..20).collect();
        let before = t.evaluate(&seeds).unwrap();
        let mut best = 0.0f32;
        for k in 0..budget {
            t.episode().unwrap();
            if k % 25 == 24 {
                best = best.max(t.evaluate(&seeds).unwrap());
                if best > 0.9 {
                    break;
                }
            }
        }
        assert!(before < 0.3, "untrained success {before}");
        assert!(
            best > 0.9,
            "success {best} after {} episodes",
            t.episodes_done()
        );
    }

    /// TD3 learns to drive to a goal in an empty room: from near 0 to
    /// above 0.9 greedy success within a fixed budget (fixed seeds). Here
    /// it passed 0.9 after 325 episodes; the budget is about twice that,
    /// because any change to the floats (a reordered sum in the simulator,
    /// a matrix kernel chosen for another CPU) sends the run another way.
    #[test]
    fn learns_to_reach_goals_in_an_empty_room() {
        learns_the_empty_room(small(), 600);
    }

    /// So does the DQN, acting on the 5 x 7 grid of the window.
    #[test]
    fn dqn_learns_to_reach_goals_in_an_empty_room() {
        let mut cfg = small();
        cfg.algorithm = Algorithm::Dqn;
        cfg.dqn.hidden = 64;
        learns_the_empty_room(cfg, 400);
    }
}
