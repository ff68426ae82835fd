//! `launch train --actors N`: the process graph. One `sim-proc` serving N
//! slots, one `learner-proc`, N `planner-proc` actors, all over iceoryx2
//! under the run's name; progress from the run's `episodes` and `stats`
//! services. Children die with the launcher (parent-death signal), and on
//! Ctrl-C or after `--episodes` episodes the launcher stops them (SIGINT:
//! the learner writes its final checkpoint and policy) and waits for them.

use crate::eval::EpisodeResult;
use crate::progress::Progress;
use crate::trainer::trained_planner;
use anyhow::Context;
use bridge_proc::cli::BridgeArgs;
use common::graph::Outcome as EpisodeEnd;
use common::graph::{GRAPH_VERSION, Graph, SlotMode};
use learner_proc::cli::LearnerArgs;
use learner_proc::train::TrainConfig;
use planner_proc::PlannerName;
use planner_proc::actor::EpsilonSchedule;
use planner_proc::cli::ActorArgs;
use sim_proc::cli::SimArgs;
use std::collections::VecDeque;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Where and to whom the run is served (`launch train --listen`).
#[derive(Debug, Clone)]
pub struct Listen {
    /// A zenoh endpoint, `tls/HOST:PORT` or `tcp/HOST:PORT`.
    pub endpoint: String,
    /// The hosts admitted, each with its credentials file.
    pub hosts: Vec<String>,
    /// Plain TCP off this machine is taken.
    pub insecure: bool,
    /// More names for the learner's certificate.
    pub tls_names: Vec<String>,
    /// What each host may send, MiB/s.
    pub host_rate: f64,
}

impl Listen {
    /// `bridge-proc serve`'s settings for `run`, its folder `dir`.
    fn serve(&self, run: &str, dir: &Path) -> BridgeArgs {
        BridgeArgs::Serve(bridge_proc::serve::Serve {
            run: run.to_string(),
            listen: self.endpoint.clone(),
            dir: dir.to_path_buf(),
            hosts: self.hosts.clone(),
            insecure: self.insecure,
            tls_names: self.tls_names.clone(),
            host_rate: self.host_rate,
        })
    }
}

/// What the graph is started with.
pub struct GraphRun<'a> {
    pub run: &'a str,
    pub dir: &'a Path,
    /// What the actors and `launch attach` take the robot, the control
    /// period and the episode length from (a preset or a file)...
    pub scenario: &'a str,
    /// ...and the simulator's scenarios when not that one alone: a file
    /// `common::mixture::Mixture::to_toml` wrote.
    pub mixture: Option<&'a Path>,
    pub actors: usize,
    /// The training settings, resolved: the actors explore and build their
    /// transitions with them (n-step, discount, noise, epsilon, `[path]`).
    pub train: TrainConfig,
    /// The file they came from, for the learner.
    pub config: Option<&'a Path>,
    pub episodes: u64,
    /// Seconds between the learner's checkpoints (as well as every 1,000
    /// updates; 0: by count only).
    pub checkpoint_secs: u64,
    pub epsilon: EpsilonSchedule,
    pub window: usize,
    /// Stop this long after the first transitions reached the learner
    /// (benchmarks: a slow start is not measured), if not after
    /// `episodes`.
    pub duration: Option<Duration>,
    /// Show the run's progress under this label (a bar over the
    /// episodes, or over the seconds of a `duration`); `None`: silent.
    pub progress: Option<&'a str>,
    /// Each actor records every Nth episode into `dir/recordings/`.
    pub record_every: Option<u64>,
    /// The rows of `log.csv` so far (a resumed run continues after them).
    pub log: Vec<super::log::Row>,
    /// The learner on a CPU of its own, the simulator and the actors on
    /// the others ([`Placement`]).
    pub pin: bool,
    /// Serve the run to other hosts (`bridge-proc serve`).
    pub listen: Option<Listen>,
    /// The most actors the simulator serves, counting those `launch
    /// attach` adds.
    pub max_actors: usize,
    /// The learner keeps its replay memory in its checkpoints
    /// (`learner-proc --keep-replay`).
    pub keep_replay: bool,
    /// Score the learner's weights on held-out seeds as it trains
    /// (`policy.bin` the best, `policy-last.bin` the last).
    pub eval: Option<super::held_out::GraphEval>,
}

/// What a graph run did: the learner's figures as it published them (with
/// a `duration`, from the first transitions on).
#[derive(Debug, Default)]
pub struct Outcome {
    pub episodes: u64,
    pub stats: Vec<common::graph::LearnerStats>,
}

/// A sibling binary of this one (`cargo build` puts them side by side).
pub(super) fn sibling(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating launch")?;
    let path = exe.with_file_name(name);
    anyhow::ensure!(
        path.exists(),
        "{} not found next to launch (build the workspace: cargo build --release)",
        path.display()
    );
    Ok(path)
}

