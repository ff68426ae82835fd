//! The simulator as a learning library steps it (Gymnasium's contract:
//! reset, then step until terminated or truncated), with what `launch
//! train` uses: the observation encoding and global path of a
//! [`TrainConfig`], the action mapped onto the dynamic window, the
//! simulator's reward, and the same episodes. The Python package wraps
//! [`GymEnv`] and [`VecGymEnv`]; nothing here knows of Python.
//!
//! Episodes are numbered as the simulator numbers them: training episode
//! `e` is the one `launch train` runs as its episode `e`; evaluation
//! episode `s` is evaluation seed `s`, the one `launch bench --seed-start
//! s` runs first.

use common::config::ScenarioConfig;
use common::encoding::action_to_twist;
use common::graph::{Observation, Outcome};
use common::kinematics::{Twist, VelocityLimits};
use learner_proc::train::TrainConfig;
use planner_proc::EpisodeStart;
use planner_proc::explore::encode_observation;
use planner_proc::global::Route;
use sim_proc::env::{Env, EpisodeMetrics, Mode, StepError};
use sim_proc::scenario::ScenarioError;

use crate::trainer::{TrainerError, episode_route};

/// Which seed domain episodes come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Episodes {
    /// The training domain, as `launch train` draws them.
    Train,
    /// The evaluation domain, as `launch bench` draws them.
    Eval,
}

impl Episodes {
    pub fn parse(s: &str) -> Result<Self, GymError> {
        match s {
            "train" => Ok(Self::Train),
            "eval" => Ok(Self::Eval),
            other => Err(GymError::Mode(other.to_string())),
        }
    }

