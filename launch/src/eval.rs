//! The evaluation harness: N episodes of a scenario with a planner, in one
//! process, deterministic by seed.

use common::config::ScenarioConfig;
use common::graph::Outcome;
use serde::Serialize;
use std::time::Instant;

use common::graph::Observation;
use common::kinematics::Twist;
use planner_proc::record::{EpisodeInfo, PedestrianRecord, Recording, ResultRecord, StepRecord, q};
use planner_proc::{Deliberation, EpisodeStart, PlanError, Planner};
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
    /// The collision was with a pedestrian.
    pub pedestrian_collision: bool,
    /// The collision came with the robot at rest (a pedestrian walked
    /// into it).
    pub passive_collision: bool,
    /// Smallest surface gap to a pedestrian, m.
    pub min_pedestrian_gap_m: f32,
    /// Steps within [`sim_proc::env::INTIMATE_GAP`] of a pedestrian.
    pub intimate_steps: u32,
    /// Steps on which a fused planner chose its learned candidate, and
    /// steps on which it had the choice (0 for other planners).
    pub learned_steps: u32,
    pub fused_steps: u32,
    /// Planning time of every step, ms.
    #[serde(skip)]
    pub plan_ms: Vec<f32>,
}

/// A row's name in the benchmark: the planner's, and beside it what the
/// row ran with where the table says so (`td3-dwa` with `tracked`
/// pedestrians, `clairvoyant` as the `bound`). JSON and CSV write it as
/// one string, `td3-dwa (tracked)`; a table's heading is
/// [`Label::heading`], `TD3-DWA (tracked)`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Label {
    pub planner: String,
    pub note: Option<String>,
}

impl Label {
    /// A row of `planner` with `note` beside it.
    pub fn noted(planner: impl Into<String>, note: impl Into<String>) -> Self {
        Self {
            planner: planner.into(),
            note: Some(note.into()),
        }
    }

    /// The row's name in a table: the planner's in capitals, the note as
    /// it is.
    pub fn heading(&self) -> String {
        let name = self.planner.to_uppercase();
        match &self.note {
            Some(n) => format!("{name} ({n})"),
            None => name,
        }
    }
}

impl From<&str> for Label {
    fn from(planner: &str) -> Self {
        Self {
            planner: planner.into(),
            note: None,
        }
    }
}

impl std::fmt::Display for Label {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.note {
            Some(n) => write!(f, "{} ({n})", self.planner),
            None => f.write_str(&self.planner),
        }
    }
}

impl Serialize for Label {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// The figures of a run, as `launch bench` prints and writes them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub planner: Label,
    pub episodes: usize,
    pub collisions: usize,
    /// 95% Wilson interval of the collision rate.
    pub collision_ci: [f64; 2],
    /// Collisions with the robot moving, and passive ones: at rest
    /// (slower than [`sim_proc::env::AT_REST`]) for at least
    /// [`sim_proc::env::PASSIVE_REST_S`] before the contact.
    pub collisions_active: usize,
    pub collisions_passive: usize,
    /// Collisions with a pedestrian, and with walls and obstacles.
    pub collisions_pedestrian: usize,
    pub collisions_static: usize,
    /// Collisions per minute of driven time (every driven episode's time
    /// summed).
    pub collisions_per_min: f32,
    /// This row is the clairvoyant bound, not a planner.
    pub bound: bool,
    /// For a bound of limited foresight (`launch bench --foresight`): the
    /// seconds of the crowd's true future it knows; `None` for the others.
    pub foresight_s: Option<f32>,
    /// Seeds on which this planner avoided a collision that the
    /// clairvoyant bound did not (each shows the bound is not tight
    /// there); `None` without a bound in the table.
    pub beat_bound: Option<usize>,
    pub successes: usize,
    /// 95% Wilson interval of the success rate.
    pub success_ci: [f64; 2],
    pub timeouts: usize,
    pub no_path: usize,
    /// Over this planner's successful episodes; NaN (null in JSON) with
    /// none.
    pub avg_time_s: f32,
    pub avg_path_m: f32,
    /// The seeds on which every planner of the table (the bound aside)
    /// reached the goal, and the averages over those alone: the same
    /// episodes for every row.
    pub common_seeds: usize,
    pub avg_time_common_s: f32,
    pub avg_path_common_m: f32,
    /// Mean over driven episodes (all but those without a path) of each
    /// episode's smallest clearance.
    pub min_clearance_m: f32,
    /// The smallest clearance of any driven episode.
    pub worst_clearance_m: f32,
    /// Mean over driven episodes of the mean linear jerk, m/s^3.
    pub jerk: f32,
    /// Share of each driven episode's time spent within
    /// [`sim_proc::env::INTIMATE_GAP`] of a pedestrian, averaged over the
    /// episodes (an episode cut short by a collision counts once, as
    /// every other).
    pub intimate_share: f32,
    /// Mean over driven episodes with pedestrians of each one's smallest
    /// surface gap to a pedestrian, m.
    pub min_pedestrian_gap_m: f32,
    /// For a fused planner, the share of its steps on which the learned
    /// candidate was chosen; NaN (null) for the others.
    pub learned_share: f32,
    pub plan_ms_mean: f32,
    pub plan_ms_p99: f32,
    /// Episodes that ran at the same time as the planning times were
    /// measured (`launch bench --jobs`, or the graph's actors): with more
    /// than one, the planners shared the machine.
    pub plan_jobs: usize,
    /// Against each baseline planner (`launch bench --against`, DWA by
    /// default) on the same seeds, for the other planners, when the
    /// baseline ran too.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub vs: Vec<Paired>,
}

