//! The simulator benchmark: env steps per second on one thread, with the
//! cost split between the robot, the pedestrians, the collision checks,
//! the LiDAR and episode resets.

use common::config::ScenarioConfig;
use common::kinematics::Twist;
use std::time::{Duration, Instant};

use crate::env::{Env, Mode, Profile, StepError};
use crate::scenario::ScenarioError;

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("scenario `{scenario}`: {source}")]
    Step { scenario: String, source: StepError },
}

#[derive(Debug, Clone)]
pub struct BenchResult {
    pub scenario: String,
    pub steps: u64,
    pub episodes: u64,
    pub elapsed: Duration,
    pub profile: Profile,
}

impl BenchResult {
    pub fn steps_per_s(&self) -> f64 {
        self.steps as f64 / self.elapsed.as_secs_f64()
    }
}

/// A cheap controller, so the figure is the simulator's: turn towards the
/// goal, veer from the nearest beam ahead, drive when roughly facing it.
pub fn seek_goal(env: &Env) -> Twist {
    let pose = env.robot().pose;
    let g = pose.to_local(env.scenario().goal);
    let bearing = g.y.atan2(g.x);
    let ranges = env.ranges();
    let n = ranges.len();
    let front = ranges[n / 2];
    let v = if bearing.abs() < 0.6 {
        (front - 0.4).clamp(0.0, 1.2)
    } else {
        0.1
    };
    Twist::new(v, (2.0 * bearing).clamp(-1.57, 1.57))
}

/// Runs `steps` training steps of `cfg` (resetting at each episode's end)
/// and times them. `profile` adds the per-part timers (which cost a little).
pub fn run(cfg: &ScenarioConfig, steps: u64, profile: bool) -> Result<BenchResult, BenchError> {
    let mut env = Env::new(cfg.clone(), Mode::Train)?;
    if profile {
        env.enable_profile();
    }
    let mut episodes = 0;
    let t0 = Instant::now();
    for _ in 0..steps {
        let cmd = seek_goal(&env);
        let out = env.step(cmd).map_err(|source| BenchError::Step {
            scenario: cfg.name.clone(),
            source,
        })?;
        if out.outcome.is_terminal() {
            episodes += 1;
            env.reset()?;
        }
    }
    let elapsed = t0.elapsed();
    Ok(BenchResult {
        scenario: cfg.name.clone(),
        steps,
        episodes,
        elapsed,
        profile: env.profile().copied().unwrap_or_default(),
    })
}