    fn mode(self) -> Mode {
        match self {
            Self::Train => Mode::Train,
            // An empty list: episode s is evaluation seed s.
            Self::Eval => Mode::Eval(Vec::new()),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum GymError {
    #[error("mode {0:?}: expected \"train\" or \"eval\"")]
    Mode(String),
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Trainer(#[from] TrainerError),
    #[error("episode {episode}: {source}")]
    Step { episode: u64, source: StepError },
    #[error("action [{0}, {1}]: not finite")]
    Action(f32, f32),
}

/// What a step gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub reward: f32,
    /// Ended at the goal or in a collision.
    pub terminated: bool,
    /// Ended by the step limit.
    pub truncated: bool,
    pub outcome: Outcome,
    /// The command that was sent (the action on the window).
    pub command: Twist,
}

/// One environment.
pub struct GymEnv {
    env: Env,
    route: Route,
    train: TrainConfig,
    episodes: Episodes,
    limits: VelocityLimits,
    dt: f32,
    obs: Observation,
}

impl GymEnv {
    /// Episode `episode` of `episodes`, ready.
    pub fn new(
        scenario: ScenarioConfig,
        train: TrainConfig,
        episodes: Episodes,
        episode: u64,
    ) -> Result<Self, GymError> {
        let env = Env::starting_at(scenario, episodes.mode(), episode)?;
        let route = episode_route(&env, &train.path, episode)?;
        let limits = env.config().robot.limits();
        let dt = env.config().episode.dt;
        let obs = env.observation();
        Ok(Self {
            env,
            route,
            train,
            episodes,
            limits,
            dt,
            obs,
        })
    }

    /// Starts episode `episode`, or without one the next after the
    /// current.
    pub fn reset(&mut self, episode: Option<u64>) -> Result<(), GymError> {
        match episode {
            Some(e) => {
                self.env = Env::starting_at(self.env.config().clone(), self.episodes.mode(), e)?
            }
            None => self.env.reset()?,
        }
        self.route = episode_route(&self.env, &self.train.path, self.env.episode())?;
        self.env.observe(&mut self.obs);
        Ok(())
    }

    /// Length of an encoded observation.
    pub fn dims(&self) -> usize {
        self.train.encoding.dims()
    }

    /// The encoded observation, as the trainer's actor sees it.
    pub fn encoded(&self) -> Vec<f32> {
        encode_observation(&self.train.encoding, &self.limits, &self.obs, &self.route)
    }

    /// The raw observation (what a planner takes).
    pub fn observation(&self) -> &Observation {
        &self.obs
    }

    /// The start of the current episode, for a planner's reset.
    pub fn episode_start(&self, map_resolution: f32) -> EpisodeStart {
        EpisodeStart::new(&self.env.scenario().episode_map(), map_resolution)
    }

    /// The command that `action` (in [-1, 1]^2, clipped) asks for now.
    pub fn command_of(&self, action: [f32; 2]) -> Twist {
        let window = self.limits.window(self.obs.velocity, self.dt);
        action_to_twist(action, &window)
    }

    /// One step with a policy's action.
    pub fn step(&mut self, action: [f32; 2]) -> Result<Transition, GymError> {
        if !(action[0].is_finite() && action[1].is_finite()) {
            return Err(GymError::Action(action[0], action[1]));
        }
        self.step_command(self.command_of(action))
    }

    /// One step with a velocity command (a planner's).
    pub fn step_command(&mut self, command: Twist) -> Result<Transition, GymError> {
        let episode = self.env.episode();
        let out = self
            .env
            .step(command)
            .map_err(|source| GymError::Step { episode, source })?;
        self.env.observe(&mut self.obs);
        Ok(Transition {
            reward: out.reward,
            terminated: matches!(out.outcome, Outcome::Goal | Outcome::Collision),
            truncated: out.outcome == Outcome::Timeout,
            outcome: out.outcome,
            command,
        })
    }

    pub fn episode(&self) -> u64 {
        self.env.episode()
    }

    pub fn metrics(&self) -> &EpisodeMetrics {
        self.env.metrics()
    }

    pub fn train(&self) -> &TrainConfig {
        &self.train
    }

    pub fn env(&self) -> &Env {
        &self.env
    }

    pub fn route(&self) -> &Route {
        &self.route
    }
}

/// `n` environments stepped in one call, resetting each as its episode
/// ends (Gymnasium's same-step autoreset: the returned observation is the
/// new episode's, the last one of the ended episode is kept apart).
/// Environment `i` runs episodes `first + i`, `first + i + n`, ...: no
/// two share an episode.
pub struct VecGymEnv {
    envs: Vec<GymEnv>,
    next: Vec<u64>,
}

/// What a vectorised step writes, one row per environment.
pub struct VecStep<'a> {
    /// `n x dims`: the observation after the step (the next episode's
    /// first where one ended).
    pub obs: &'a mut [f32],
    pub rewards: &'a mut [f32],
    pub terminated: &'a mut [bool],
    pub truncated: &'a mut [bool],
    /// `n x dims`: the ended episode's last observation (untouched rows
    /// where none ended).
    pub final_obs: &'a mut [f32],
}

impl VecGymEnv {
    pub fn new(
        scenario: &ScenarioConfig,
        train: &TrainConfig,
        episodes: Episodes,
        n: usize,
        first: u64,
    ) -> Result<Self, GymError> {
        let envs = (0..n as u64)
            .map(|i| GymEnv::new(scenario.clone(), train.clone(), episodes, first + i))
            .collect::<Result<Vec<_>, _>>()?;
        let next = (0..n as u64).map(|i| first + i + n as u64).collect();
        Ok(Self { envs, next })
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    pub fn dims(&self) -> usize {
        self.envs.first().map_or(0, GymEnv::dims)
    }

    pub fn envs(&self) -> &[GymEnv] {
        &self.envs
    }

    /// Restarts environment `i` at `first + i` and so on.
    pub fn reset(&mut self, first: u64, obs: &mut [f32]) -> Result<(), GymError> {
        let n = self.envs.len() as u64;
        for (i, env) in self.envs.iter_mut().enumerate() {
            env.reset(Some(first + i as u64))?;
            self.next[i] = first + i as u64 + n;
        }
        self.write_obs(obs);
        Ok(())
    }

    /// Every encoded observation, row after row.
    pub fn write_obs(&self, obs: &mut [f32]) {
        let d = self.dims();
        for (env, row) in self.envs.iter().zip(obs.chunks_exact_mut(d)) {
            row.copy_from_slice(&env.encoded());
        }
    }

    /// One step of every environment; `actions` is `n x 2`.
    pub fn step(&mut self, actions: &[f32], out: VecStep<'_>) -> Result<(), GymError> {
        let (d, n) = (self.dims(), self.envs.len() as u64);
        for (i, env) in self.envs.iter_mut().enumerate() {
            let t = env.step([actions[2 * i], actions[2 * i + 1]])?;
            out.rewards[i] = t.reward;
            out.terminated[i] = t.terminated;
            out.truncated[i] = t.truncated;
            let row = i * d..(i + 1) * d;
            if t.terminated || t.truncated {
                out.final_obs[row.clone()].copy_from_slice(&env.encoded());
                env.reset(Some(self.next[i]))?;
                self.next[i] += n;
            }
            out.obs[row].copy_from_slice(&env.encoded());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trainer::Trainer;

    /// The environment's first observation is the trainer's, episode for
    /// episode: the same scenario, route and encoding.
    #[test]
    fn the_first_observation_is_the_trainers() {
        let cfg = ScenarioConfig::room_10x15();
        let train = TrainConfig::default();
        let mut gym = GymEnv::new(cfg.clone(), train.clone(), Episodes::Train, 0).unwrap();
        let t = Trainer::new(cfg, train).unwrap();
        let obs = t.env.observation();
        assert_eq!(gym.encoded(), t.state(&obs, t.route()));
        // Reset to another episode and back: the same episode again.
        let first = gym.encoded();
        gym.reset(Some(7)).unwrap();
        assert_ne!(gym.encoded(), first);
        gym.reset(Some(0)).unwrap();
        assert_eq!(gym.encoded(), first);
    }

    /// Stepping with an action is stepping with the command the trainer
    /// maps it to; an episode ends terminated or truncated, once.
    #[test]
    fn actions_map_onto_the_window_and_episodes_end() {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.episode.max_steps = 30;
        let mut a = GymEnv::new(cfg.clone(), TrainConfig::default(), Episodes::Eval, 3).unwrap();
        let mut env = Env::eval(cfg, 3).unwrap();
        let limits = env.config().robot.limits();
        let mut steps = 0;
        loop {
            let action = [0.9, -0.2];
            let obs = env.observation();
            let cmd = action_to_twist(action, &limits.window(obs.velocity, 0.1));
            let want = env.step(cmd).unwrap();
            let got = a.step(action).unwrap();
            assert_eq!((got.reward, got.command), (want.reward, cmd));
            steps += 1;
            if got.terminated || got.truncated {
                assert_eq!(got.truncated, want.outcome == Outcome::Timeout);
                break;
            }
        }
        assert!(steps <= 30);
        assert!(a.step([0.0, 0.0]).is_err(), "stepping past the end");
        assert!(matches!(a.step([f32::NAN, 0.0]), Err(GymError::Action(..))));
    }

    #[test]
    fn vectorised_environments_reset_themselves_onto_their_own_episodes() {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.episode.max_steps = 5;
        let train = TrainConfig::default();
        let mut v = VecGymEnv::new(&cfg, &train, Episodes::Train, 3, 10).unwrap();
        let d = v.dims();
        let (mut obs, mut fin) = (vec![0.0; 3 * d], vec![0.0; 3 * d]);
        let (mut r, mut te, mut tr) = ([0.0; 3], [false; 3], [false; 3]);
        let episodes: Vec<u64> = v.envs().iter().map(GymEnv::episode).collect();
        assert_eq!(episodes, [10, 11, 12]);
        for _ in 0..5 {
            let out = VecStep {
                obs: &mut obs,
                rewards: &mut r,
                terminated: &mut te,
                truncated: &mut tr,
                final_obs: &mut fin,
            };
            v.step(&[0.0; 6], out).unwrap();
        }
        // All timed out at step 5 and moved on by 3.
        assert_eq!(tr, [true; 3]);
        let episodes: Vec<u64> = v.envs().iter().map(GymEnv::episode).collect();
        assert_eq!(episodes, [13, 14, 15]);
        let fresh = GymEnv::new(cfg, train, Episodes::Train, 14).unwrap();
        assert_eq!(&obs[d..2 * d], fresh.encoded().as_slice());
    }
}