/// What a child of the graph runs: its process's settings, from which its
/// command line is written at each start.
#[derive(Debug, Clone)]
pub(super) enum Spec {
    Sim(SimArgs),
    Learner(LearnerArgs),
    Actor(ActorArgs),
    Bridge(BridgeArgs),
}

impl Spec {
    fn bin(&self) -> &'static str {
        match self {
            Self::Sim(_) => "sim-proc",
            Self::Learner(_) => "learner-proc",
            Self::Actor(_) => "planner-proc",
            Self::Bridge(_) => "bridge-proc",
        }
    }

    fn args(&self) -> Vec<String> {
        match self {
            Self::Sim(a) => a.to_args(),
            Self::Learner(a) => a.to_args(),
            Self::Actor(a) => a.to_args(),
            Self::Bridge(a) => a.to_args(),
        }
    }

    /// The settings of the child that replaces a dead one: a simulator is
    /// told that it replaces one, an actor goes on `first_episode` of its
    /// index into its exploration schedule.
    fn restart(&mut self, first_episode: impl Fn(usize) -> u64) {
        match self {
            Self::Sim(a) => a.restart(),
            Self::Actor(a) => a.first_episode = first_episode(a.actor),
            Self::Learner(_) | Self::Bridge(_) => {}
        }
    }
}

/// One child of the graph and how to start it again.
pub(super) struct Proc {
    pub(super) name: String,
    pub(super) spec: Spec,
    pub(super) log: PathBuf,
    /// The CPUs it may run on (empty: any).
    cpus: Vec<usize>,
    pub(super) child: Child,
    pub(super) restarts: Restarts,
}

impl Proc {
    pub(super) fn start(
        name: impl Into<String>,
        spec: Spec,
        log: PathBuf,
        cpus: &[usize],
    ) -> anyhow::Result<Self> {
        let child = spawn(spec.bin(), &spec.args(), &log, cpus)?;
        Ok(Self {
            name: name.into(),
            spec,
            log,
            cpus: cpus.to_vec(),
            child,
            restarts: Restarts::default(),
        })
    }

    /// Actor `i` of a graph, started with `spec`.
    pub(super) fn actor(
        i: usize,
        spec: ActorArgs,
        log: PathBuf,
        cpus: &[usize],
    ) -> anyhow::Result<Self> {
        Self::start(format!("actor {i}"), Spec::Actor(spec), log, cpus)
    }
}

/// Where a training graph's processes run: the learner alone on the last
/// CPU this process may use, the simulator and the actors on the others.
/// The simulator and the actors hand the robot back and forth thousands of
/// times a second, and unpinned the scheduler wakes them on the learner's
/// CPU too, where it loses a good part of its updates (`launch
/// graph-bench --no-pin` against `launch graph-bench`; docs/graph.md has
/// the figures).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Placement {
    pub learner: Vec<usize>,
    pub rest: Vec<usize>,
}

impl Placement {
    /// The placement on this machine; none (everything anywhere) with
    /// fewer than two CPUs.
    pub fn here() -> Option<Self> {
        // SAFETY: a zeroed cpu_set_t is an empty set; sched_getaffinity
        // writes at most its size.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        let got =
            unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
        if got != 0 {
            return None;
        }
        let cpus: Vec<usize> = (0..libc::CPU_SETSIZE as usize)
            // SAFETY: c is below CPU_SETSIZE.
            .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
            .collect();
        Self::of(&cpus)
    }

    /// The placement over `cpus`.
    pub fn of(cpus: &[usize]) -> Option<Self> {
        let (last, rest) = cpus.split_last()?;
        (!rest.is_empty()).then(|| Self {
            learner: vec![*last],
            rest: rest.to_vec(),
        })
    }
}

/// The command line of training actor `i` of `g`, `first_episode`
/// episodes into its schedule.
pub(super) fn actor_args(
    g: &GraphRun,
    i: usize,
    planner_config: &Path,
    first_episode: u64,
) -> ActorArgs {
    let t = &g.train;
    ActorArgs {
        scenario: g.scenario.to_string(),
        planner: trained_planner(t),
        epsilon: g.epsilon,
        planner_config: Some(planner_config.to_path_buf()),
        actor: i,
        actors: g.actors,
        seed: t.seed ^ i as u64,
        n_step: t.n_step as usize,
        gamma: t.gamma(),
        action_noise: t.action_noise,
        epsilon_start: t.epsilon_start,
        epsilon_decay: t.epsilon_decay,
        epsilon_min: t.epsilon_min,
        first_episode,
        pace: t.transitions_per_update,
        warmup: t.warmup.max(t.batch) as u64,
        record: g.record_every.map(|_| g.dir.join("recordings")),
        record_every: g.record_every.unwrap_or(1),
        ..ActorArgs::new(g.run, i)
    }
}

