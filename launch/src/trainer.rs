//! Training in one process, TD3 or DQN: the simulator, the global path,
//! the encoding, exploration, the replay memory and the updates, episode
//! after episode. The process graph runs the same pieces split across
//! processes (`sim-proc`, `planner-proc`, `learner-proc`).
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
use common::encoding::action_to_twist;
use common::graph::{Observation, Outcome};
use common::kinematics::Twist;
use common::mixture::Mixture;
use common::nets::WeightsError;
use common::planner_config::{PathConfig, PlannerConfig};
use learner_proc::replay::TransitionReplay;
use learner_proc::train::{Agent, Algorithm, Execute, TrainConfig, TrainError, learn};
use planner_proc::explore::{
    Explorer, NStep, encode_observation, episode_rng, epsilon_schedule, fused_action,
};
use planner_proc::global::Route;
use planner_proc::learned::Policy;
use planner_proc::record::{EpisodeInfo, Recording, q};
use planner_proc::{Deliberation, EpisodeStart, Planner, PlannerName};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};
use sim_proc::env::Env;
use sim_proc::scenario::ScenarioError;

use crate::eval::{EpisodeResult, result_record, step_record};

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

/// What stops the one-process trainer.
#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    #[error(transparent)]
    Learner(#[from] TrainError),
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
    #[error("training episode {episode}: the fused planner: {reason}")]
    Fusion { episode: u64, reason: String },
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
    /// The first (or only) scenario trained on.
    scenario: ScenarioConfig,
    /// The whole mixture (absent from a checkpoint of one scenario and
    /// from those written before mixtures).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    mixture: Option<Mixture>,
    /// The best held-out score so far (absent: never evaluated).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    best: Option<HeldOut>,
}

/// A policy's score on the held-out seeds ([`Trainer::held_out`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeldOut {
    /// Training episodes done and updates when it was measured.
    pub episode: u64,
    pub updates: u64,
    pub episodes: u32,
    pub goals: u32,
    pub collisions: u32,
}

impl HeldOut {
    /// The rule the best policy is kept by: (goals - collisions) per
    /// held-out episode, in [-1, 1]; a tie keeps the earlier policy.
    pub fn score(&self) -> f64 {
        (self.goals as f64 - self.collisions as f64) / self.episodes.max(1) as f64
    }

    pub fn success(&self) -> f64 {
        self.goals as f64 / self.episodes.max(1) as f64
    }

    pub fn collision(&self) -> f64 {
        self.collisions as f64 / self.episodes.max(1) as f64
    }

    /// Whether this beats `best` by the rule.
    pub fn beats(&self, best: Option<&HeldOut>) -> bool {
        best.is_none_or(|b| self.score() > b.score())
    }

    /// The line a run prints for this score, beside the best so far.
    pub fn line(&self, best: Option<&HeldOut>) -> String {
        format!(
            "held out at update {}: {}/{} goals, {} collisions, score {:.3} (best {:.3})",
            self.updates,
            self.goals,
            self.episodes,
            self.collisions,
            self.score(),
            best.map_or(f64::NAN, |b| b.score())
        )
    }

    /// The best of `rows` by the rule (the earliest of equals).
    pub fn best_of(rows: &[HeldOut]) -> Option<HeldOut> {
        rows.iter().fold(None, |best, r| {
            if r.beats(best.as_ref()) {
                Some(*r)
            } else {
                best
            }
        })
    }
}

/// The trainer: an environment in training mode, the agent and its memory.
pub struct Trainer {
    pub cfg: TrainConfig,
    pub env: Env,
    pub agent: Agent,
    pub memory: TransitionReplay,
    pub epsilon: f32,
    rng: StdRng,
    route: Route,
    /// The planner that `execute = "fusion"` or `"search"` runs, on the
    /// policy as it was at the episode's start.
    fusion: Option<Box<dyn Planner>>,
    episodes_done: u64,
    steps: u64,
    /// The best held-out score so far, kept across a resume.
    pub best: Option<HeldOut>,
}

impl Trainer {
    pub fn new(scenario: ScenarioConfig, cfg: TrainConfig) -> Result<Self, TrainerError> {
        Self::on_mixture(Mixture::single(scenario), cfg)
    }

