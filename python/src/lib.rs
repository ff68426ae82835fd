//! `td3dwa._native`: the project's Rust code as Python objects. The
//! Python side (`td3dwa/__init__.py`) wraps these into Gymnasium
//! environments; what is here only converts: every algorithm is the
//! workspace's own ([`launch::gym`], the planners, `launch bench`).

use std::path::Path;
use std::time::Instant;

use clap::Parser;
use common::config::ScenarioConfig;
use common::kinematics::Twist;
use launch::gym::{Episodes, GymEnv, Transition, VecGymEnv, VecStep};
use learner_proc::train::TrainConfig;
use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods,
};
use planner_proc::PlannerName;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use rand::{RngExt, SeedableRng};
use sim_proc::render::{Trace, draw};

/// The most environments one vector environment steps: each holds a
/// world, so a number beyond this (a typo, or a value from elsewhere)
/// would exhaust memory and abort the interpreter instead of raising.
const MAX_VEC_ENVS: usize = 1024;

/// A Rust error as a Python one, with its whole chain of causes.
fn value_err(e: impl Into<anyhow::Error>) -> PyErr {
    PyValueError::new_err(format!("{:#}", e.into()))
}

fn runtime_err(e: impl Into<anyhow::Error>) -> PyErr {
    PyRuntimeError::new_err(format!("{:#}", e.into()))
}

fn scenario(name_or_path: &str) -> PyResult<ScenarioConfig> {
    launch::cmd::scenario(name_or_path).map_err(value_err)
}

fn load_train(path: Option<&str>) -> PyResult<TrainConfig> {
    match path {
        Some(p) => launch::cmd::train::load_config(Path::new(p)).map_err(value_err),
        None => Ok(TrainConfig::default()),
    }
}

/// The step's result as Python takes it: reward, terminated, truncated,
/// outcome.
type StepTuple = (f32, bool, bool, &'static str);

fn step_tuple(t: Transition) -> StepTuple {
    (t.reward, t.terminated, t.truncated, t.outcome.as_str())
}

/// What the simulator tells a planner after a step.
#[pyclass(unsendable, module = "td3dwa._native")]
#[derive(Clone)]
struct Observation {
    inner: common::graph::Observation,
}

#[pymethods]
impl Observation {
    /// (x, y, theta), world frame.
    #[getter]
    fn pose(&self) -> (f32, f32, f32) {
        let p = self.inner.pose;
        (p.x, p.y, p.theta)
    }
    /// (v, w).
    #[getter]
    fn velocity(&self) -> (f32, f32) {
        (self.inner.velocity.v, self.inner.velocity.w)
    }
    #[getter]
    fn goal(&self) -> (f32, f32) {
        (self.inner.goal.x, self.inner.goal.y)
    }
    #[getter]
    fn step(&self) -> u32 {
        self.inner.step
    }
    /// The LiDAR's ranges, m.
    #[getter]
    fn ranges<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_slice(py, self.inner.scan.ranges())
    }
    /// The pedestrians in sight: (x, y, vx, vy, radius) each, world frame.
    #[getter]
    fn pedestrians(&self) -> Vec<(f32, f32, f32, f32, f32)> {
        self.inner
            .pedestrians()
            .iter()
            .map(|p| {
                (
                    p.position.x,
                    p.position.y,
                    p.velocity.x,
                    p.velocity.y,
                    p.radius,
                )
            })
            .collect()
    }
}

/// One environment: a scenario's episodes with `launch train`'s
/// observation encoding, action mapping and reward.
#[pyclass(unsendable, module = "td3dwa._native")]
struct Env {
    inner: GymEnv,
    /// The episode's frames so far, while they are kept for `frame`.
    trace: Option<Trace>,
}