/// A child's log in `dir`: each start of a graph begins its logs afresh
/// (restarts of a child then append).
pub(super) fn fresh_log(dir: &Path, name: &str) -> PathBuf {
    let p = dir.join(name);
    let _ = std::fs::remove_file(&p);
    p
}

/// Restarts of one child within [`RESTART_WINDOW`] before the launcher
/// gives up.
pub(super) const MAX_RESTARTS: usize = 5;

/// The window [`MAX_RESTARTS`] counts in: a child that dies now and then
/// over a long run (an out-of-memory kill a day) is started again each
/// time; one that dies over and over ends the graph.
pub(super) const RESTART_WINDOW: Duration = Duration::from_secs(600);

/// One child's recent restarts.
#[derive(Debug, Default)]
pub(super) struct Restarts(VecDeque<Instant>);

impl Restarts {
    /// Whether the child may start again at `now`, counting it if so:
    /// fewer than [`MAX_RESTARTS`] restarts within the window before.
    pub(super) fn allow(&mut self, now: Instant) -> bool {
        while self
            .0
            .front()
            .is_some_and(|&t| now.saturating_duration_since(t) >= RESTART_WINDOW)
        {
            self.0.pop_front();
        }
        if self.0.len() >= MAX_RESTARTS {
            return false;
        }
        self.0.push_back(now);
        true
    }

    /// Restarts within the window.
    pub(super) fn recent(&self) -> usize {
        self.0.len()
    }
}

/// The simulator's slot book in a run's folder (`sim-proc --state`),
/// kept across a restart of the simulator, which then goes on where the
/// dead one stood. `fresh`: removed first, so that the graph starts from
/// episode 0 (a training graph); otherwise a graph started again on the
/// same folder goes on too (a joining host that comes back: the
/// learner's end takes its episodes only in order, slot by slot).
pub(super) fn slot_book(dir: &Path, fresh: bool) -> anyhow::Result<PathBuf> {
    let path = dir.join("sim-slots.toml");
    if !fresh {
        return Ok(path);
    }
    match std::fs::remove_file(&path) {
        Ok(()) => Ok(path),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(path),
        Err(e) => Err(e).with_context(|| format!("removing {}", path.display())),
    }
}

/// Starts again each child that died: the simulator from its slot book,
/// the learner from its checkpoint, an actor from the episode count
/// `first_episode` gives for it (its exploration schedule goes on); the
/// others go on meanwhile. A child that died more than [`MAX_RESTARTS`]
/// times within [`RESTART_WINDOW`] ends the graph.
pub(super) fn restart_dead(
    children: &mut [Proc],
    first_episode: impl Fn(usize) -> u64,
) -> anyhow::Result<()> {
    for p in children.iter_mut() {
        let Some(status) = p.child.try_wait()? else {
            continue;
        };
        if !p.restarts.allow(Instant::now()) {
            anyhow::bail!(
                "{} stopped ({status}), {MAX_RESTARTS} times within {} s; see {}",
                p.name,
                RESTART_WINDOW.as_secs(),
                p.log.display()
            );
        }
        p.spec.restart(&first_episode);
        eprintln!(
            "{} stopped ({status}); starting it again ({} of {MAX_RESTARTS} within {} s)",
            p.name,
            p.restarts.recent(),
            RESTART_WINDOW.as_secs()
        );
        p.child = spawn(p.spec.bin(), &p.spec.args(), &p.log, &p.cpus)?;
    }
    Ok(())
}

/// Starts `bin` with `args`, its stderr appended to `log`, dying with us,
/// on `cpus` (any where empty).
pub(super) fn spawn(
    bin: &str,
    args: &[String],
    log: &Path,
    cpus: &[usize],
) -> anyhow::Result<Child> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("opening {}", log.display()))?;
    let mut cmd = Command::new(sibling(bin)?);
    cmd.args(args).stdout(Stdio::null()).stderr(file);
    // SAFETY: a zeroed cpu_set_t is an empty set; the CPUs are below
    // CPU_SETSIZE (they came from sched_getaffinity).
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &c in cpus.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
        unsafe { libc::CPU_SET(c, &mut set) };
    }
    let pin = !cpus.is_empty();
    // SAFETY: prctl and sched_setaffinity are async-signal-safe system
    // calls; they set this child's parent-death signal and CPUs before
    // exec, and touch nothing but the copied set.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if pin && libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.spawn().with_context(|| format!("starting {bin}"))
}

fn interrupt(child: &Child) {
    // SAFETY: sending a signal to our own child's pid.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGINT);
    }
}