    /// A trainer on a mixture of scenarios (see [`Env::mixed`]).
    pub fn on_mixture(mixture: Mixture, cfg: TrainConfig) -> Result<Self, TrainerError> {
        Self::starting_at(mixture, cfg, 0)
    }

    fn starting_at(mixture: Mixture, cfg: TrainConfig, episode: u64) -> Result<Self, TrainerError> {
        cfg.validate()?;
        let env = Env::mixed(mixture, episode)?;
        let route = episode_route(&env, &cfg.path, episode)?;
        let epsilon = epsilon_schedule(
            cfg.epsilon_start,
            cfg.epsilon_decay,
            cfg.epsilon_min,
            episode,
        );
        Ok(Self {
            agent: Agent::new(&cfg),
            memory: TransitionReplay::new(cfg.capacity, cfg.alpha, cfg.encoding.dims()),
            epsilon,
            rng: episode_rng(cfg.seed, episode),
            route,
            fusion: None,
            best: None,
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
    pub fn checkpoint(&self) -> Result<Vec<u8>, TrainerError> {
        let header = CheckpointHeader {
            algorithm: self.cfg.algorithm,
            episodes_done: self.episodes_done,
            epsilon: self.epsilon,
            updates: self.agent.updates(),
            train: self.cfg.clone(),
            scenario: self.mixture().first().clone(),
            mixture: (self.mixture().len() > 1).then(|| self.mixture().clone()),
            best: self.best,
        };
        Ok(self.agent.to_container("checkpoint", &header)?)
    }

    /// A trainer that continues the run `bytes` was checkpointed from,
    /// with its configuration, at its next episode.
    pub fn resume(bytes: &[u8]) -> Result<Self, TrainerError> {
        let (h, sections): (CheckpointHeader, _) =
            common::container::read("checkpoint", bytes).map_err(TrainError::from)?;
        if h.algorithm != h.train.algorithm {
            return Err(TrainError::Checkpoint(format!(
                "header says {} but its config says {}",
                h.algorithm.as_str(),
                h.train.algorithm.as_str()
            ))
            .into());
        }
        let mixture = h.mixture.unwrap_or_else(|| Mixture::single(h.scenario));
        mixture
            .validate("the checkpoint's scenarios")
            .map_err(|e| TrainError::Checkpoint(format!("scenario: {e}")))?;
        let mut t = Self::starting_at(mixture, h.train, h.episodes_done)?;
        t.agent
            .restore(sections.into_iter().map(|(_, b)| b).collect(), h.updates)?;
        t.epsilon = h.epsilon;
        t.best = h.best;
        Ok(t)
    }

    /// What the trainer trains on (one scenario: a mixture of one).
    pub fn mixture(&self) -> &Mixture {
        self.env
            .mixture()
            .expect("a trainer's environment is always on a mixture")
    }

    /// Trains on `mixture` from the next episode on (a resumed run told to
    /// change its scenarios), keeping the agent, the counters and the
    /// replay memory.
    pub fn change_mixture(&mut self, mixture: Mixture) -> Result<(), TrainerError> {
        self.env = Env::mixed(mixture, self.episodes_done)?;
        self.route = episode_route(&self.env, &self.cfg.path, self.episodes_done)?;
        Ok(())
    }

    /// The global path of the current episode.
    pub fn route(&self) -> &Route {
        &self.route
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
    /// policy's (or with `execute = "fusion"` or `"search"` the planner's command
    /// for `obs`, in window coordinates) with its exploration.
    fn explore(&mut self, state: &[f32], obs: &Observation) -> [f32; 2] {
        let discrete = match &self.agent {
            Agent::Td3(_) => None,
            Agent::Dqn(d) => Some(d.cfg.actions),
        };
        let explorer = Explorer {
            epsilon: self.epsilon,
            action_noise: self.cfg.action_noise,
            discrete,
        };
        let agent = &self.agent;
        let window = self
            .env
            .config()
            .robot
            .limits()
            .window(obs.velocity, self.env.config().episode.dt);
        match self.fusion.as_mut() {
            None => explorer.act(&mut self.rng, || agent.greedy(state)),
            Some(fused) => explorer.act(&mut self.rng, || {
                fused_action(fused.plan(obs), &window, discrete)
            }),
        }
    }

    /// With `execute = "fusion"` or `"search"`: the planner on the current policy,
    /// reset for the current episode.
    fn refresh_fusion(&mut self, episode: u64) -> Result<(), TrainerError> {
        if self.cfg.execute == Execute::Policy {
            return Ok(());
        }
        let fail = |reason: String| TrainerError::Fusion { episode, reason };
        let bytes = self
            .agent
            .policy_bytes(&self.cfg, format!("fusion of episode {episode}"))?;
        let policy = Policy::from_bytes(&bytes)?;
        let name = trained_planner(&self.cfg);
        let planner_cfg = PlannerConfig {
            path: self.cfg.path.clone(),
            ..PlannerConfig::default()
        };
        let scenario = self.env.config();
        let mut fused = planner_proc::by_name(
            name,
            &scenario.robot,
            scenario.episode.dt,
            &planner_cfg,
            Some(policy),
        )
        .map_err(|e| fail(e.to_string()))?;
        let start = EpisodeStart::new(&self.env.scenario().episode_map(), self.cfg.path.resolution);
        fused.reset(&start).map_err(|e| fail(e.to_string()))?;
        self.fusion = Some(fused);
        Ok(())
    }

    /// Runs one training episode and starts the next; with `record`, also
    /// returns the episode's recording (every pedestrian; no candidates:
    /// the policy acts alone).
    pub fn episode(
        &mut self,
        record: bool,
    ) -> Result<(EpisodeLog, Option<Recording>), TrainerError> {
        let episode = self.env.episode();
        self.rng = episode_rng(self.cfg.seed, episode);
        self.refresh_fusion(episode)?;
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
                    &self.env.scenario().episode_map(),
                    self.cfg.algorithm.as_str(),
                    Some(&self.route),
                    &obs.scan,
                    episode,
                    common::graph::SlotMode::Train,
                )
            },
            steps: Vec::new(),
            result: result_record(&EpisodeResult::no_path(episode, 0.0), 0.0),
        });
        loop {
            let action = self.explore(&state, &obs);
            let window = limits.window(obs.velocity, dt);
            let twist: Twist = action_to_twist(action, &window);
            let mut step = recording
                .as_ref()
                .map(|_| step_record(&self.env, &obs, &none, 0.0));
            let out = self
                .env
                .step(twist)
                .map_err(|source| TrainerError::Step { episode, source })?;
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
                |t| {
                    memory.push(&t.wire(None), None);
                },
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
            rec.result = result_record(&result, m.return_);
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

    /// The current policy's held-out score ([`held_out`]).
    pub fn held_out(&self, seeds: &[u64]) -> Result<HeldOut, TrainerError> {
        let bytes = self
            .agent
            .policy_bytes(&self.cfg, "held-out evaluation".into())?;
        held_out(
            &bytes,
            &self.cfg,
            self.mixture(),
            seeds,
            self.episodes_done,
            self.agent.updates(),
        )
    }

    /// Greedy (no exploration) success rate of the current policy, acting
    /// directly, on `seeds` of the scenario's evaluation domain.
    pub fn evaluate(&self, seeds: &[u64]) -> Result<f32, TrainerError> {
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
                env.step(twist).map_err(|source| TrainerError::Step {
                    episode: seed,
                    source,
                })?;
            }
            goals += (env.outcome() == Outcome::Goal) as usize;
        }
        Ok(goals as f32 / seeds.len().max(1) as f32)
    }
}