/// Two planners on the same seeds: the seeds where only one of them had
/// a collision (a success), and the exact McNemar test's p-value for
/// them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Paired {
    pub against: planner_proc::PlannerName,
    pub collisions_only_this: usize,
    pub collisions_only_other: usize,
    pub collision_p: f64,
    pub successes_only_this: usize,
    pub successes_only_other: usize,
    pub success_p: f64,
    /// The same p-values adjusted by Holm's method over the family of
    /// every test of the table (each planner against each baseline, on
    /// collisions and on successes); the raw ones where not adjusted.
    pub collision_p_holm: f64,
    pub success_p_holm: f64,
}

/// `this` against `other` (`against` names it), seed by seed; `None`
/// unless both ran the same seeds in the same order.
pub fn paired(
    this: &[EpisodeResult],
    other: &[EpisodeResult],
    against: planner_proc::PlannerName,
) -> Option<Paired> {
    if this.len() != other.len() || this.iter().zip(other).any(|(a, b)| a.seed != b.seed) {
        return None;
    }
    let only = |mine: &[EpisodeResult], theirs: &[EpisodeResult], o: EvalOutcome| {
        mine.iter()
            .zip(theirs)
            .filter(|(a, b)| a.outcome == o && b.outcome != o)
            .count()
    };
    let (c1, c2) = (
        only(this, other, EvalOutcome::Collision),
        only(other, this, EvalOutcome::Collision),
    );
    let (s1, s2) = (
        only(this, other, EvalOutcome::Goal),
        only(other, this, EvalOutcome::Goal),
    );
    let (collision_p, success_p) = (
        common::stats::mcnemar_exact(c1, c2),
        common::stats::mcnemar_exact(s1, s2),
    );
    Some(Paired {
        against,
        collisions_only_this: c1,
        collisions_only_other: c2,
        collision_p,
        successes_only_this: s1,
        successes_only_other: s2,
        success_p,
        collision_p_holm: collision_p,
        success_p_holm: success_p,
    })
}

/// Set by an embedding (the Python package, on Ctrl-C) to stop every
/// running [`evaluate_parallel`] at its threads' next episode: it then
/// returns [`EvalError::Interrupted`]. The embedding clears it again.
pub static INTERRUPT: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("interrupted")]
    Interrupted,
    #[error("planner {planner}, seed {seed}: {source}")]
    Plan {
        planner: String,
        seed: u64,
        source: PlanError,
    },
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

/// What `planner` is told at the start of `env`'s episode: the map, and
/// for the clairvoyant bound the crowd replayed past the episode's last
/// step by a horizon (none where the crowd sees the robot).
pub fn episode_start(
    cfg: &ScenarioConfig,
    env: &Env,
    planner: &dyn Planner,
    map_resolution: f32,
) -> EpisodeStart {
    let map = env.scenario().episode_map();
    let mut start = EpisodeStart::new(&map, map_resolution);
    if planner.wants_future() {
        let dt = cfg.episode.dt;
        let beyond = (planner_proc::clairvoyant::HORIZON_S / dt).ceil() as u32 + 1;
        start.world = env
            .crowd_future(cfg.episode.max_steps + beyond)
            .map(|crowd| {
                std::sync::Arc::new(common::future::WorldFuture {
                    map,
                    crowd,
                    goal_tolerance: cfg.episode.goal_tolerance,
                })
            });
    }
    start
}

/// Runs the evaluation episode of `seed` with `planner`, and with
/// `record` returns its [`Recording`] too: every step with what the
/// planner considered (`plan_explained`, so planning times include
/// building the candidate list).
pub fn run_episode(
    cfg: &ScenarioConfig,
    seed: u64,
    planner: &mut dyn Planner,
    map_resolution: f32,
    record: bool,
) -> Result<(EpisodeResult, Option<Recording>), EvalError> {
    let mut env = Env::eval(cfg.clone(), seed)?;
    let map = env.scenario().episode_map();
    let start = episode_start(cfg, &env, &*planner, map_resolution);
    let mut result = EpisodeResult::no_path(seed, env.metrics().start_clearance_m);
    let reset = planner.reset(&start);
    let obs = env.observation();
    let mut recording = record.then(|| Recording {
        info: EpisodeInfo {
            source: "bench".into(),
            ..EpisodeInfo::new(
                cfg,
                &map,
                planner.name(),
                planner.route(),
                &obs.scan,
                seed,
                common::graph::SlotMode::Eval,
            )
        },
        steps: Vec::new(),
        result: result_record(&result, 0.0),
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
        Err(source @ PlanError::NoFuture) => {
            return Err(EvalError::Plan {
                planner: planner.name().to_string(),
                seed,
                source,
            });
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
        if let Some(learned) = planner.learned_chosen() {
            result.fused_steps += 1;
            result.learned_steps += learned as u32;
        }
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
    let result = EpisodeResult::driven(seed, env.metrics(), result.plan_ms)
        .with_choices(result.learned_steps, result.fused_steps);
    if let Some(rec) = recording.as_mut() {
        // The final state, without a command.
        let obs = env.observation();
        rec.steps
            .push(step_record(&env, &obs, &Deliberation::default(), 0.0));
        rec.result = result_record(&result, env.metrics().return_);
    }
    Ok((result, recording))
}

/// The result a recording carries, from the harness's result and the
/// episode's return.
pub fn result_record(r: &EpisodeResult, return_: f32) -> ResultRecord {
    ResultRecord {
        outcome: serde_json::to_value(r.outcome)
            .ok()
            .and_then(|v| v.as_str().map(String::from))
            .unwrap_or_default(),
        steps: r.steps,
        time_s: q(r.time_s),
        path_m: q(r.path_m),
        min_clearance_m: q(r.min_clearance_m),
        jerk: q(r.jerk),
        return_: q(return_),
    }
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
            pedestrian_collision: m.pedestrian_collision,
            passive_collision: m.passive_collision,
            min_pedestrian_gap_m: m.min_pedestrian_gap_m,
            intimate_steps: m.intimate_steps,
            learned_steps: 0,
            fused_steps: 0,
            plan_ms,
        }
    }

    /// The same, with the counts of a fused planner's choices.
    pub fn with_choices(self, learned_steps: u32, fused_steps: u32) -> Self {
        Self {
            learned_steps,
            fused_steps,
            ..self
        }
    }

    /// The result of an episode of the process graph: the simulator's
    /// summary and the actor's planning times. `None` for a summary of no
    /// known outcome.
    pub fn from_graph(
        seed: u64,
        s: &common::graph::EpisodeSummary,
        plan: &common::graph::PlanHeader,
        plan_ms: Vec<f32>,
    ) -> Option<Self> {
        if plan.no_path == 1 {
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
        Some(Self::driven(seed, &m, plan_ms).with_choices(plan.learned_steps, plan.fused_steps))
    }

    /// The same with another outcome (for tests).
    #[cfg(test)]
    fn with_outcome(self, outcome: EvalOutcome) -> Self {
        Self { outcome, ..self }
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
            pedestrian_collision: false,
            passive_collision: false,
            min_pedestrian_gap_m: f32::INFINITY,
            intimate_steps: 0,
            learned_steps: 0,
            fused_steps: 0,
            plan_ms: Vec::new(),
        }
    }
}

/// Runs every seed in turn; `episode` is called after each with its
/// result, and with `record` its recording.
pub fn evaluate(
    cfg: &ScenarioConfig,
    seeds: &[u64],
    planner: &mut dyn Planner,
    map_resolution: f32,
    record: bool,
    mut episode: impl FnMut(&EpisodeResult, Option<Recording>),
) -> Result<(Summary, Vec<EpisodeResult>), EvalError> {
    let mut results = Vec::with_capacity(seeds.len());
    for &seed in seeds {
        let (r, rec) = run_episode(cfg, seed, planner, map_resolution, record)?;
        episode(&r, rec);
        results.push(r);
    }
    Ok((summarize(&cfg.name, planner.name(), &results), results))
}

/// Episodes to run on several threads: `runs` planners, each over every
/// one of `seeds` in `cfg`.
#[derive(Debug, Clone, Copy)]
pub struct Batch<'a> {
    pub cfg: &'a ScenarioConfig,
    pub seeds: &'a [u64],
    pub runs: usize,
    pub map_resolution: f32,
    /// Each episode's [`Recording`] too.
    pub record: bool,
    /// Threads, each driving one episode at a time (at most one per
    /// episode; at least one).
    pub jobs: usize,
}