impl Env {
    /// The current state as the trace's next frame (or its first, at a
    /// reset), where frames are kept.
    fn keep(&mut self, reset: bool) {
        match &mut self.trace {
            Some(t) if !reset => t.push(self.inner.env()),
            Some(t) => *t = Trace::start(self.inner.env()),
            None => {}
        }
    }
}

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (scenario_name="room-10x15", mode="train", train_config=None, episode=0))]
    fn new(
        scenario_name: &str,
        mode: &str,
        train_config: Option<&str>,
        episode: u64,
    ) -> PyResult<Self> {
        let episodes = Episodes::parse(mode).map_err(value_err)?;
        let inner = GymEnv::new(
            scenario(scenario_name)?,
            load_train(train_config)?,
            episodes,
            episode,
        )
        .map_err(runtime_err)?;
        Ok(Self { inner, trace: None })
    }

    /// Starts episode `episode`, or the next one.
    #[pyo3(signature = (episode=None))]
    fn reset(&mut self, py: Python<'_>, episode: Option<u64>) -> PyResult<()> {
        let inner = &mut self.inner;
        py.detach(|| inner.reset(episode)).map_err(runtime_err)?;
        self.keep(true);
        Ok(())
    }

    /// Keeps each step's state from now on (the current one first), for
    /// [`Env::frame`]; `False` stops.
    #[pyo3(signature = (on=true))]
    fn keep_frames(&mut self, on: bool) {
        self.trace = on.then(|| Trace::start(self.inner.env()));
    }

    /// The current step drawn as `launch render` draws it (the room, the
    /// robot's path and the pedestrians' trails so far, the robot, the
    /// pedestrians and the LiDAR rays now), `px_per_m` pixels per metre:
    /// an H x W x 3 array of uint8, the top row first.
    #[pyo3(signature = (px_per_m=40.0))]
    fn frame<'py>(&self, py: Python<'py>, px_per_m: f32) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let Some(trace) = &self.trace else {
            return Err(PyRuntimeError::new_err(
                "frame: no frames kept; call keep_frames() first (NavEnv(render_mode=\"rgb_array\") does)",
            ));
        };
        if !(px_per_m.is_finite() && px_per_m > 0.0) {
            return Err(PyValueError::new_err(format!(
                "frame: px_per_m {px_per_m}: must be a number > 0"
            )));
        }
        let rgb = draw(trace, trace.frames.len() - 1)
            .to_rgb(px_per_m)
            .map_err(value_err)?;
        let (h, w) = (rgb.height as usize, rgb.width as usize);
        PyArray1::from_vec(py, rgb.pixels).reshape([h, w, 3])
    }

    /// The encoded observation.
    fn encoded<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_vec(py, self.inner.encoded())
    }

    /// The raw observation, for a planner.
    fn observation(&self) -> Observation {
        Observation {
            inner: *self.inner.observation(),
        }
    }

    /// One step with an action in [-1, 1]^2 (clipped): reward,
    /// terminated, truncated, outcome.
    fn step(&mut self, py: Python<'_>, action: (f32, f32)) -> PyResult<StepTuple> {
        let inner = &mut self.inner;
        let out = py
            .detach(|| inner.step([action.0, action.1]))
            .map(step_tuple)
            .map_err(runtime_err)?;
        self.keep(false);
        Ok(out)
    }

    /// One step with a velocity command (v, w), as a planner gives it.
    fn step_command(&mut self, py: Python<'_>, command: (f32, f32)) -> PyResult<StepTuple> {
        let inner = &mut self.inner;
        let out = py
            .detach(|| inner.step_command(Twist::new(command.0, command.1)))
            .map(step_tuple)
            .map_err(runtime_err)?;
        self.keep(false);
        Ok(out)
    }

    /// The command an action stands for now.
    fn command_of(&self, action: (f32, f32)) -> (f32, f32) {
        let t = self.inner.command_of([action.0, action.1]);
        (t.v, t.w)
    }

    #[getter]
    fn dims(&self) -> usize {
        self.inner.dims()
    }
    /// The encoding's angular sectors.
    #[getter]
    fn sectors(&self) -> usize {
        self.inner.train().encoding.sectors.max(1)
    }
    /// The nearest pedestrians in the encoding (five numbers each).
    #[getter]
    fn encoded_pedestrians(&self) -> usize {
        self.inner.train().encoding.pedestrians
    }
    #[getter]
    fn episode(&self) -> u64 {
        self.inner.episode()
    }
    #[getter]
    fn max_steps(&self) -> u32 {
        self.inner.env().config().episode.max_steps
    }
    /// The control period, s.
    #[getter]
    fn dt(&self) -> f32 {
        self.inner.env().config().episode.dt
    }
    #[getter]
    fn scenario(&self) -> String {
        self.inner.env().config().name.clone()
    }
    /// The episode's metrics so far, as `launch bench` counts them.
    fn metrics(&self) -> (u32, f32, f32, f32, f32, &'static str) {
        let m = self.inner.metrics();
        (
            m.steps,
            m.time_s,
            m.path_length_m,
            m.min_clearance_m,
            m.return_,
            m.outcome.as_str(),
        )
    }
}