/// A policy's held-out score (`bytes`, a policy file or the graph's
/// weights): the planner it ships in ([`shipped_in`]), without
/// exploration, on evaluation seeds `seeds` (evaluation
/// domain, never trained on); with a mixture, seed k runs in entry k mod
/// the entries' count. `episode` and `updates` say when it was trained to.
pub fn held_out(
    bytes: &[u8],
    cfg: &TrainConfig,
    mixture: &Mixture,
    seeds: &[u64],
    episode: u64,
    updates: u64,
) -> Result<HeldOut, TrainerError> {
    let policy = Policy::from_bytes(bytes)?;
    let name = shipped_in(cfg);
    let planner_cfg = PlannerConfig {
        path: cfg.path.clone(),
        ..PlannerConfig::default()
    };
    let mut out = HeldOut {
        episode,
        updates,
        episodes: 0,
        goals: 0,
        collisions: 0,
    };
    let fail = |reason: String| TrainerError::Fusion { episode, reason };
    // One planner for every seed: a mixture's entries share the robot
    // and the control period, and each episode resets it.
    let first = mixture.first();
    let mut planner = planner_proc::by_name(
        name,
        &first.robot,
        first.episode.dt,
        &planner_cfg,
        Some(policy),
    )
    .map_err(|e| fail(e.to_string()))?;
    for (k, &seed) in seeds.iter().enumerate() {
        let scenario = mixture.get(k % mixture.len());
        let (_, results) = crate::eval::evaluate(
            scenario,
            &[seed],
            planner.as_mut(),
            cfg.path.resolution,
            false,
            |_, _| {},
        )
        .map_err(|e| fail(format!("held-out seed {seed} of {}: {e}", scenario.name)))?;
        for r in results {
            out.episodes += 1;
            out.goals += (r.outcome == crate::eval::EvalOutcome::Goal) as u32;
            out.collisions += (r.outcome == crate::eval::EvalOutcome::Collision) as u32;
        }
    }
    Ok(out)
}

