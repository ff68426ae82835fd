//! The evaluation harness: N episodes of a scenario with a planner, in one
//! process, deterministic by seed.

use common::config::ScenarioConfig;
use common::msg::Outcome;
use serde::Serialize;
use std::time::Instant;

use crate::record::{EpisodeInfo, PedestrianRecord, Recording, ResultRecord, StepRecord, q};
use crate::{Deliberation, EpisodeStart, PlanError, Planner};
use common::kinematics::Twist;
use common::msg::Observation;
use sim_proc::env::{Env, EpisodeMetrics};
use sim_proc::scenario::ScenarioError;

/// How an evaluated episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum EvalOutcome {
    Goal,
    Collision,
    Timeout,
    /// The planner found no global path on the static map.
    NoPath,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeResult {
    pub seed: u64,
    pub outcome: EvalOutcome,
    pub steps: u32,
    pub time_s: f32,
    pub path_m: f32,
    pub min_clearance_m: f32,
    /// Mean magnitude of the linear jerk, m/s^3.
    pub jerk: f32,
    /// Planning time of every step, ms.
    #[serde(skip)]
    pub plan_ms: Vec<f32>,
}

/// The figures of a run, as `launch bench` prints and writes them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub planner: String,
    pub episodes: usize,
    pub collisions: usize,
    pub successes: usize,
    pub timeouts: usize,
    pub no_path: usize,
    /// Over successful episodes; NaN (null in JSON) with none.
    pub avg_time_s: f32,
    pub avg_path_m: f32,
    /// Mean over driven episodes (all but those without a path) of each
    /// episode's smallest clearance.
    pub min_clearance_m: f32,
    /// The smallest clearance of any driven episode.
    pub worst_clearance_m: f32,
    /// Mean over driven episodes of the mean linear jerk, m/s^3.
    pub jerk: f32,
    pub plan_ms_mean: f32,
    pub plan_ms_p99: f32,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("planner {planner}, seed {seed}, step {step}: {source}")]
    Step {
        planner: String,
        seed: u64,
        step: u32,
        source: sim_proc::env::StepError,
    },
}

/// Runs the evaluation episode of `seed` with `planner`.
pub fn run_episode(
    cfg: &ScenarioConfig,
    seed: u64,
    planner: &mut dyn Planner,
    map_resolution: f32,
) -> Result<EpisodeResult, EvalError> {
    run_episode_recorded(cfg, seed, planner, map_resolution, false).map(|(r, _)| r)
}

/// [`run_episode`], and with `record` its [`Recording`]: every step with
/// what the planner considered (`plan_explained`, so planning times
/// include building the candidate list).
pub fn run_episode_recorded(
    cfg: &ScenarioConfig,
    seed: u64,
    planner: &mut dyn Planner,
    map_resolution: f32,
    record: bool,
) -> Result<(EpisodeResult, Option<Recording>), EvalError> {
    let mut env = Env::eval(cfg.clone(), seed)?;
    let s = env.scenario();
    let start = EpisodeStart {
        map: s.map_grid(map_resolution),
        start: s.start,
        goal: s.goal,
    };
    let mut result = EpisodeResult::no_path(seed, env.metrics().start_clearance_m);
    let reset = planner.reset(&start);
    let obs = env.observation();
    let mut recording = record.then(|| Recording {
        info: EpisodeInfo {
            source: "bench".into(),
            ..EpisodeInfo::new(
                cfg,
                env.scenario(),
                planner.name(),
                planner.route(),
                &obs.scan,
                seed,
                "eval",
            )
        },
        steps: Vec::new(),
        result: ResultRecord::new(&result, 0.0),
    });
    match reset {
        Ok(()) => {}
        Err(PlanError::Path(_)) => {
            if let Some(rec) = recording.as_mut() {
                rec.steps
                    .push(step_record(&env, &obs, &Deliberation::default(), 0.0));
            }
            return Ok((result, recording));
        }
    }
    let mut deliberation = Deliberation::default();
    while !env.outcome().is_terminal() {
        let obs = env.observation();
        let t0 = Instant::now();
        let cmd = if record {
            planner.plan_explained(&obs, &mut deliberation)
        } else {
            planner.plan(&obs)
        };
        let ms = t0.elapsed().as_secs_f32() * 1e3;
        result.plan_ms.push(ms);
        let step = recording
            .as_ref()
            .map(|_| step_record(&env, &obs, &deliberation, ms));
        let out = env.step(cmd).map_err(|source| EvalError::Step {
            planner: planner.name().to_string(),
            seed,
            step: env.step_count(),
            source,
        })?;
        if let (Some(rec), Some(mut step)) = (recording.as_mut(), step) {
            step.cmd = Some(Twist::new(q(cmd.v), q(cmd.w)));
            step.reward = q(out.reward);
            if rec.info.rollout_step_s == 0.0 {
                rec.info.rollout_step_s = deliberation.step_s;
            }
            rec.steps.push(step);
        }
    }
    let result = EpisodeResult::driven(seed, env.metrics(), result.plan_ms);
    if let Some(rec) = recording.as_mut() {
        // The final state, without a command.
        let obs = env.observation();
        rec.steps
            .push(step_record(&env, &obs, &Deliberation::default(), 0.0));
        rec.result = ResultRecord::new(&result, env.metrics().return_);
    }
    Ok((result, recording))
}