/// `n` environments stepped in one call (same-step autoreset).
#[pyclass(unsendable, module = "td3dwa._native")]
struct VecEnv {
    inner: VecGymEnv,
}

type VecOut<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray2<f32>>,
);

#[pymethods]
impl VecEnv {
    #[new]
    #[pyo3(signature = (n, scenario_name="room-10x15", mode="train", train_config=None, first=0))]
    fn new(
        n: usize,
        scenario_name: &str,
        mode: &str,
        train_config: Option<&str>,
        first: u64,
    ) -> PyResult<Self> {
        if !(1..=MAX_VEC_ENVS).contains(&n) {
            return Err(PyValueError::new_err(format!(
                "n: {n} environments, expected 1 to {MAX_VEC_ENVS}"
            )));
        }
        let episodes = Episodes::parse(mode).map_err(value_err)?;
        let inner = VecGymEnv::new(
            &scenario(scenario_name)?,
            &load_train(train_config)?,
            episodes,
            n,
            first,
        )
        .map_err(runtime_err)?;
        Ok(Self { inner })
    }

    #[getter]
    fn dims(&self) -> usize {
        self.inner.dims()
    }
    #[getter]
    fn n(&self) -> usize {
        self.inner.len()
    }

    /// Restarts environment i at episode `first + i`; the observations.
    fn reset<'py>(&mut self, py: Python<'py>, first: u64) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let obs = PyArray2::<f32>::zeros(py, [self.inner.len(), self.inner.dims()], false);
        {
            let mut w = obs.readwrite();
            let out = w.as_slice_mut().expect("a fresh array is contiguous");
            self.inner.reset(first, out).map_err(runtime_err)?;
        }
        Ok(obs)
    }

    /// One step of every environment: `actions` is n x 2 (float32).
    /// Returns observations, rewards, terminated, truncated, and the
    /// ended episodes' last observations.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<VecOut<'py>> {
        let (n, d) = (self.inner.len(), self.inner.dims());
        if actions.shape() != [n, 2] {
            return Err(PyValueError::new_err(format!(
                "actions: shape {:?}, expected [{n}, 2]",
                actions.shape()
            )));
        }
        let a = actions.as_slice().map_err(value_err)?;
        let obs = PyArray2::<f32>::zeros(py, [n, d], false);
        let fin = PyArray2::<f32>::zeros(py, [n, d], false);
        let rewards = PyArray1::<f32>::zeros(py, n, false);
        let terminated = PyArray1::<bool>::zeros(py, n, false);
        let truncated = PyArray1::<bool>::zeros(py, n, false);
        {
            let (mut o, mut f, mut r, mut te, mut tr) = (
                obs.readwrite(),
                fin.readwrite(),
                rewards.readwrite(),
                terminated.readwrite(),
                truncated.readwrite(),
            );
            let contiguous = "a fresh array is contiguous";
            let out = VecStep {
                obs: o.as_slice_mut().expect(contiguous),
                rewards: r.as_slice_mut().expect(contiguous),
                terminated: te.as_slice_mut().expect(contiguous),
                truncated: tr.as_slice_mut().expect(contiguous),
                final_obs: f.as_slice_mut().expect(contiguous),
            };
            let inner = &mut self.inner;
            py.detach(|| inner.step(a, out)).map_err(runtime_err)?;
        }
        Ok((obs, rewards, terminated, truncated, fin))
    }
}

/// One of the project's planners: reset it on an environment's episode,
/// then ask it for a command per observation.
#[pyclass(unsendable, module = "td3dwa._native")]
struct Planner {
    inner: Box<dyn planner_proc::Planner>,
    resolution: f32,
}