pub fn run(mut g: GraphRun) -> anyhow::Result<Outcome> {
    // With --listen the learner's host may run no actors of its own.
    let least = if g.listen.is_some() { 0 } else { 1 };
    anyhow::ensure!(
        (least..=common::graph::MAX_ACTORS).contains(&g.actors),
        "--actors {}: must lie in {least}..={}",
        g.actors,
        common::graph::MAX_ACTORS
    );
    anyhow::ensure!(
        g.max_actors <= common::graph::MAX_ACTORS,
        "--max-actors {}: at most {}",
        g.max_actors,
        common::graph::MAX_ACTORS
    );
    std::fs::create_dir_all(g.dir).with_context(|| format!("creating {}", g.dir.display()))?;
    let run = g.run.to_string();
    // What `launch attach` needs to join this graph.
    super::write_atomic(
        &g.dir.join("graph.toml"),
        format!(
            "# written by launch train --actors\nscenario = {:?}\nalgorithm = {:?}\nactors = {}\nmax_actors = {}\nepsilon = {:?}\n",
            g.scenario,
            g.train.algorithm.as_str(),
            g.actors,
            g.max_actors,
            g.epsilon.as_str()
        )
        .as_bytes(),
    )?;
    let mut evaluator = match g.eval.take() {
        Some(e) => Some(super::held_out::Evaluator::new(e, &g.train, g.dir)?),
        None => None,
    };
    let place = if g.pin {
        Placement::here().unwrap_or_default()
    } else {
        Placement::default()
    };
    let mut children: Vec<Proc> = Vec::new();
    let result = (|| -> anyhow::Result<Outcome> {
        let log = |name: &str| fresh_log(g.dir, name);
        if g.actors > 0 {
            let sim = SimArgs {
                slots: g.actors,
                max_slots: Some(g.max_actors.max(g.actors)),
                state: Some(slot_book(g.dir, true)?),
                scenario: g.scenario.to_string(),
                mixture: g.mixture.map(Path::to_path_buf),
                ..SimArgs::new(&run)
            };
            children.push(Proc::start(
                "sim-proc",
                Spec::Sim(sim),
                log("sim.log"),
                &place.rest,
            )?);
        }
        let learner = LearnerArgs {
            algorithm: Some(g.train.algorithm),
            checkpoint: Some(g.dir.join("learner.bin")),
            checkpoint_every: 1000,
            checkpoint_secs: g.checkpoint_secs,
            // A learner started again without a checkpoint still
            // publishes versions above the ones its actors hold.
            version_file: Some(g.dir.join("weights.version")),
            policy: Some(g.dir.join(match evaluator {
                Some(_) => "policy-last.bin",
                None => "policy.bin",
            })),
            config: g.config.map(Path::to_path_buf),
            keep_replay: g.keep_replay,
            // The world the transitions come from bounds what it accepts.
            scenario: g.scenario.to_string(),
            mixture: g.mixture.map(Path::to_path_buf),
            ..LearnerArgs::new(&run)
        };
        children.push(Proc::start(
            "learner-proc",
            Spec::Learner(learner),
            log("learner.log"),
            &place.learner,
        )?);
        // The actors' `[path]`, from the training settings.
        let planner_config = g.dir.join("planner.toml");
        let pcfg = common::planner_config::PlannerConfig {
            path: g.train.path.clone(),
            ..Default::default()
        };
        super::write_atomic(
            &planner_config,
            toml::to_string(&pcfg)
                .context("the actors' planner settings")?
                .as_bytes(),
        )?;
        if let Some(n) = g.record_every {
            anyhow::ensure!(n >= 1, "--record-every must be at least 1");
        }
        if let Some(listen) = &g.listen {
            // What a joining host's simulator and actors run with.
            super::write_atomic(
                &g.dir.join("train.toml"),
                toml::to_string(&g.train)
                    .context("the training settings")?
                    .as_bytes(),
            )?;
            super::write_atomic(
                &g.dir.join("scenario.toml"),
                super::scenario(g.scenario)?.to_toml().as_bytes(),
            )?;
            children.push(Proc::start(
                "bridge",
                Spec::Bridge(listen.serve(&run, g.dir)),
                log("bridge.log"),
                &place.rest,
            )?);
        }
        for i in 0..g.actors {
            children.push(Proc::actor(
                i,
                actor_args(&g, i, &planner_config, 0),
                log(&format!("actor{i}.log")),
                &place.rest,
            )?);
        }
        let rows = std::mem::take(&mut g.log);
        watch(&g, &mut children, rows, evaluator.as_mut())
    })();
    stop(&mut children);
    let outcome = result?;
    if let Some(e) = &mut evaluator {
        e.finish()?;
    }
    eprintln!(
        "stopped; logs, learner.bin and policy.bin in {}",
        g.dir.display()
    );
    Ok(outcome)
}