/// What the training episodes run: the bare policy, its fusion, or the
/// search planner on it (TD3 only: [`TrainConfig::validate`]).
pub fn trained_planner(t: &TrainConfig) -> PlannerName {
    match (t.execute, t.algorithm) {
        (Execute::Policy, Algorithm::Td3) => PlannerName::Td3,
        (Execute::Policy, Algorithm::Dqn) => PlannerName::Dqn,
        (Execute::Fusion, Algorithm::Td3) => PlannerName::Td3Dwa,
        (Execute::Fusion | Execute::Search, Algorithm::Dqn) => PlannerName::DqnDwa,
        (Execute::Search, Algorithm::Td3) => PlannerName::Td3Search,
    }
}

/// The planner a run's policy ships in, which the held-out evaluation
/// scores: the search planner for a run trained with it driving, else
/// the fusion (TD3-DWA for TD3, DQN-DWA for the DQN).
pub fn shipped_in(t: &TrainConfig) -> PlannerName {
    match (t.execute, t.algorithm) {
        (Execute::Search, Algorithm::Td3) => PlannerName::Td3Search,
        (_, Algorithm::Td3) => PlannerName::Td3Dwa,
        (_, Algorithm::Dqn) => PlannerName::DqnDwa,
    }
}

/// The global path of the environment's current episode.
pub(crate) fn episode_route(
    env: &Env,
    cfg: &PathConfig,
    episode: u64,
) -> Result<Route, TrainerError> {
    let start = EpisodeStart::new(&env.scenario().episode_map(), cfg.resolution);
    Route::for_episode(&start, env.config().robot.radius, cfg)
        .map_err(|source| TrainerError::NoPath { episode, source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim_proc::env::Mode;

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

    /// With `execute = "fusion"` (or `"search"`) the stored actions are
    /// the planner's commands in window coordinates: replaying the
    /// episode with TD3-DWA (td3-search) on the same (not yet updated)
    /// policy gives them back, and they are not what the bare policy
    /// would have done.
    #[test]
    fn training_inside_the_fusion_stores_the_fused_command() {
        stores_the_planners_command(Execute::Fusion, PlannerName::Td3Dwa);
    }

    #[test]
    fn training_with_the_search_driving_stores_its_command() {
        stores_the_planners_command(Execute::Search, PlannerName::Td3Search);
        assert_eq!(
            shipped_in(&TrainConfig {
                execute: Execute::Search,
                ..small()
            }),
            PlannerName::Td3Search,
            "held out, the policy is scored in the planner that drove"
        );
        let dqn = TrainConfig {
            execute: Execute::Search,
            algorithm: Algorithm::Dqn,
            ..small()
        };
        let e = dqn.validate().unwrap_err().to_string();
        assert!(e.contains("execute") && e.contains("td3"), "{e}");
    }

    fn stores_the_planners_command(execute: Execute, name: PlannerName) {
        let mut room = ScenarioConfig::room_10x15();
        room.episode.max_steps = 40;
        let cfg = TrainConfig {
            execute,
            epsilon_start: 0.0,
            epsilon_min: 0.0,
            action_noise: 0.0,
            n_step: 1,
            // No update inside the episode: the policy stays the one the
            // fusion was built with.
            warmup: 10_000,
            ..small()
        };
        let mut t = Trainer::new(room.clone(), cfg.clone()).unwrap();
        let policy =
            Policy::from_bytes(&t.agent.policy_bytes(&cfg, "test".into()).unwrap()).unwrap();
        let log = t.episode(false).unwrap().0;
        assert_eq!(t.memory.len() as u32, log.steps);

        let mut env = Env::starting_at(room.clone(), Mode::Train, 0).unwrap();
        let planner_cfg = PlannerConfig {
            path: cfg.path.clone(),
            ..PlannerConfig::default()
        };
        assert_eq!(trained_planner(&cfg), name);
        let mut fused = planner_proc::by_name(
            name,
            &room.robot,
            room.episode.dt,
            &planner_cfg,
            Some(policy.clone()),
        )
        .unwrap();
        fused
            .reset(&EpisodeStart::new(
                &env.scenario().episode_map(),
                cfg.path.resolution,
            ))
            .unwrap();
        let limits = room.robot.limits();
        let (mut same, mut differs_from_policy) = (0, 0);
        for i in 0..log.steps as usize {
            let obs = env.observation();
            let window = limits.window(obs.velocity, room.episode.dt);
            let cmd = fused.plan(&obs);
            let stored = t.memory.get(i).action;
            let want = common::encoding::twist_to_action(cmd, &window).map(|x| x.clamp(-1.0, 1.0));
            same +=
                ((stored[0] - want[0]).abs() < 1e-4 && (stored[1] - want[1]).abs() < 1e-4) as u32;
            let bare = t.agent.greedy(t.memory.get(i).state);
            differs_from_policy +=
                ((bare[0] - stored[0]).abs() > 0.05 || (bare[1] - stored[1]).abs() > 0.05) as u32;
            env.step(action_to_twist(stored, &window)).unwrap();
        }
        assert_eq!(same, log.steps, "every stored action is {name}'s command");
        assert!(
            differs_from_policy > log.steps / 2,
            "{name}'s commands are mostly not the bare policy's: {differs_from_policy} of {}",
            log.steps
        );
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
        let a = t.episode(false).unwrap().0;
        let b = t.episode(false).unwrap().0;
        assert_eq!((a.episode, b.episode), (0, 1));
        assert!(a.steps > 0 && a.steps <= 100);
        assert_eq!(t.memory.len() as u32, a.steps + b.steps);
        assert!((b.epsilon - 0.95).abs() < 1e-6);
        assert!(b.updates > 0 && b.critic_loss.is_finite());
    }

    #[test]
    fn a_policy_that_sees_pedestrians_trains_on_them() {
        let mut room = ScenarioConfig::room_10x15();
        room.episode.max_steps = 30;
        let mut cfg = TrainConfig {
            warmup: 20,
            batch: 8,
            ..small()
        };
        cfg.encoding.pedestrians = 2;
        let mut t = Trainer::new(room, cfg).unwrap();
        let log = t.episode(false).unwrap().0;
        assert!(log.steps > 0 && log.updates > 0, "{log:?}");
        let stored = t.memory.get(0);
        assert_eq!(stored.state.len(), 36 + 5 + 10);
        // Somewhere in the episode a pedestrian was in sight, and encoded.
        let seen = (0..t.memory.len()).any(|i| {
            let s = &t.memory.get(i).state;
            s[41 + 4] == 1.0
        });
        assert!(seen);
    }

    /// The learner's bounds on untrusted transitions refuse nothing that
    /// training itself stores: walkers encoded, their velocities relative,
    /// the time-to-collision penalty on, in the room with actors.
    #[test]
    fn every_transition_training_stores_lies_inside_the_learners_bounds() {
        let mut room = ScenarioConfig::resolve("room-10x15-actors").unwrap();
        room.episode.max_steps = 120;
        let mut cfg = TrainConfig {
            warmup: 20,
            batch: 8,
            reward: Some(common::config::RewardConfig {
                ttc: -0.5,
                ..room.reward.clone()
            }),
            ..small()
        };
        cfg.encoding.pedestrians = 4;
        cfg.encoding.relative = true;
        cfg.encoding.order = common::encoding::PedestrianOrder::Ttc;
        let bounds = common::graph::TransitionBounds::new(
            &cfg.encoding,
            [&room],
            cfg.reward.as_ref(),
            cfg.n_step,
        );
        let mut t = Trainer::new(room, cfg).unwrap();
        for _ in 0..4 {
            t.episode(false).unwrap();
        }
        assert!(t.memory.len() > 100);
        let mut wire = Vec::new();
        for i in 0..t.memory.len() {
            t.memory.get(i).wire().write(&mut wire);
        }
        assert_eq!(bounds.check(&wire), Ok(()));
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
            a.episode(false).unwrap();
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
        let (la, lb) = (a.episode(false).unwrap().0, b.episode(false).unwrap().0);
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
    fn the_best_policy_is_kept_by_goals_minus_collisions_and_a_tie_keeps_the_earlier() {
        let h = |goals, collisions| HeldOut {
            episode: 0,
            updates: 0,
            episodes: 10,
            goals,
            collisions,
        };
        assert!(h(5, 0).beats(None));
        assert!(h(6, 1).beats(Some(&h(4, 0)))); // 0.5 against 0.4
        assert!(!h(6, 2).beats(Some(&h(4, 0)))); // a tie
        assert!(!h(9, 6).beats(Some(&h(4, 0)))); // more goals, more collisions
        assert_eq!((h(3, 2).success(), h(3, 2).collision()), (0.3, 0.2));
        // Of a resumed run's rows, the earliest of the best.
        let mut rows = [h(4, 0), h(7, 1), h(3, 0), h(6, 0), h(8, 2)];
        for (i, r) in rows.iter_mut().enumerate() {
            r.episode = i as u64;
        }
        assert_eq!(HeldOut::best_of(&rows).map(|b| b.episode), Some(1));
        assert_eq!(HeldOut::best_of(&[]), None);
    }

    /// A run on a mixture checkpoints its mixture and resumes on it; told
    /// to change, it trains on the new one from its next episode.
    #[test]
    fn a_mixture_run_resumes_on_its_mixture_and_changes_when_told() {
        let mut other = empty_room();
        other.name = "empty-8x8".into();
        other.room.width = 8.0;
        other.room.height = 8.0;
        let mixture = |a: &ScenarioConfig, b: &ScenarioConfig| {
            let dir = std::env::temp_dir().join(format!(
                "td3dwa-trainer-mix-{}-{}-{}",
                std::process::id(),
                a.name,
                b.name
            ));
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(dir.join("a.toml"), a.to_toml()).unwrap();
            std::fs::write(dir.join("b.toml"), b.to_toml()).unwrap();
            let entries = ["a.toml", "b.toml"].map(|name| common::mixture::MixtureEntry {
                name: name.into(),
                weight: 1.0,
            });
            let resolved = Mixture::resolve(&entries, Some(&dir), "test").unwrap();
            std::fs::remove_dir_all(&dir).unwrap();
            resolved
        };
        let m = mixture(&empty_room(), &other);
        let cfg = TrainConfig {
            warmup: usize::MAX,
            ..small()
        };
        let mut a = Trainer::on_mixture(m.clone(), cfg).unwrap();
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..80 {
            seen.insert(a.env.config().name.clone());
            a.episode(false).unwrap();
        }
        assert_eq!(seen.len(), 2, "{seen:?}");
        let b = Trainer::resume(&a.checkpoint().unwrap()).unwrap();
        assert_eq!(*b.mixture(), m);
        assert_eq!(b.env.config().name, a.env.config().name);
        assert_eq!(b.env.scenario().start, a.env.scenario().start);
        // Changed: only the new scenario from here.
        let mut c = Trainer::resume(&a.checkpoint().unwrap()).unwrap();
        c.change_mixture(Mixture::single(other.clone())).unwrap();
        assert_eq!(c.episodes_done(), 80);
        for _ in 0..3 {
            assert_eq!(c.env.config().name, "empty-8x8");
            c.episode(false).unwrap();
        }
        let d = Trainer::resume(&c.checkpoint().unwrap()).unwrap();
        assert_eq!(*d.mixture(), Mixture::single(other));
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
            a.episode(false).unwrap();
        }
        let b = Trainer::resume(&a.checkpoint().unwrap()).unwrap();
        let obs = a.env.observation();
        let s = a.state(&obs, &a.route);
        let act = b.agent.greedy(&s);
        assert_eq!(a.agent.greedy(&s), act);
        // A DQN acts on its grid.
        let grid = common::encoding::ActionGrid::default();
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
            t.episode(false).unwrap();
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