#[pymethods]
impl Planner {
    /// `name`: dwa, teb, td3-dwa, dqn-dwa, td3, dqn or gap; `weights`: as
    /// `launch bench --weights` (default: the shipped policies).
    #[new]
    #[pyo3(signature = (name, scenario_name="room-10x15", weights=None, planner_config=None))]
    fn new(
        name: &str,
        scenario_name: &str,
        weights: Option<&str>,
        planner_config: Option<&str>,
    ) -> PyResult<Self> {
        use clap::ValueEnum;
        let planner = PlannerName::from_str(name, true).map_err(|_| {
            let names: Vec<String> = PlannerName::value_variants()
                .iter()
                .filter_map(|p| p.to_possible_value().map(|v| v.get_name().to_string()))
                .collect();
            PyValueError::new_err(format!(
                "planner {name:?}: expected one of {}",
                names.join(", ")
            ))
        })?;
        let cfg = scenario(scenario_name)?;
        let pcfg = match planner_config {
            Some(p) => {
                common::planner_config::PlannerConfig::from_file(Path::new(p)).map_err(value_err)?
            }
            None => common::planner_config::PlannerConfig::default(),
        };
        let weights = launch::cmd::bench::WeightsArgs {
            weights: weights.map(Into::into),
        };
        let inner = launch::cmd::bench::make(planner, &cfg, &pcfg, &weights).map_err(value_err)?;
        Ok(Self {
            inner,
            resolution: pcfg.path.resolution,
        })
    }

    #[getter]
    fn name(&self) -> String {
        self.inner.name().to_string()
    }

    /// Plans the global path of `env`'s current episode. Raises where
    /// there is none.
    fn reset(&mut self, env: &Env) -> PyResult<()> {
        let start = env.inner.episode_start(self.resolution);
        self.inner.reset(&start).map_err(runtime_err)
    }

    /// The command (v, w) for `obs`.
    fn act(&mut self, obs: &Observation) -> (f32, f32) {
        let t = self.inner.plan(&obs.inner);
        (t.v, t.w)
    }
}

/// A trained policy's networks, run by the project's inference code.
#[pyclass(unsendable, module = "td3dwa._native")]
struct Policy {
    inner: planner_proc::learned::Policy,
}

#[pymethods]
impl Policy {
    /// `kind`: td3 or dqn; `weights`: as `launch bench --weights`.
    #[new]
    #[pyo3(signature = (kind="td3", weights=None))]
    fn new(kind: &str, weights: Option<&str>) -> PyResult<Self> {
        let kind = match kind {
            "td3" => common::nets::PolicyKind::Td3,
            "dqn" => common::nets::PolicyKind::Dqn,
            k => {
                return Err(PyValueError::new_err(format!(
                    "kind {k:?}: expected td3 or dqn"
                )));
            }
        };
        let w = launch::cmd::bench::WeightsArgs {
            weights: weights.map(Into::into),
        };
        Ok(Self {
            inner: w.load(kind).map_err(value_err)?,
        })
    }

    /// The raw outputs for the rows of `states` (float32, rows x dims):
    /// the actor's actions, or the DQN's Q values.
    fn outputs<'py>(
        &self,
        py: Python<'py>,
        states: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let [rows, d] = [states.shape()[0], states.shape()[1]];
        if d != self.inner.header.obs_dim {
            return Err(PyValueError::new_err(format!(
                "states: {d} columns, the policy takes {}",
                self.inner.header.obs_dim
            )));
        }
        let out = self
            .inner
            .outputs(states.as_slice().map_err(value_err)?, rows);
        let k = out.len() / rows.max(1);
        PyArray1::from_vec(py, out).reshape([rows, k])
    }

    /// The policy as safetensors bytes (what `launch export` writes).
    fn safetensors(&self) -> PyResult<Vec<u8>> {
        launch::cmd::export::to_safetensors(&self.inner).map_err(runtime_err)
    }
}

/// Runs `launch bench` with these arguments (as on its command line) and
/// returns its figures as JSON: what it writes to `--json`. Only
/// `--record` writes files.
///
/// The episodes run on `--jobs` threads (default: every CPU), with the
/// interpreter released meanwhile.
#[pyfunction]
#[pyo3(name = "bench")]
fn run_bench(py: Python<'_>, args: Vec<String>) -> PyResult<String> {
    /// `launch bench`'s flags.
    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: launch::cmd::bench::Args,
    }
    let argv = std::iter::once("bench".to_string()).chain(args);
    let cli = Cli::try_parse_from(argv).map_err(value_err)?;
    // On a thread of its own, so that this one can take Ctrl-C: it polls
    // for signals with the interpreter released between polls, and on one
    // stops the episodes (launch::eval::INTERRUPT) and raises it.
    use std::sync::atomic::Ordering;
    let interrupt = &launch::eval::INTERRUPT;
    interrupt.store(false, Ordering::Relaxed);
    let summaries = std::thread::scope(|s| {
        let bench = s.spawn(|| launch::cmd::bench::summaries(&cli.args));
        while !bench.is_finished() {
            py.detach(|| std::thread::sleep(std::time::Duration::from_millis(50)));
            if let Err(signal) = py.check_signals() {
                interrupt.store(true, Ordering::Relaxed);
                let _ = py.detach(|| bench.join());
                interrupt.store(false, Ordering::Relaxed);
                return Err(signal);
            }
        }
        bench
            .join()
            .map_err(|_| PyRuntimeError::new_err("the benchmark's thread panicked"))?
            .map_err(|e| {
                // A bad scenario file is bad input, as NavEnv says of it.
                let config = e
                    .chain()
                    .any(|c| c.downcast_ref::<common::config::ConfigError>().is_some());
                if config { value_err(e) } else { runtime_err(e) }
            })
    })?;
    serde_json::to_string(&summaries).map_err(runtime_err)
}