/// Stops whatever still runs (SIGINT, then SIGKILL after 20 s) and waits
/// for it.
pub(super) fn stop(children: &mut [Proc]) {
    for p in children.iter() {
        interrupt(&p.child);
    }
    let deadline = Instant::now() + Duration::from_secs(20);
    for p in children.iter_mut() {
        loop {
            match p.child.try_wait() {
                Ok(Some(status)) => {
                    if !status.success() {
                        eprintln!("{} exited with {status} (see {})", p.name, p.log.display());
                    }
                    break;
                }
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                _ => {
                    let _ = p.child.kill();
                    let _ = p.child.wait();
                    break;
                }
            }
        }
    }
}

/// What `launch bench --graph` runs: one planner on a list of
/// evaluation seeds, through a simulator and `actors` eval actors.
pub struct EvalRun<'a> {
    pub run: &'a str,
    /// For the children's logs.
    pub dir: &'a Path,
    pub scenario: &'a str,
    pub planner: PlannerName,
    pub weights: Option<&'a Path>,
    pub planner_config: Option<&'a Path>,
    pub seeds: &'a [u64],
    pub actors: usize,
}

/// A graph that makes no progress this long has failed.
const EVAL_STALL: Duration = Duration::from_secs(120);

/// Runs `e.seeds` through the graph: slot i of K runs seeds i, i + K, ...
/// The results come back in the order of the seeds; `progress` sees each
/// as it arrives.
pub fn evaluate(
    e: &EvalRun,
    mut progress: impl FnMut(&EpisodeResult),
) -> anyhow::Result<Vec<EpisodeResult>> {
    let k = e.actors.clamp(1, e.seeds.len().max(1));
    anyhow::ensure!(
        k <= common::graph::MAX_ACTORS,
        "--actors {k}: at most {}",
        common::graph::MAX_ACTORS
    );
    std::fs::create_dir_all(e.dir).with_context(|| format!("creating {}", e.dir.display()))?;
    // The launcher subscribes before anything is published.
    let graph = Graph::new(e.run, "launch")?;
    let results_service = graph.results()?;
    let results = results_service
        .subscriber_builder()
        .create()
        .map_err(|err| anyhow::anyhow!("results subscriber: {err:?}"))?;
    let plans_service = graph.plans()?;
    let plans = plans_service
        .subscriber_builder()
        .create()
        .map_err(|err| anyhow::anyhow!("plans subscriber: {err:?}"))?;
    let mut children: Vec<Proc> = Vec::new();
    let result = (|| -> anyhow::Result<Vec<EpisodeResult>> {
        let log = |name: &str| fresh_log(e.dir, name);
        let sim = SimArgs {
            scenario: e.scenario.to_string(),
            slots: k,
            mode: SlotMode::Eval,
            seeds: Some(common::config::format_seeds(e.seeds)),
            ..SimArgs::new(e.run)
        };
        children.push(Proc::start(
            "sim-proc",
            Spec::Sim(sim),
            log("sim.log"),
            &[],
        )?);
        for i in 0..k {
            let actor = ActorArgs {
                scenario: e.scenario.to_string(),
                actor: i,
                mode: SlotMode::Eval,
                planner: e.planner,
                weights: e.weights.map(Path::to_path_buf),
                planner_config: e.planner_config.map(Path::to_path_buf),
                ..ActorArgs::new(e.run, i)
            };
            children.push(Proc::actor(i, actor, log(&format!("actor{i}.log")), &[])?);
        }
        // An episode's two halves, by (slot, episode), until both are in.
        let mut summaries = std::collections::HashMap::new();
        let mut times = std::collections::HashMap::new();
        let mut out: Vec<Option<EpisodeResult>> = vec![None; e.seeds.len()];
        let mut done = 0;
        let mut last_progress = Instant::now();
        while done < e.seeds.len() {
            anyhow::ensure!(graph.wait(Duration::from_millis(2)), "interrupted");
            while let Some(r) = results
                .receive()
                .map_err(|err| anyhow::anyhow!("results: {err:?}"))?
            {
                if r.version == GRAPH_VERSION {
                    summaries.insert((r.slot, r.episode), *r);
                }
            }
            while let Some(p) = plans
                .receive()
                .map_err(|err| anyhow::anyhow!("plans: {err:?}"))?
            {
                let h = *p.user_header();
                if h.version == GRAPH_VERSION {
                    times.insert((h.slot, h.episode), (h, p.payload().to_vec()));
                }
            }
            let ready: Vec<(u32, u64)> = summaries
                .keys()
                .filter(|key| times.contains_key(key))
                .copied()
                .collect();
            for key in ready {
                let summary = summaries.remove(&key).unwrap();
                let (plan, plan_ms) = times.remove(&key).unwrap();
                // Slot i's episode n is the (i + n K)-th seed.
                let index = key.0 as usize + key.1 as usize * k;
                let Some(slot) = out.get_mut(index) else {
                    continue;
                };
                if slot.is_some() {
                    continue;
                }
                let seed = e.seeds[index];
                anyhow::ensure!(
                    summary.eval == 1 && summary.eval_seed == seed,
                    "slot {} episode {} ran seed {}, expected seed {seed}",
                    key.0,
                    key.1,
                    summary.eval_seed
                );
                let r = EpisodeResult::from_graph(seed, &summary, &plan, plan_ms)
                    .with_context(|| format!("seed {seed}: an episode of unknown outcome"))?;
                progress(&r);
                *slot = Some(r);
                done += 1;
                last_progress = Instant::now();
            }
            for p in children.iter_mut() {
                if let Some(status) = p.child.try_wait()? {
                    anyhow::bail!("{} stopped ({status}); see {}", p.name, p.log.display());
                }
            }
            anyhow::ensure!(
                last_progress.elapsed() < EVAL_STALL,
                "no episode finished for {} s; see the logs in {}",
                EVAL_STALL.as_secs(),
                e.dir.display()
            );
        }
        Ok(out.into_iter().flatten().collect())
    })();
    stop(&mut children);
    result
}

