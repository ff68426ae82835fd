//! TD3 training in one process: the simulator, the global path, the
//! encoding, exploration, the replay memory and the updates, episode after
//! episode. The process graph runs the same pieces split across processes.
//!
//! Per step: encode the observation (the scan's points, the carrot on the
//! global path, the velocity); act (with probability epsilon a uniform
//! random action, else the actor's plus Gaussian noise), map the action onto
//! the dynamic window, step; store the transition (a timeout is not a
//! terminal state for the bootstrap); once the memory holds `warmup`
//! transitions, one TD3 update per step on a prioritized batch. Per episode
//! epsilon decays by `epsilon_decay` down to `epsilon_min` (the paper's
//! schedule: 1.0, 0.992, 0.05).

use common::config::ScenarioConfig;
use common::encoding::{EncodingConfig, action_to_twist, encode};
use common::kinematics::Twist;
use common::msg::{Observation, Outcome};
use common::planner_config::PathConfig;
use planner_proc::EpisodeStart;
use planner_proc::global::Route;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use sim_proc::env::{Env, Mode};
use sim_proc::scenario::ScenarioError;

use crate::replay::{PrioritizedReplay, beta_at};
use crate::td3::{Td3, Td3Config};

/// Training settings; defaults are the paper's protocol where it has one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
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
    /// Batch size. Default 256.
    pub batch: usize,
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
        if !(1..=4096).contains(&self.td3.hidden) {
            return bad(
                "td3.hidden",
                self.td3.hidden.to_string(),
                "must lie in 1..=4096",
            );
        }
        if !(1..=360).contains(&self.encoding.sectors) {
            return bad(
                "encoding.sectors",
                self.encoding.sectors.to_string(),
                "must lie in 1..=360",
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

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            episodes: 3300,
            epsilon_start: 1.0,
            epsilon_decay: 0.992,
            epsilon_min: 0.05,
            action_noise: 0.1,
            warmup: 2000,
            batch: 256,
            capacity: 1_000_000,
            alpha: 0.6,
            beta_start: 0.4,
            beta_steps: 1_000_000,
            seed: 0,
            td3: Td3Config::default(),
            encoding: EncodingConfig::default(),
            path: PathConfig::default(),
        }
    }
}

/// One stored transition.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    pub state: Vec<f32>,
    pub action: [f32; 2],
    pub reward: f32,
    pub next: Vec<f32>,
    /// 1 at a terminal state (goal, collision), 0 otherwise (a timeout
    /// bootstraps).
    pub done: f32,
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
}

/// The trainer: an environment in training mode, the agent and its memory.
pub struct Trainer {
    pub cfg: TrainConfig,
    pub env: Env,
    pub agent: Td3,
    pub memory: PrioritizedReplay<Transition>,
    pub epsilon: f32,
    rng: StdRng,
    route: Route,
    episodes_done: u64,
}

impl Trainer {
    pub fn new(scenario: ScenarioConfig, cfg: TrainConfig) -> Result<Self, TrainError> {
        cfg.validate()?;
        let env = Env::new(scenario, Mode::Train)?;
        let route = episode_route(&env, &cfg.path, 0)?;
        let mut td3 = cfg.td3.clone();
        td3.obs_dim = cfg.encoding.dims();
        Ok(Self {
            agent: Td3::new(td3),
            memory: PrioritizedReplay::new(cfg.capacity, cfg.alpha),
            epsilon: cfg.epsilon_start,
            rng: StdRng::seed_from_u64(cfg.seed),
            route,
            episodes_done: 0,
            env,
            cfg,
        })
    }

    /// Training episodes finished so far.
    pub fn episodes_done(&self) -> u64 {
        self.episodes_done
    }

    /// The encoded state of `obs`.
    pub fn state(&self, obs: &Observation, route: &Route) -> Vec<f32> {
        let mut out = vec![0.0; self.cfg.encoding.dims()];
        let carrot = obs.pose.to_local(route.carrot(obs.pose.position()));
        let limits = self.env.config().robot.limits();
        encode(
            &self.cfg.encoding,
            &limits,
            obs.scan.points(),
            obs.scan.range_max,
            obs.velocity,
            carrot,
            &mut out,
        );
        out
    }