impl Batch<'_> {
    /// The threads that will run: `jobs`, but no more than the episodes.
    pub fn threads(&self) -> usize {
        self.jobs.clamp(1, (self.runs * self.seeds.len()).max(1))
    }
}

/// The default number of jobs: the CPUs this process may use.
pub fn available_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Runs every episode of `batch` on [`Batch::threads`] threads and
/// returns, per run, its results in the order of the seeds.
///
/// Each thread makes its own planner for a run (`make(run)`) the first
/// time it takes one of that run's episodes, and resets it before every
/// episode, as one thread does: an episode's result depends on its seed
/// and its planner's settings only, never on the job count or on which
/// thread ran it. The episodes are handed out run by run, in seed order.
/// `episode(run, result, recording)` is called on this thread as each
/// episode ends (in the order they end); the first error, of `make`, an
/// episode or `episode`, stops the threads and is returned.
pub fn evaluate_parallel<E>(
    batch: &Batch,
    make: impl Fn(usize) -> Result<Box<dyn Planner>, E> + Sync,
    mut episode: impl FnMut(usize, &EpisodeResult, Option<Recording>) -> Result<(), E>,
) -> Result<Vec<Vec<EpisodeResult>>, E>
where
    E: From<EvalError> + Send,
{
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    let n = batch.seeds.len();
    let tasks = batch.runs * n;
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let mut out: Vec<Vec<Option<EpisodeResult>>> = vec![vec![None; n]; batch.runs];
    let mut failed: Option<(usize, E)> = None;
    type Report<E> = (usize, Result<(EpisodeResult, Option<Recording>), E>);
    let (tx, rx) = std::sync::mpsc::channel::<Report<E>>();
    std::thread::scope(|s| {
        for _ in 0..batch.threads() {
            let tx = tx.clone();
            let (next, stop, make) = (&next, &stop, &make);
            s.spawn(move || {
                let mut planners: Vec<Option<Box<dyn Planner>>> =
                    (0..batch.runs).map(|_| None).collect();
                while !stop.load(Ordering::Relaxed) && !INTERRUPT.load(Ordering::Relaxed) {
                    let t = next.fetch_add(1, Ordering::Relaxed);
                    if t >= tasks {
                        break;
                    }
                    let (run, i) = (t / n, t % n);
                    let result = (|| {
                        let planner = match &mut planners[run] {
                            Some(p) => p,
                            slot => slot.insert(make(run)?),
                        };
                        Ok(run_episode(
                            batch.cfg,
                            batch.seeds[i],
                            planner.as_mut(),
                            batch.map_resolution,
                            batch.record,
                        )?)
                    })();
                    if tx.send((t, result)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        // Ends when every thread has ended.
        for (t, result) in rx {
            let (run, i) = (t / n, t % n);
            let outcome = result.and_then(|(r, rec)| {
                if failed.is_none() {
                    episode(run, &r, rec)?;
                }
                out[run][i] = Some(r);
                Ok(())
            });
            if let Err(e) = outcome {
                stop.store(true, Ordering::Relaxed);
                // The earliest episode's error, whichever thread saw it first.
                if failed.as_ref().is_none_or(|(k, _)| t < *k) {
                    failed = Some((t, e));
                }
            }
        }
    });
    if let Some((_, e)) = failed {
        return Err(e);
    }
    out.into_iter()
        .map(|run| {
            run.into_iter()
                .map(|r| r.ok_or_else(|| EvalError::Interrupted.into()))
                .collect()
        })
        .collect()
}

impl Summary {
    /// A bound (the full one or one of limited foresight), not a planner.
    pub fn is_reference(&self) -> bool {
        self.bound || self.foresight_s.is_some()
    }
}

pub fn summarize(scenario: &str, planner: impl Into<Label>, results: &[EpisodeResult]) -> Summary {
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
    let p99 = common::stats::nearest_rank(&times, 0.99).unwrap_or(f32::NAN);
    let collided = || {
        results
            .iter()
            .filter(|r| r.outcome == EvalOutcome::Collision)
    };
    let (collisions, successes) = (count(EvalOutcome::Collision), count(EvalOutcome::Goal));
    let ci = |k| {
        let (lo, hi) = common::stats::wilson(k, results.len());
        [lo, hi]
    };
    let driven_s: f64 = driven().map(|r| r.time_s as f64).sum();
    let fused: u64 = results.iter().map(|r| r.fused_steps as u64).sum();
    let learned: u64 = results.iter().map(|r| r.learned_steps as u64).sum();
    let share = |a: u64, b: u64| {
        if b == 0 {
            f32::NAN
        } else {
            (a as f64 / b as f64) as f32
        }
    };
    Summary {
        scenario: scenario.to_string(),
        planner: planner.into(),
        episodes: results.len(),
        collisions,
        collision_ci: ci(collisions),
        collisions_active: collided().filter(|r| !r.passive_collision).count(),
        collisions_passive: collided().filter(|r| r.passive_collision).count(),
        collisions_pedestrian: collided().filter(|r| r.pedestrian_collision).count(),
        collisions_static: collided().filter(|r| !r.pedestrian_collision).count(),
        collisions_per_min: if driven_s > 0.0 {
            (collisions as f64 * 60.0 / driven_s) as f32
        } else {
            f32::NAN
        },
        bound: false,
        foresight_s: None,
        beat_bound: None,
        successes,
        success_ci: ci(successes),
        timeouts: count(EvalOutcome::Timeout),
        no_path: count(EvalOutcome::NoPath),
        avg_time_s: mean(&mut goals.iter().map(|r| r.time_s)),
        avg_path_m: mean(&mut goals.iter().map(|r| r.path_m)),
        common_seeds: goals.len(),
        avg_time_common_s: mean(&mut goals.iter().map(|r| r.time_s)),
        avg_path_common_m: mean(&mut goals.iter().map(|r| r.path_m)),
        min_clearance_m: mean(&mut driven().map(|r| r.min_clearance_m)),
        worst_clearance_m: driven()
            .map(|r| r.min_clearance_m)
            .fold(f32::INFINITY, f32::min),
        jerk: mean(&mut driven().map(|r| r.jerk)),
        intimate_share: mean(
            &mut driven()
                .filter(|r| r.steps > 0)
                .map(|r| r.intimate_steps as f32 / r.steps as f32),
        ),
        min_pedestrian_gap_m: mean(
            &mut driven()
                .map(|r| r.min_pedestrian_gap_m)
                .filter(|g| g.is_finite()),
        ),
        learned_share: share(learned, fused),
        plan_ms_mean: mean(&mut times.iter().copied()),
        plan_ms_p99: p99,
        plan_jobs: 1,
        vs: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::planner_config::PlannerConfig;
    use planner_proc::dwa::Dwa;
    use planner_proc::gap::GapFollower;
    use planner_proc::record::Recording;
    use sim_proc::env::Env;
    use std::collections::BTreeMap;

    /// A batch of `runs` gap followers over `seeds` on `jobs` threads.
    fn gap_batch(
        cfg: &ScenarioConfig,
        seeds: &[u64],
        jobs: usize,
        mut episode: impl FnMut(usize, &EpisodeResult) -> anyhow::Result<()>,
    ) -> anyhow::Result<Vec<Vec<EpisodeResult>>> {
        let batch = Batch {
            cfg,
            seeds,
            runs: 2,
            map_resolution: 0.1,
            record: false,
            jobs,
        };
        evaluate_parallel(
            &batch,
            |_| -> anyhow::Result<Box<dyn Planner>> { Ok(Box::new(GapFollower::new(&cfg.robot))) },
            |run, r, _| episode(run, r),
        )
    }

    #[test]
    fn a_label_is_one_string_in_json_and_a_heading_in_a_table() {
        let noted = Label::noted("td3-dwa", "tracked");
        assert_eq!(
            serde_json::to_string(&noted).unwrap(),
            "\"td3-dwa (tracked)\""
        );
        assert_eq!(noted.heading(), "TD3-DWA (tracked)");
        let plain = Label::from("dqn-dwa");
        assert_eq!(
            (plain.to_string(), plain.heading()),
            ("dqn-dwa".into(), "DQN-DWA".into())
        );
    }

    #[test]
    fn episodes_on_several_threads_are_the_one_threads() {
        let cfg = ScenarioConfig::room_10x15();
        let seeds = [3, 1, 4, 1, 5];
        let mut seen = Vec::new();
        let one = gap_batch(&cfg, &seeds, 1, |run, r| {
            seen.push((run, r.seed));
            Ok(())
        })
        .unwrap();
        // One thread: run by run, in seed order.
        let order: Vec<(usize, u64)> = [0, 1]
            .into_iter()
            .flat_map(|run| seeds.map(|s| (run, s)))
            .collect();
        assert_eq!(seen, order);
        let mut count = 0;
        let four = gap_batch(&cfg, &seeds, 4, |_, _| {
            count += 1;
            Ok(())
        })
        .unwrap();
        assert_eq!(count, 10);
        let strip = |r: &[EpisodeResult]| {
            r.iter()
                .map(|e| {
                    (
                        e.seed,
                        e.outcome,
                        e.steps,
                        e.path_m.to_bits(),
                        e.jerk.to_bits(),
                    )
                })
                .collect::<Vec<_>>()
        };
        for (a, b) in one.iter().zip(&four) {
            assert_eq!(a.len(), seeds.len());
            assert_eq!(strip(a), strip(b));
        }
        assert_eq!(
            Batch {
                cfg: &cfg,
                seeds: &seeds,
                runs: 2,
                map_resolution: 0.1,
                record: false,
                jobs: 64
            }
            .threads(),
            10
        );
    }

    #[test]
    fn the_first_error_stops_the_batch() {
        let cfg = ScenarioConfig::room_10x15();
        let seeds = [1, 2, 3, 4, 5, 6];
        let mut calls = 0;
        let e = gap_batch(&cfg, &seeds, 2, |_, r| {
            calls += 1;
            anyhow::ensure!(calls < 3, "stop at seed {}", r.seed);
            Ok(())
        })
        .unwrap_err();
        assert!(e.to_string().starts_with("stop at seed"), "{e}");
        // No episode is handed on after the error.
        assert_eq!(calls, 3);
        // A planner that cannot be made is an error too.
        let batch = Batch {
            cfg: &cfg,
            seeds: &seeds,
            runs: 3,
            map_resolution: 0.1,
            record: false,
            jobs: 3,
        };
        let e = evaluate_parallel(
            &batch,
            |run| -> anyhow::Result<Box<dyn Planner>> {
                anyhow::ensure!(run != 1, "no planner for run {run}");
                Ok(Box::new(GapFollower::new(&cfg.robot)))
            },
            |_, _, _| Ok(()),
        )
        .unwrap_err();
        assert_eq!(e.to_string(), "no planner for run 1");
    }

    #[test]
    fn same_seeds_same_results() {
        let cfg = ScenarioConfig::room_10x15();
        let mut a = GapFollower::new(&cfg.robot);
        let mut b = GapFollower::new(&cfg.robot);
        let (sa, ra) = evaluate(&cfg, &[1, 2, 3], &mut a, 0.1, false, |_, _| {}).unwrap();
        let (sb, rb) = evaluate(&cfg, &[1, 2, 3], &mut b, 0.1, false, |_, _| {}).unwrap();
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
    fn paired_counts_the_discordant_seeds() {
        let r = |seed, outcome| {
            EpisodeResult {
                seed,
                ..EpisodeResult::no_path(seed, 1.0)
            }
            .with_outcome(outcome)
        };
        use EvalOutcome::*;
        let a = [r(1, Goal), r(2, Collision), r(3, Collision), r(4, Timeout)];
        let b = [r(1, Collision), r(2, Collision), r(3, Goal), r(4, Goal)];
        let p = paired(&a, &b, planner_proc::PlannerName::Dwa).unwrap();
        assert_eq!((p.collisions_only_this, p.collisions_only_other), (1, 1));
        assert_eq!((p.successes_only_this, p.successes_only_other), (1, 2));
        assert_eq!(p.collision_p, 1.0);
        // Different seeds cannot be paired.
        assert!(paired(&a[..3], &b, planner_proc::PlannerName::Dwa).is_none());
        let mut c = b.clone();
        c[0].seed = 9;
        assert!(paired(&a, &c, planner_proc::PlannerName::Dwa).is_none());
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
            pedestrian_collision: outcome == EvalOutcome::Collision,
            passive_collision: false,
            min_pedestrian_gap_m: 0.5,
            intimate_steps: 2,
            learned_steps: 0,
            fused_steps: 0,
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
        assert_eq!(
            (
                s.collisions_active,
                s.collisions_passive,
                s.collisions_pedestrian
            ),
            (1, 0, 1)
        );
        let (lo, hi) = common::stats::wilson(1, 5);
        assert_eq!(s.collision_ci, [lo, hi]);
        // 2 of 10 steps near a pedestrian in each driven episode.
        assert!((s.intimate_share - 0.2).abs() < 1e-6);
        assert!((s.min_pedestrian_gap_m - 0.5).abs() < 1e-6);
        assert!(s.learned_share.is_nan());
        assert_eq!((s.avg_time_s, s.avg_path_m), (15.0, 13.0));
        assert_eq!(s.worst_clearance_m, -0.1);
        assert!((s.min_clearance_m - 0.25).abs() < 1e-6);
        // 400 samples, 4 of them 5 ms: the 99th percentile is the 396th.
        assert_eq!(s.plan_ms_p99, 1.0);
        assert!((s.plan_ms_mean - 1.04).abs() < 1e-4);
    }

    // Recordings: written and read back.

    fn recorded(max_steps: u32) -> (EpisodeResult, Recording) {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.episode.max_steps = max_steps;
        let mut dwa = Dwa::new(&cfg.robot, cfg.episode.dt, &PlannerConfig::default());
        let (r, rec) = run_episode(&cfg, 3, &mut dwa, 0.1, true).unwrap();
        (r, rec.unwrap())
    }

    /// The MCAP file is the recording's topics and its timeline: what the
    /// live server (`launch view --live`) also serves.
    #[test]
    fn the_file_holds_the_topics_and_the_timeline() {
        use planner_proc::record::topics;
        let (_, rec) = recorded(20);
        let bytes = rec.to_mcap().unwrap();
        let timeline = rec.timeline().unwrap();
        assert!(timeline.windows(2).all(|w| w[0].t_ns <= w[1].t_ns));
        let topics = topics();
        let names: Vec<&str> = topics.iter().map(|t| t.topic).collect();
        assert_eq!(
            names,
            [
                "/episode",
                "/step",
                "/result",
                "/tf",
                "/scan",
                "/scene",
                "/path/global",
                "/path/driven",
                "/predictions"
            ]
        );
        let read: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(read.len(), timeline.len());
        for (m, t) in read.iter().zip(&timeline) {
            let topic = &topics[t.topic];
            assert_eq!(m.channel.topic, topic.topic);
            assert_eq!(m.channel.message_encoding, topic.message_encoding);
            let schema = m.channel.schema.as_ref().unwrap();
            assert_eq!(
                (&schema.name, &schema.encoding, &schema.data[..]),
                (
                    &topic.schema_name,
                    &topic.schema_encoding,
                    &topic.schema[..]
                )
            );
            assert_eq!((m.log_time, &m.data[..]), (t.t_ns, &t.data[..]));
        }
    }

    #[test]
    fn an_episode_reads_back_identical() {
        let (r, rec) = recorded(40);
        // Every step, and the final state.
        assert_eq!(rec.steps.len() as u32, r.steps + 1);
        assert!(rec.steps.last().unwrap().cmd.is_none());
        assert_eq!(rec.result.steps, r.steps);
        assert_eq!(rec.info.planner, "dwa");
        assert!(!rec.info.route.is_empty() && !rec.info.obstacles.is_empty());
        assert!(rec.info.rollout_step_s > 0.0);
        let s = &rec.steps[0];
        assert_eq!(s.ranges.len(), 360);
        assert!(
            s.pedestrians.len() as u32 == ScenarioConfig::room_10x15().pedestrians.count as u32
        );
        let chosen = s.chosen.unwrap() as usize;
        assert!(s.samples.len() > 100 && s.sample_poses > 0);
        // Mostly an admissible sample is chosen (with a cost); with
        // nothing admissible, the escape.
        assert!(
            rec.steps
                .iter()
                .filter_map(|s| Some(s.samples[s.chosen? as usize].2))
                .filter(Option::is_some)
                .count()
                > rec.steps.len() / 2
        );
        assert_eq!(
            s.cmd.map(|c| (c.v, c.w)),
            Some((s.samples[chosen].0, s.samples[chosen].1))
        );
        let bytes = rec.to_mcap().unwrap();
        assert_eq!(&bytes[..8], b"\x89MCAP0\r\n");
        assert_eq!(Recording::from_mcap(&bytes).unwrap(), rec);
        let mut by_topic = BTreeMap::<String, usize>::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            *by_topic.entry(m.channel.topic.clone()).or_default() += m.data.len();
        }
        eprintln!(
            "bytes by topic over {} steps: {by_topic:?}",
            rec.steps.len()
        );
        // Compact: the project's topics under 12 KB a step for 360 beams
        // and 400 samples, Foxglove's under 12 KB more.
        let n = rec.steps.len();
        let ours = by_topic["/episode"] + by_topic["/step"] + by_topic["/result"];
        let theirs: usize = by_topic.values().sum::<usize>() - ours;
        assert!(ours / n < 12_000 && theirs / n < 12_000, "{by_topic:?}");
        assert!(bytes.len() / n < 25_000, "{} bytes", bytes.len());
    }

    #[test]
    fn the_learned_trajectory_is_recorded_and_marked() {
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.episode.max_steps = 10;
        let policy = planner_proc::learned::Policy::constant([0.5, 0.0]);
        let mut p = Dwa::with_policy(
            &cfg.robot,
            cfg.episode.dt,
            &PlannerConfig::default(),
            policy,
        );
        let (_, rec) = run_episode(&cfg, 3, &mut p, 0.1, true).unwrap();
        let rec = rec.unwrap();
        assert_eq!(rec.info.planner, "td3-dwa");
        let s = &rec.steps[1];
        assert_eq!(s.trajectories.len(), 1);
        assert_eq!(s.trajectories[0].kind, "learned");
        assert!(s.trajectories[0].poses.len() > 5);
        let back = Recording::from_mcap(&rec.to_mcap().unwrap()).unwrap();
        assert_eq!(back.steps[1].trajectories, s.trajectories);
    }

    /// A search planner's recording carries the walkers' predicted
    /// futures, in `/step` (read back as written) and on `/predictions`
    /// (a line per future, from the walker); a DWA's has none.
    #[test]
    fn the_predicted_futures_are_recorded_and_drawn() {
        use foxglove::messages::SceneUpdate;
        let cfg = ScenarioConfig::resolve("room-10x15-actors").unwrap();
        let mut cfg = cfg;
        cfg.episode.max_steps = 30;
        let pcfg = PlannerConfig::default();
        let mut p = planner_proc::by_name(
            planner_proc::PlannerName::Search,
            &cfg.robot,
            cfg.episode.dt,
            &pcfg,
            None,
        )
        .unwrap();
        let (_, rec) = run_episode(&cfg, 9000, p.as_mut(), 0.1, true).unwrap();
        let rec = rec.unwrap();
        assert_eq!(rec.info.planner, "search");
        let with: Vec<&StepRecord> = rec
            .steps
            .iter()
            .filter(|s| !s.predictions.is_empty())
            .collect();
        assert!(with.len() > 10, "{} of {}", with.len(), rec.steps.len());
        for s in &with {
            for f in &s.predictions {
                assert!(f.weight >= planner_proc::record::PREDICTION_MIN && f.weight <= 1.0);
                // Now and every 0.2 s to 2 s.
                assert_eq!(f.points.len(), 11);
            }
        }
        let bytes = rec.to_mcap().unwrap();
        assert_eq!(Recording::from_mcap(&bytes).unwrap(), rec);
        let drawn = fox::<SceneUpdate>(&bytes, "/predictions");
        assert_eq!(drawn.len(), rec.steps.len());
        for ((_, _, scene), s) in drawn.iter().zip(&rec.steps) {
            let lines = &scene.entities[0].lines;
            assert_eq!(lines.len(), s.predictions.len());
            for (l, f) in lines.iter().zip(&s.predictions) {
                let first = l.points[0];
                let near = |a: f64, b: f32| (a - b as f64).abs() < 1e-4;
                assert!(near(first.x, f.points[0][0]) && near(first.y, f.points[0][1]));
            }
        }
        let (_, dwa) = recorded(20);
        assert!(dwa.steps.iter().all(|s| s.predictions.is_empty()));
        assert!(fox::<SceneUpdate>(&dwa.to_mcap().unwrap(), "/predictions").is_empty());
    }

    /// Every message on `topic` of an MCAP file, decoded as `T`, with its
    /// schema's name and its log time.
    fn fox<T: foxglove::Decode>(bytes: &[u8], topic: &str) -> Vec<(String, u64, T)> {
        mcap::MessageStream::new(bytes)
            .unwrap()
            .map(Result::unwrap)
            .filter(|m| m.channel.topic == topic)
            .map(|m| {
                assert_eq!(m.channel.message_encoding, "protobuf");
                let schema = m.channel.schema.as_ref().unwrap();
                assert_eq!(schema.encoding, "protobuf");
                let t = T::decode(&m.data[..]).unwrap_or_else(|e| panic!("{topic}: {e}"));
                (schema.name.clone(), m.log_time, t)
            })
            .collect()
    }

    #[test]
    fn the_foxglove_topics_draw_the_episode() {
        use foxglove::messages::{FrameTransform, LaserScan, PosesInFrame, SceneUpdate};
        let (_, rec) = recorded(40);
        let bytes = rec.to_mcap().unwrap();
        let yaw = |q: &foxglove::messages::Quaternion| 2.0 * q.z.atan2(q.w);
        let close = |a: f64, b: f32| (a - b as f64).abs() < 1e-5;
        let angle_close =
            |a: f64, b: f32| common::kinematics::wrap_angle((a - b as f64) as f32).abs() < 1e-5;

        // Log times never go back.
        let times: Vec<u64> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap().log_time)
            .collect();
        assert!(times.windows(2).all(|w| w[0] <= w[1]));

        let tf = fox::<FrameTransform>(&bytes, "/tf");
        assert_eq!(tf.len(), rec.steps.len());
        for ((name, t, m), s) in tf.iter().zip(&rec.steps) {
            assert_eq!(name, "foxglove.FrameTransform");
            assert_eq!(*t, (s.t as f64 * 1e9) as u64);
            assert_eq!(
                (m.parent_frame_id.as_str(), m.child_frame_id.as_str()),
                ("world", "base_link")
            );
            let p = m.translation.as_ref().unwrap();
            assert!(close(p.x, s.pose.x) && close(p.y, s.pose.y) && p.z == 0.0);
            assert!(angle_close(yaw(m.rotation.as_ref().unwrap()), s.pose.theta));
        }

        let scans = fox::<LaserScan>(&bytes, "/scan");
        assert_eq!(scans.len(), rec.steps.len());
        for ((name, _, m), s) in scans.iter().zip(&rec.steps) {
            assert_eq!(name, "foxglove.LaserScan");
            assert_eq!(m.frame_id, "base_link");
            assert_eq!(m.ranges.len(), s.ranges.len());
            assert!(m.ranges.iter().zip(&s.ranges).all(|(&a, &b)| close(a, b)));
            let last = rec.info.scan_angle_min
                + rec.info.scan_angle_increment * (s.ranges.len() - 1) as f32;
            assert!(
                close(m.start_angle, rec.info.scan_angle_min)
                    && (m.end_angle - last as f64).abs() < 1e-4
            );
        }

        let scene = fox::<SceneUpdate>(&bytes, "/scene");
        assert_eq!(scene.len(), rec.steps.len() + 1);
        let first = &scene[0].2;
        assert_eq!(scene[0].0, "foxglove.SceneUpdate");
        let ids: Vec<&str> = first.entities.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["room", "obstacles", "goal"]);
        let o = &first.entities[1];
        assert_eq!(
            o.cubes.len() + o.cylinders.len() + o.triangles.len(),
            rec.info.obstacles.len()
        );
        let mut chosen_drawn = 0;
        for ((_, _, m), s) in scene[1..].iter().zip(&rec.steps) {
            let e = |id: &str| m.entities.iter().find(|e| e.id == id).unwrap();
            assert!(e("robot").frame_locked && e("robot").frame_id == "base_link");
            let people = &e("pedestrians").cylinders;
            assert_eq!(people.len(), s.pedestrians.len());
            for (c, p) in people.iter().zip(&s.pedestrians) {
                let at = c.pose.as_ref().unwrap().position.as_ref().unwrap();
                assert!(close(at.x, p.x) && close(at.y, p.y));
                assert!(close(c.size.as_ref().unwrap().x, 2.0 * p.r));
            }
            let admissible = s.samples.iter().filter(|c| c.2.is_some()).count();
            assert_eq!(
                e("candidates").lines.len(),
                admissible.min(planner_proc::record::foxglove_topics::SAMPLES_DRAWN)
                    + s.trajectories.len()
            );
            let chosen = &e("chosen").lines;
            match s.chosen {
                None => assert!(chosen.is_empty()),
                Some(c) => {
                    // The chosen sample's arc, ending where the planner's
                    // rollout of that command ends.
                    let (v, w, _) = s.samples[c as usize];
                    let mut p = s.pose;
                    for _ in 0..s.sample_poses {
                        p = common::kinematics::integrate_arc(
                            p,
                            Twist::new(v, w),
                            rec.info.rollout_step_s,
                        );
                    }
                    let end = chosen[0].points.last().unwrap();
                    assert!((end.x - p.x as f64).abs() < 1e-4 && (end.y - p.y as f64).abs() < 1e-4);
                    assert_eq!(chosen[0].points.len() as u32, s.sample_poses + 1);
                    chosen_drawn += 1;
                }
            }
        }
        assert!(chosen_drawn > rec.steps.len() / 2);

        let global = fox::<PosesInFrame>(&bytes, "/path/global");
        assert_eq!(global.len(), 1);
        let route: Vec<_> = global[0]
            .2
            .poses
            .iter()
            .map(|p| p.position.unwrap())
            .collect();
        assert_eq!(route.len(), rec.info.route.len());
        assert!(
            route
                .iter()
                .zip(&rec.info.route)
                .all(|(a, b)| close(a.x, b.x) && close(a.y, b.y))
        );

        let driven = fox::<PosesInFrame>(&bytes, "/path/driven");
        // Once a simulated second (10 steps) and at the end.
        let n = rec.steps.len();
        assert_eq!(
            driven.len(),
            n.div_ceil(10) + usize::from((n - 1) % 10 != 0)
        );
        let all = &driven.last().unwrap().2.poses;
        assert_eq!(all.len(), rec.steps.len());
        assert!(all.iter().zip(&rec.steps).all(|(a, s)| {
            let p = a.position.unwrap();
            close(p.x, s.pose.x) && close(p.y, s.pose.y)
        }));
    }

    #[test]
    fn a_format_1_recording_still_opens() {
        // Written by the build before the Foxglove topics (a gap follower's
        // episode of room-10x15, seed 0).
        let bytes = include_bytes!("../../tests/fixtures/format1-gap.mcap");
        let rec = Recording::from_mcap(bytes).unwrap();
        assert_eq!((rec.info.format, rec.info.planner.as_str()), (1, "gap"));
        assert_eq!(rec.steps.len() as u32, rec.result.steps + 1);
        assert_eq!(rec.steps[0].ranges.len(), 360);
    }

    #[test]
    fn a_damaged_recording_is_an_error() {
        let (_, rec) = recorded(5);
        let bytes = rec.to_mcap().unwrap();
        assert!(Recording::from_mcap(&bytes[..bytes.len() / 2]).is_err());
        assert!(Recording::from_mcap(b"not mcap at all").is_err());
        let mut other = rec.clone();
        other.info.format = 99;
        let e = Recording::from_mcap(&other.to_mcap().unwrap()).unwrap_err();
        assert!(e.to_string().contains("format 99"), "{e}");
    }

    /// The tracker against the simulator's truth: DWA drives 10 test
    /// episodes of `room-10x15`; at every step after the first second,
    /// each pedestrian the LiDAR sees (the observation's list) is matched
    /// to the nearest confirmed track.
    #[test]
    fn tracked_pedestrians_match_the_ones_in_sight() {
        use planner_proc::tracker::{Tracker, TrackerConfig};
        let cfg = ScenarioConfig::room_10x15();
        let pcfg = PlannerConfig::default();
        let (mut seen, mut found) = (0usize, 0usize);
        let (mut pos_err, mut vel_err) = (Vec::new(), Vec::new());
        for seed in 0..10 {
            let mut env = Env::eval(cfg.clone(), seed).unwrap();
            let start = EpisodeStart::new(&env.scenario().episode_map(), pcfg.path.resolution);
            let mut dwa = Dwa::new(&cfg.robot, cfg.episode.dt, &pcfg);
            dwa.reset(&start).unwrap();
            let mut tracker = Tracker::new(TrackerConfig::default(), cfg.episode.dt);
            tracker.reset(&start.map);
            while !env.outcome().is_terminal() {
                let obs = env.observation();
                let tracks = tracker.update(&obs);
                if obs.step >= 10 {
                    for p in obs.pedestrians() {
                        seen += 1;
                        let near = tracks.iter().min_by(|a, b| {
                            a.position
                                .distance(p.position)
                                .total_cmp(&b.position.distance(p.position))
                        });
                        if let Some(t) = near.filter(|t| t.position.distance(p.position) < 0.3) {
                            found += 1;
                            pos_err.push(t.position.distance(p.position));
                            vel_err.push(t.velocity.distance(p.velocity));
                        }
                    }
                }
                env.step(dwa.plan(&obs)).unwrap();
            }
        }
        let median = |v: &mut Vec<f32>| {
            v.sort_by(f32::total_cmp);
            v[v.len() / 2]
        };
        let share = found as f32 / seen.max(1) as f32;
        let (p, v) = (median(&mut pos_err), median(&mut vel_err));
        eprintln!(
            "tracker: {found} of {seen} pedestrians in sight tracked ({share:.2}); median errors {p:.3} m, {v:.3} m/s"
        );
        assert!(seen > 1000, "{seen}");
        // In sight includes a single beam's hit, and pedestrians beside a
        // wall or an obstacle, which read as static.
        assert!(share > 0.8, "{share}");
        assert!(p < 0.05 && v < 0.2, "{p} m, {v} m/s");
    }

    // The gap follower among static obstacles.
    #[test]
    fn reaches_most_goals_among_static_obstacles() {
        // Not a good planner, but a working one: among static obstacles it
        // reaches most goals.
        let mut cfg = ScenarioConfig::room_10x15();
        cfg.pedestrians.count = 0;
        let mut planner = GapFollower::new(&cfg.robot);
        let mut goals = 0;
        for seed in 0..20 {
            let mut env = Env::eval(cfg.clone(), seed).unwrap();
            while !env.outcome().is_terminal() {
                let cmd = planner.plan(&env.observation());
                env.step(cmd).unwrap();
            }
            assert_ne!(
                env.outcome(),
                Outcome::Collision,
                "seed {seed}: {:?}",
                env.metrics()
            );
            goals += (env.outcome() == Outcome::Goal) as u32;
        }
        assert!(goals >= 12, "{goals}/20");
    }
}