/// `launch train`'s settings as JSON: the built-in ones, or those of a
/// training file (`learner_proc::train::TrainConfig`, every field
/// resolved). What `td3dwa.compare_sb3` gives Stable-Baselines3.
#[pyfunction]
#[pyo3(signature = (path=None))]
fn train_settings(path: Option<&str>) -> PyResult<String> {
    serde_json::to_string(&load_train(path)?).map_err(runtime_err)
}

/// The simulator from Rust, with no Python in the loop: `n`
/// environments of `scenario_name` stepped `steps` times each with
/// uniform random actions (drawn from `seed`), reset as their episodes
/// end. With `encode`, as [`VecGymEnv`] steps them (the observations
/// encoded, what the Python vector environment returns); without, the
/// simulator alone (step and observe). Returns env steps per second.
#[pyfunction]
#[pyo3(signature = (n, steps, scenario_name="room-10x15", seed=0, encode=true))]
fn rust_steps_per_s(
    n: usize,
    steps: usize,
    scenario_name: &str,
    seed: u64,
    encode: bool,
) -> PyResult<f64> {
    if !(1..=MAX_VEC_ENVS).contains(&n) {
        return Err(PyValueError::new_err(format!(
            "n: {n} environments, expected 1 to {MAX_VEC_ENVS}"
        )));
    }
    let cfg = scenario(scenario_name)?;
    let train = TrainConfig::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut actions = vec![0.0f32; 2 * n];
    let mut draw = |a: &mut [f32]| a.iter_mut().for_each(|x| *x = rng.random_range(-1.0..=1.0));
    let t0;
    if encode {
        let mut v = VecGymEnv::new(&cfg, &train, Episodes::Train, n, 0).map_err(runtime_err)?;
        let d = v.dims();
        let (mut obs, mut fin) = (vec![0.0; n * d], vec![0.0; n * d]);
        let (mut r, mut te, mut tr) = (vec![0.0; n], vec![false; n], vec![false; n]);
        t0 = Instant::now();
        for _ in 0..steps {
            draw(&mut actions);
            let out = VecStep {
                obs: &mut obs,
                rewards: &mut r,
                terminated: &mut te,
                truncated: &mut tr,
                final_obs: &mut fin,
            };
            v.step(&actions, out).map_err(runtime_err)?;
        }
    } else {
        let mut envs = (0..n as u64)
            .map(|i| GymEnv::new(cfg.clone(), train.clone(), Episodes::Train, i))
            .collect::<Result<Vec<_>, _>>()
            .map_err(runtime_err)?;
        t0 = Instant::now();
        for _ in 0..steps {
            draw(&mut actions);
            for (i, env) in envs.iter_mut().enumerate() {
                let t = env
                    .step([actions[2 * i], actions[2 * i + 1]])
                    .map_err(runtime_err)?;
                if t.terminated || t.truncated {
                    let next = env.episode() + n as u64;
                    env.reset(Some(next)).map_err(runtime_err)?;
                }
            }
        }
    }
    Ok((n * steps) as f64 / t0.elapsed().as_secs_f64())
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add_class::<VecEnv>()?;
    m.add_class::<Observation>()?;
    m.add_class::<Planner>()?;
    m.add_class::<Policy>()?;
    m.add_function(wrap_pyfunction!(run_bench, m)?)?;
    m.add_function(wrap_pyfunction!(rust_steps_per_s, m)?)?;
    m.add_function(wrap_pyfunction!(train_settings, m)?)?;
    // Every preset's name, as `launch` knows them.
    m.add("PRESETS", common::config::PRESETS.to_vec())?;
    Ok(())
}