/// A step of the recording: the robot as observed, every pedestrian (and
/// whether the robot saw it), and what the planner considered.
pub fn step_record(env: &Env, obs: &Observation, d: &Deliberation, plan_ms: f32) -> StepRecord {
    let seen = obs.pedestrians();
    let pedestrians = env
        .crowd()
        .pedestrians
        .iter()
        .map(|p| PedestrianRecord {
            x: p.position.x,
            y: p.position.y,
            r: p.radius,
            seen: seen.iter().any(|s| s.position == p.position),
        })
        .collect();
    StepRecord::new(
        obs.step,
        obs.step as f32 * env.config().episode.dt,
        obs.pose,
        obs.velocity,
        pedestrians,
        obs.scan.ranges(),
        d,
        plan_ms,
    )
}

impl EpisodeResult {
    /// The result of a driven episode from the simulator's metrics and
    /// the planner's times (the graph's `launch bench` joins the two from
    /// different processes).
    pub fn driven(seed: u64, m: &EpisodeMetrics, plan_ms: Vec<f32>) -> Self {
        Self {
            seed,
            outcome: match m.outcome {
                Outcome::Goal => EvalOutcome::Goal,
                Outcome::Collision => EvalOutcome::Collision,
                Outcome::Timeout | Outcome::Running => EvalOutcome::Timeout,
            },
            steps: m.steps,
            time_s: m.time_s,
            path_m: m.path_length_m,
            min_clearance_m: m.min_clearance_m,
            jerk: m.jerk,
            plan_ms,
        }
    }

    /// The result of an episode of the process graph: the simulator's
    /// summary and the actor's planning times. `None` for a summary of no
    /// known outcome.
    pub fn from_graph(
        seed: u64,
        s: &common::graph::EpisodeSummary,
        no_path: bool,
        plan_ms: Vec<f32>,
    ) -> Option<Self> {
        if no_path {
            return Some(Self::no_path(seed, s.start_clearance_m));
        }
        let m = EpisodeMetrics {
            episode: s.episode,
            outcome: Outcome::from_code(s.outcome)?,
            steps: s.steps,
            time_s: s.time_s,
            path_length_m: s.path_m,
            min_clearance_m: s.min_clearance_m,
            clamped_commands: s.clamped_commands,
            return_: s.return_,
            start_clearance_m: s.start_clearance_m,
            eval_seed: Some(seed),
            jerk: s.jerk,
            pedestrian_collision: s.pedestrian_collision == 1,
            passive_collision: s.passive_collision == 1,
            min_pedestrian_gap_m: s.min_pedestrian_gap_m,
            intimate_steps: s.intimate_steps,
        };
        Some(Self::driven(seed, &m, plan_ms))
    }

    /// An episode whose planner found no global path: not driven.
    pub fn no_path(seed: u64, min_clearance_m: f32) -> Self {
        Self {
            seed,
            outcome: EvalOutcome::NoPath,
            steps: 0,
            time_s: 0.0,
            path_m: 0.0,
            min_clearance_m,
            jerk: 0.0,
            plan_ms: Vec::new(),
        }
    }
}

/// Runs every seed; `progress` is called after each episode.
pub fn evaluate(
    cfg: &ScenarioConfig,
    seeds: &[u64],
    planner: &mut dyn Planner,
    map_resolution: f32,
    progress: impl FnMut(&EpisodeResult),
) -> Result<(Summary, Vec<EpisodeResult>), EvalError> {
    let mut progress = progress;
    evaluate_recorded(cfg, seeds, planner, map_resolution, false, |r, _| {
        progress(r)
    })
}

/// [`evaluate`], handing each episode's recording (with `record`) to
/// `episode` along with its result.
pub fn evaluate_recorded(
    cfg: &ScenarioConfig,
    seeds: &[u64],
    planner: &mut dyn Planner,
    map_resolution: f32,
    record: bool,
    mut episode: impl FnMut(&EpisodeResult, Option<Recording>),
) -> Result<(Summary, Vec<EpisodeResult>), EvalError> {
    let mut results = Vec::with_capacity(seeds.len());
    for &seed in seeds {
        let (r, rec) = run_episode_recorded(cfg, seed, planner, map_resolution, record)?;
        episode(&r, rec);
        results.push(r);
    }
    Ok((summarize(&cfg.name, planner.name(), &results), results))
}