/// Shows progress until `--episodes` episodes, Ctrl-C, or a child's death.
fn watch(
    g: &GraphRun,
    children: &mut [Proc],
    mut rows: Vec<super::log::Row>,
    mut evaluator: Option<&mut super::held_out::Evaluator>,
) -> anyhow::Result<Outcome> {
    let graph = Graph::new(g.run, "launch")?;
    // The learner's weights, for held-out evaluation only.
    let weights_service = graph.weights()?;
    let weights = match evaluator {
        Some(_) => Some(
            weights_service
                .subscriber_builder()
                .create()
                .context("weights subscriber")?,
        ),
        None => None,
    };
    let episodes_service = graph.episodes()?;
    let episodes = episodes_service
        .subscriber_builder()
        .create()
        .context("episodes subscriber")?;
    let stats_service = graph.stats()?;
    let stats = stats_service
        .subscriber_builder()
        .create()
        .context("stats subscriber")?;
    // log.csv, as the one-process trainer writes it (episodes in the
    // order they ended, with the learner's latest figures).
    let first = rows.last().map_or(0, |r| r.log.episode + 1);
    let (mut written, mut last_write) = (rows.len(), Instant::now());
    let mut last_plot = Instant::now();
    // Why the run's files could not be written last time, if they could
    // not.
    let mut failing: Option<String> = None;
    let mut recent: VecDeque<EpisodeEnd> = VecDeque::new();
    let mut all = Vec::new();
    let (mut done, mut latest) = (0u64, None);
    // Episodes of actors on other hosts (`--listen`).
    let mut remote = 0u64;
    let mut per_actor = vec![0u64; g.actors];
    let progress = g.progress.map(|label| match g.duration {
        Some(d) => Progress::new(label, d.as_secs(), "s"),
        None => Progress::new(label, g.episodes, "episodes"),
    });
    let mut measuring: Option<Instant> = None;
    eprintln!(
        "graph `{}`: {}learner-proc ({}), {} actor(s){}; logs in {}",
        g.run,
        if g.actors > 0 { "sim-proc, " } else { "" },
        g.train.algorithm.as_str(),
        g.actors,
        g.listen.as_ref().map_or(String::new(), |l| format!(
            ", serving hosts {} at {} (credentials in {})",
            l.hosts.join(","),
            l.endpoint,
            g.dir.join(bridge_proc::session::JOIN_DIR).display()
        )),
        g.dir.display()
    );
    while graph.wait(Duration::from_millis(20)) {
        while let Some(r) = episodes.receive().context("episodes")? {
            if r.version != GRAPH_VERSION {
                continue;
            }
            let Some(o) = EpisodeEnd::from_code(r.outcome) else {
                continue;
            };
            let (updates, ups, critic, actor) = latest.map_or(
                (0, 0.0, f32::NAN, f32::NAN),
                |s: common::graph::LearnerStats| {
                    (s.updates, s.updates_per_s, s.critic_loss, s.actor_loss)
                },
            );
            rows.push(super::log::Row {
                log: crate::trainer::EpisodeLog {
                    episode: first + done,
                    steps: r.steps,
                    return_: r.return_,
                    outcome: o,
                    epsilon: r.epsilon,
                    critic_loss: critic,
                    actor_loss: actor,
                    updates,
                },
                updates_per_s: ups as f64,
            });
            done += 1;
            if let Some(n) = per_actor.get_mut(r.actor as usize) {
                *n += 1;
            }
            if common::graph::actor_origin(r.actor).0 > 0 {
                remote += 1;
            }
            recent.push_back(o);
            if recent.len() > g.window {
                recent.pop_front();
            }
            if done >= g.episodes {
                break;
            }
        }
        while let Some(s) = stats.receive().context("stats")? {
            latest = Some(*s);
            if measuring.is_none() && s.transitions > 0 {
                measuring = Some(Instant::now());
            }
            if measuring.is_some() {
                all.push(*s);
            }
        }
        if let (Some(e), Some(w)) = (evaluator.as_deref_mut(), &weights) {
            while let Some(sample) = w.receive().context("weights")? {
                let h = sample.user_header();
                if h.version == GRAPH_VERSION {
                    e.offer(h.updates, first + done, sample.payload())?;
                }
            }
            if let Some(h) = e.poll(false)? {
                let line = e.line(&h);
                match &progress {
                    Some(p) => p.println(line),
                    None => eprintln!("{line}"),
                }
            }
        }
        restart_dead(children, |i| per_actor[i])?;
        if let Some(p) = &progress {
            let n = recent.len().max(1) as f32;
            let rate = |o| recent.iter().filter(|x| **x == o).count() as f32 / n;
            let (u, ups, w, tps) = latest.map_or((0, 0.0, 0, 0.0), |s| {
                (
                    s.updates,
                    s.updates_per_s,
                    s.weights_version,
                    s.transitions_per_s,
                )
            });
            // Of the episodes, those of actors on other hosts.
            let remote = if g.listen.is_some() {
                format!("(remote {remote})  ")
            } else {
                String::new()
            };
            // The bar counts episodes, or a duration's seconds.
            let (pos, episodes) = match g.duration {
                Some(_) => (
                    measuring.map_or(0, |t| t.elapsed().as_secs()),
                    format!("episodes {done} "),
                ),
                None => (done, String::new()),
            };
            p.set(
                pos,
                format!(
                    "{episodes}{remote}success {:.2}  collision {:.2}  updates {u} ({ups:.0}/s)  env steps {tps:.0}/s  weights v{w}",
                    rate(EpisodeEnd::Goal),
                    rate(EpisodeEnd::Collision),
                ),
            );
        }
        let end = done >= g.episodes
            || g.duration
                .is_some_and(|d| measuring.is_some_and(|t| t.elapsed() >= d));
        let owed = rows.len() > written || evaluator.as_deref().is_some_and(|e| e.owes());
        if owed && (end || last_write.elapsed() >= Duration::from_secs(2)) {
            // The plot (a point per episode) less often.
            let plot = end || last_plot.elapsed() >= Duration::from_secs(30);
            let saved = save_log(g, &rows, evaluator.as_deref(), plot)
                .and_then(|()| evaluator.as_deref_mut().map_or(Ok(()), |e| e.flush()));
            // A write that fails (a full disk) costs the run nothing: the
            // rows stay in memory and are written again every 2 s.
            let line = match saved {
                Ok(()) => {
                    if plot {
                        last_plot = Instant::now();
                    }
                    written = rows.len();
                    failing.take().map(|_| {
                        format!("the run's files in {} are written again", g.dir.display())
                    })
                }
                Err(e) => {
                    let why = format!("{e:#}");
                    let new = failing.as_deref() != Some(why.as_str());
                    failing = Some(why.clone());
                    new.then(|| {
                        format!(
                            "cannot write the run's files ({why}); training goes on, \
                             and they are written again every 2 s"
                        )
                    })
                }
            };
            if let Some(line) = line {
                match &progress {
                    Some(p) => p.println(line),
                    None => eprintln!("{line}"),
                }
            }
            last_write = Instant::now();
        }
        if end {
            break;
        }
    }
    if let Some(e) = evaluator.as_deref_mut() {
        // The score being computed, before the learner stops.
        if let Some(h) = e.poll(true)? {
            eprintln!("{}", e.line(&h));
        }
    }
    if !rows.is_empty() || evaluator.is_some() {
        save_log(g, &rows, evaluator.as_deref(), true)?;
    }
    if let Some(p) = &progress {
        p.finish(match g.duration {
            Some(_) => format!("{done} episodes"),
            None => format!("{done}/{} episodes", g.episodes),
        });
    }
    Ok(Outcome {
        episodes: done,
        stats: all,
    })
}