    /// Runs one training episode and starts the next.
    pub fn episode(&mut self) -> Result<EpisodeLog, TrainError> {
        let episode = self.env.episode();
        let limits = self.env.config().robot.limits();
        let dt = self.env.config().episode.dt;
        let mut obs = self.env.observation();
        let mut state = self.state(&obs, &self.route);
        let (mut ret, mut closs, mut aloss, mut n_c, mut n_a) =
            (0.0f32, 0.0f32, 0.0f32, 0u32, 0u32);
        let updates_before = self.agent.updates;
        loop {
            let action = if self.rng.random::<f32>() < self.epsilon {
                [
                    self.rng.random_range(-1.0..=1.0),
                    self.rng.random_range(-1.0..=1.0),
                ]
            } else {
                let a = self.agent.act(&state, 1);
                let mut noisy = [0.0f32; 2];
                for (k, n) in noisy.iter_mut().enumerate() {
                    *n = (a[k] + self.cfg.action_noise * gaussian(&mut self.rng)).clamp(-1.0, 1.0);
                }
                noisy
            };
            let window = limits.window(obs.velocity, dt);
            let twist: Twist = action_to_twist(action, &window);
            let out = self
                .env
                .step(twist)
                .map_err(|source| TrainError::Step { episode, source })?;
            obs = self.env.observation();
            let next = self.state(&obs, &self.route);
            ret += out.reward;
            let done = matches!(out.outcome, Outcome::Goal | Outcome::Collision) as u8 as f32;
            self.memory.push(
                Transition {
                    state: std::mem::replace(&mut state, next.clone()),
                    action,
                    reward: out.reward,
                    next,
                    done,
                },
                None,
            );
            if self.memory.len() >= self.cfg.warmup.max(self.cfg.batch) {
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
            updates: self.agent.updates - updates_before,
        };
        self.epsilon = (self.epsilon * self.cfg.epsilon_decay).max(self.cfg.epsilon_min);
        self.episodes_done += 1;
        self.env.reset()?;
        self.route = episode_route(&self.env, &self.cfg.path, self.env.episode())?;
        Ok(log)
    }

    /// One TD3 update on a prioritized batch; new priorities from its TD
    /// errors.
    fn update(&mut self) -> (f32, Option<f32>) {
        let b = self.cfg.batch;
        let beta = beta_at(self.cfg.beta_start, self.cfg.beta_steps, self.agent.updates);
        let batch = self.memory.sample(b, beta, &mut self.rng);
        let d = self.cfg.encoding.dims();
        let (mut s, mut a, mut r, mut n, mut done) = (
            Vec::with_capacity(b * d),
            Vec::with_capacity(2 * b),
            Vec::with_capacity(b),
            Vec::with_capacity(b * d),
            Vec::with_capacity(b),
        );
        for &i in &batch.indices {
            let t = self.memory.get(i);
            s.extend_from_slice(&t.state);
            a.extend_from_slice(&t.action);
            r.push(t.reward);
            n.extend_from_slice(&t.next);
            done.push(t.done);
        }
        let (c, al, td) = self.agent.update(&s, &a, &r, &n, &done, b, &batch.weights);
        self.memory.update(&batch.indices, &td);
        (c, al)
    }

    /// Greedy (no exploration) success rate of the current actor on `seeds`
    /// of the scenario's evaluation domain.
    pub fn evaluate(&self, seeds: &[u64]) -> Result<f32, TrainError> {
        let cfg = self.env.config().clone();
        let limits = cfg.robot.limits();
        let mut goals = 0;
        for &seed in seeds {
            let mut env = Env::eval(cfg.clone(), seed)?;
            let route = episode_route(&env, &self.cfg.path, seed)?;
            while !env.outcome().is_terminal() {
                let obs = env.observation();
                let a = self.agent.act(&self.state(&obs, &route), 1);
                let twist =
                    action_to_twist([a[0], a[1]], &limits.window(obs.velocity, cfg.episode.dt));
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

/// A standard normal draw (Box-Muller).
fn gaussian(rng: &mut StdRng) -> f32 {
    let u1 = rng.random::<f32>().max(1e-12);
    let u2 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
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

    /// TD3 learns to drive to a goal in an empty room: from near 0 to
    /// above 0.9 greedy success within a fixed budget (fixed seeds).
    #[test]
    fn learns_to_reach_goals_in_an_empty_room() {
        let mut t = Trainer::new(empty_room(), small()).unwrap();
        let seeds: Vec<u64> = (0..20).collect();
        let before = t.evaluate(&seeds).unwrap();
        let mut best = 0.0f32;
        for k in 0..300 {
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
}