pub fn summarize(scenario: &str, planner: &str, results: &[EpisodeResult]) -> Summary {
    let count = |o| results.iter().filter(|r| r.outcome == o).count();
    let goals: Vec<&EpisodeResult> = results
        .iter()
        .filter(|r| r.outcome == EvalOutcome::Goal)
        .collect();
    let driven = || results.iter().filter(|r| r.outcome != EvalOutcome::NoPath);
    let mean = |xs: &mut dyn Iterator<Item = f32>| {
        let (s, n) = xs.fold((0.0f64, 0usize), |(s, n), x| (s + x as f64, n + 1));
        if n == 0 {
            f32::NAN
        } else {
            (s / n as f64) as f32
        }
    };
    let mut times: Vec<f32> = results
        .iter()
        .flat_map(|r| r.plan_ms.iter().copied())
        .collect();
    times.sort_by(f32::total_cmp);
    let p99 = if times.is_empty() {
        f32::NAN
    } else {
        times[((times.len() as f64 * 0.99).ceil() as usize).clamp(1, times.len()) - 1]
    };
    Summary {
        scenario: scenario.to_string(),
        planner: planner.to_string(),
        episodes: results.len(),
        collisions: count(EvalOutcome::Collision),
        successes: count(EvalOutcome::Goal),
        timeouts: count(EvalOutcome::Timeout),
        no_path: count(EvalOutcome::NoPath),
        avg_time_s: mean(&mut goals.iter().map(|r| r.time_s)),
        avg_path_m: mean(&mut goals.iter().map(|r| r.path_m)),
        min_clearance_m: mean(&mut driven().map(|r| r.min_clearance_m)),
        worst_clearance_m: driven()
            .map(|r| r.min_clearance_m)
            .fold(f32::INFINITY, f32::min),
        jerk: mean(&mut driven().map(|r| r.jerk)),
        plan_ms_mean: mean(&mut times.iter().copied()),
        plan_ms_p99: p99,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gap::GapFollower;

    #[test]
    fn same_seeds_same_results() {
        let cfg = ScenarioConfig::room_10x15();
        let mut a = GapFollower::new(&cfg.robot);
        let mut b = GapFollower::new(&cfg.robot);
        let (sa, ra) = evaluate(&cfg, &[1, 2, 3], &mut a, 0.1, |_| {}).unwrap();
        let (sb, rb) = evaluate(&cfg, &[1, 2, 3], &mut b, 0.1, |_| {}).unwrap();
        let strip = |r: &[EpisodeResult]| {
            r.iter()
                .map(|e| (e.seed, e.outcome, e.steps, e.path_m.to_bits()))
                .collect::<Vec<_>>()
        };
        assert_eq!(strip(&ra), strip(&rb));
        assert_eq!(sa.successes + sa.collisions + sa.timeouts + sa.no_path, 3);
        assert_eq!((sa.successes, sa.collisions), (sb.successes, sb.collisions));
    }

    #[test]
    fn summary_counts_and_averages_over_successes() {
        let r = |outcome, time_s, path_m, clr| EpisodeResult {
            seed: 0,
            outcome,
            steps: 10,
            time_s,
            path_m,
            min_clearance_m: clr,
            jerk: 1.0,
            // No planning without a path.
            plan_ms: if outcome == EvalOutcome::NoPath {
                vec![]
            } else {
                vec![1.0; 99].into_iter().chain([5.0]).collect()
            },
        };
        let s = summarize(
            "x",
            "p",
            &[
                r(EvalOutcome::Goal, 10.0, 12.0, 0.2),
                r(EvalOutcome::Goal, 20.0, 14.0, 0.4),
                r(EvalOutcome::Collision, 3.0, 2.0, -0.1),
                r(EvalOutcome::Timeout, 30.0, 9.0, 0.5),
                r(EvalOutcome::NoPath, 0.0, 0.0, 9.0),
            ],
        );
        assert_eq!(s.no_path, 1);
        assert_eq!((s.successes, s.collisions, s.timeouts), (2, 1, 1));
        assert_eq!((s.avg_time_s, s.avg_path_m), (15.0, 13.0));
        assert_eq!(s.worst_clearance_m, -0.1);
        assert!((s.min_clearance_m - 0.25).abs() < 1e-6);
        // 400 samples, 4 of them 5 ms: the 99th percentile is the 396th.
        assert_eq!(s.plan_ms_p99, 1.0);
        assert!((s.plan_ms_mean - 1.04).abs() < 1e-4);
    }
}