/// `log.csv`, as the one-process trainer writes it, and with `plot`
/// `plot.svg` with the held-out scores on it.
fn save_log(
    g: &GraphRun,
    rows: &[super::log::Row],
    evaluator: Option<&super::held_out::Evaluator>,
    plot: bool,
) -> anyhow::Result<()> {
    super::write_atomic(&g.dir.join("log.csv"), &super::log::log_csv(rows)?)?;
    if !plot {
        return Ok(());
    }
    let held_out = evaluator.map_or(&[][..], |e| e.rows());
    super::write_atomic(
        &g.dir.join("plot.svg"),
        super::log::plot(rows, held_out, g.window).as_bytes(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Five restarts within the window are allowed, a sixth is not;
    /// once the first has aged out of the window, one more is.
    #[test]
    fn restarts_count_within_a_window() {
        let t0 = Instant::now();
        let mut r = Restarts::default();
        for k in 0..MAX_RESTARTS {
            assert!(r.allow(t0 + Duration::from_secs(k as u64)), "restart {k}");
        }
        assert!(!r.allow(t0 + Duration::from_secs(60)));
        assert_eq!(r.recent(), MAX_RESTARTS);
        // The first restart's window is over: room for one.
        let later = t0 + RESTART_WINDOW;
        assert!(r.allow(later));
        assert!(!r.allow(later));
        // A child that dies once a day starts again each time.
        let mut daily = Restarts::default();
        for day in 0..30u64 {
            assert!(daily.allow(t0 + Duration::from_secs(86_400 * day)));
        }
        assert_eq!(daily.recent(), 1);
    }

    fn run<'a>(dir: &'a Path, train: TrainConfig) -> GraphRun<'a> {
        GraphRun {
            run: "t",
            dir,
            scenario: "room-10x15",
            mixture: None,
            actors: 3,
            train,
            config: None,
            episodes: 10,
            checkpoint_secs: 30,
            epsilon: EpsilonSchedule::Paper,
            window: 100,
            duration: None,
            progress: None,
            record_every: None,
            log: Vec::new(),
            pin: true,
            listen: None,
            max_actors: common::graph::MAX_ACTORS,
            keep_replay: false,
            eval: None,
        }
    }

    fn value<'a>(args: &'a [String], flag: &str) -> &'a str {
        let k = args
            .iter()
            .position(|a| a == flag)
            .unwrap_or_else(|| panic!("no {flag}"));
        &args[k + 1]
    }

    #[test]
    fn actors_get_the_training_settings() {
        // Once the graph's actors ran their own defaults whatever the
        // training configuration said.
        let mut t = TrainConfig {
            n_step: 5,
            action_noise: 0.3,
            epsilon_start: 0.8,
            epsilon_decay: 0.99,
            epsilon_min: 0.1,
            seed: 7,
            ..TrainConfig::default()
        };
        t.td3.gamma = 0.95;
        let dir = Path::new("/tmp/x");
        let g = run(dir, t);
        let spec = actor_args(&g, 2, Path::new("/tmp/x/planner.toml"), 40);
        let args = spec.to_args();
        for (flag, want) in [
            ("--n-step", "5"),
            ("--gamma", "0.95"),
            ("--action-noise", "0.3"),
            ("--epsilon-start", "0.8"),
            ("--epsilon-decay", "0.99"),
            ("--epsilon-min", "0.1"),
            ("--first-episode", "40"),
            ("--slot", "2"),
            ("--seed", "5"),
            ("--planner", "td3"),
            ("--planner-config", "/tmp/x/planner.toml"),
        ] {
            assert_eq!(value(&args, flag), want, "{flag}");
        }
        let fused = run(
            dir,
            TrainConfig {
                execute: learner_proc::train::Execute::Fusion,
                ..TrainConfig::default()
            },
        );
        assert_eq!(
            value(&actor_args(&fused, 0, dir, 0).to_args(), "--planner"),
            "td3-dwa"
        );
        // Unpaced by default; paced, the rate and the learner's warmup.
        assert!(!args.contains(&"--pace".to_string()));
        let paced = run(
            dir,
            TrainConfig {
                transitions_per_update: Some(3.0),
                warmup: 500,
                ..TrainConfig::default()
            },
        );
        let p = actor_args(&paced, 0, dir, 0).to_args();
        assert_eq!((value(&p, "--pace"), value(&p, "--warmup")), ("3", "500"));
        // What planner-proc reads back is what was meant.
        use clap::Parser;
        let back =
            ActorArgs::parse_from(std::iter::once("planner-proc".into()).chain(args.clone()));
        assert_eq!(back, spec);
    }

    #[test]
    fn the_actors_path_settings_read_back() {
        let mut t = TrainConfig::default();
        t.path.resolution = 0.2;
        let pcfg = common::planner_config::PlannerConfig {
            path: t.path.clone(),
            ..Default::default()
        };
        let dir = std::env::temp_dir().join(format!("td3dwa-graph-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("planner.toml");
        std::fs::write(&f, toml::to_string(&pcfg).unwrap()).unwrap();
        let back = common::planner_config::PlannerConfig::from_file(&f).unwrap();
        assert_eq!(back, pcfg);
        assert_eq!(back.path.resolution, 0.2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
