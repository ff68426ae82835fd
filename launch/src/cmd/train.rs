//! `launch train`: one-process training of the TD3 or the DQN policy, with
//! checkpoints that resume, a CSV log and a plot.
//!
//! ```text
//! launch train                                  # TD3 on room-10x15, the paper's protocol (3300 episodes)
//! launch train --algorithm dqn                  # the DQN for DQN-DWA
//! launch train --run td3 --resume               # continue after a stop
//! launch train --config my-train.toml --episodes 500 --run quick
//! ```
//!
//! A run lives in `runs/NAME/` (NAME defaults to the algorithm):
//!
//! - `checkpoint.bin`: networks, optimiser state, counters and the resolved
//!   configuration (see `common::container`), every `--checkpoint-every`
//!   episodes, at the end and on Ctrl-C;
//! - `policy.bin`: the policy as planners load it (`launch bench --weights`);
//! - `log.csv`: one row per episode;
//! - `plot.svg`: success and collision rates over episodes.
//!
//! Every file is written to a temporary file and renamed.

use crate::trainer::{HeldOut, Trainer};
use anyhow::{Context, bail};
use common::config::ScenarioConfig;
use common::mixture::Mixture;
use learner_proc::train::{Algorithm, TrainConfig};
use planner_proc::actor::EpsilonSchedule;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use super::log::{Row, eval_csv, log_csv, plot, rates, read_eval_log, read_log};
use super::{scenario, write_atomic};

/// Train the TD3 or DQN policy in one process with the paper's protocol;
/// checkpoints that resume, a CSV log, a plot and the policy file go to
/// runs/NAME/.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// td3 (for TD3-DWA and TD3) or dqn (for DQN-DWA). Overrides the
    /// config file's `algorithm`.
    #[arg(long, value_enum)]
    pub algorithm: Option<Algorithm>,
    /// The training scenario: a preset name or a TOML file. Training draws
    /// from its training seeds only. Default: the training file's
    /// `[[scenario]]` mixture if it has one, else room-10x15; a resumed
    /// run: the run's own.
    #[arg(long)]
    pub scenario: Option<String>,
    /// With --resume: train on the scenario (or the mixture) that
    /// --scenario or --config names from now on, although the run trained
    /// on others (without it a mismatch is an error naming both).
    #[arg(long, requires = "resume")]
    pub change_scenario: bool,
    /// Training settings (TOML; see `learner_proc::train::TrainConfig`).
    /// Default: built in (the paper's protocol).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Episodes in all (overrides the config's `episodes`).
    #[arg(long)]
    pub episodes: Option<u64>,
    /// The run's name: its files go to `<runs>/<run>/`. Default: the
    /// algorithm.
    #[arg(long)]
    pub run: Option<String>,
    /// Where runs live.
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Continue the run from its checkpoint (with the checkpoint's
    /// configuration; `--episodes` may raise the total).
    #[arg(long)]
    pub resume: bool,
    /// Episodes between checkpoints (in one process; the graph's learner
    /// checkpoints every 1,000 updates).
    #[arg(long, default_value_t = 50)]
    pub checkpoint_every: u64,
    /// Seconds between checkpoints as well, whatever the count, so that a
    /// slow machine loses at most this much (0: by count only).
    #[arg(long, default_value_t = 30)]
    pub checkpoint_secs: u64,
    /// Episodes the success and collision rates are averaged over, in the
    /// progress line and the plot.
    #[arg(long, default_value_t = 100)]
    pub window: usize,
    /// Train with the process graph instead of in one process: one
    /// simulator, this many actors and one learner over iceoryx2
    /// (`--episodes` then counts the actors' episodes together).
    #[arg(long)]
    pub actors: Option<usize>,
    /// The graph's exploration: each actor runs the paper's schedule, or
    /// Ape-X's constant epsilon for actor i.
    #[arg(long, value_enum, default_value_t = EpsilonSchedule::Paper)]
    pub epsilon: EpsilonSchedule,
    /// Record every Nth episode (the first, the (N+1)-th, ...; with
    /// --actors, of each actor) into `runs/NAME/recordings/`; `launch view
    /// runs/NAME` shows them, following a running graph.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub record_every: Option<u64>,
    /// With --actors: let the scheduler place the processes (by default
    /// the learner has a CPU of its own, the simulator and the actors
    /// share the others).
    #[arg(long)]
    pub no_pin: bool,
    /// With --actors: also serve the run to other hosts over zenoh at
    /// this endpoint, mutual TLS with the run's own certificates
    /// (`10.0.0.5:7447` is `tls/10.0.0.5:7447`; plain `tcp/` only to
    /// loopback, or with --insecure); `launch join` there adds their
    /// actors. Each host of --hosts gets its credentials file,
    /// `runs/NAME/join/HOST.toml`.
    #[arg(long, value_name = "ENDPOINT", requires = "actors")]
    pub listen: Option<String>,
    /// With --listen: the hosts admitted, by name (comma-separated, at
    /// most 16). At a restart, names left out are revoked.
    #[arg(long, value_delimiter = ',', default_values_t = bridge_proc::session::DEFAULT_HOSTS.map(String::from), requires = "listen")]
    pub hosts: Vec<String>,
    /// With --listen: take plain TCP to an address that is not loopback
    /// (weights, settings and transitions cross the network in clear).
    #[arg(long, requires = "listen")]
    pub insecure: bool,
    /// With --listen: another name or address for the learner's
    /// certificate, which must name what hosts dial (the listen address,
    /// unless it is 0.0.0.0, loopback and this machine's host name are
    /// in it already).
    #[arg(long, value_name = "NAME", requires = "listen")]
    pub tls_name: Vec<String>,
    /// With --listen: what each host may send, MiB/s, with a burst of one
    /// second's worth; the rest is dropped on arrival and shown by
    /// `launch status` ("over its rate"). 16 MiB/s is about 48,000
    /// transitions a second of the default observation.
    #[arg(long, value_name = "MIB_PER_S", default_value_t = bridge_proc::inbox::Rate::DEFAULT_MIB_PER_S, value_parser = bridge_proc::inbox::Rate::parse_mib, requires = "listen")]
    pub host_rate: f64,
    /// With --actors: the most actors the graph serves, counting those
    /// `launch attach` adds while it runs.
    #[arg(long, default_value_t = common::graph::MAX_ACTORS)]
    pub max_actors: usize,
    /// With --actors: the learner keeps its replay memory in its
    /// checkpoints, so a learner killed and started again (or a run
    /// resumed) goes on with its memory. A full memory of the default
    /// 1,000,000 transitions adds about 350 MB to each checkpoint.
    #[arg(long, requires = "actors")]
    pub keep_replay: bool,
    /// Every this many updates, score the policy on the held-out seeds
    /// (`--eval-seeds`) as the fused planner it ships in, into
    /// `eval.csv`; `policy.bin` is then the best so far by (goals -
    /// collisions) per held-out episode and `policy-last.bin` the last.
    /// 0 (the default): no held-out evaluation, `policy.bin` is the last.
    /// Through the graph (`--actors`) the launcher scores the learner's
    /// published weights on a thread of its own.
    #[arg(long, value_name = "UPDATES", default_value_t = 0)]
    pub eval_every: u64,
    /// The held-out seeds (evaluation domain; with a mixture, seed k runs
    /// in entry k mod the entries' count). The default range is one no
    /// reported table uses.
    #[arg(long, default_value = "8000..8040")]
    pub eval_seeds: String,
    /// A wall-clock budget: stop at the end of the first episode after
    /// this many seconds of training, save as at the end, and say so (one
    /// process only; `python -m td3dwa.compare_sb3` trains for the same
    /// budget as Stable-Baselines3). `--resume` continues.
    #[arg(long, value_name = "SECONDS", value_parser = positive_seconds, conflicts_with = "actors")]
    pub seconds: Option<f64>,
}

/// `--seconds`: a positive, finite number of seconds.
fn positive_seconds(s: &str) -> Result<f64, String> {
    s.parse::<f64>()
        .ok()
        .filter(|&x| common::check::positive(("--seconds", x)).is_ok())
        .ok_or_else(|| format!("{s:?} is not a positive number of seconds"))
}

/// The files of a run.
struct RunFiles {
    dir: PathBuf,
}

impl RunFiles {
    fn checkpoint(&self) -> PathBuf {
        self.dir.join("checkpoint.bin")
    }
    fn policy(&self) -> PathBuf {
        self.dir.join("policy.bin")
    }
    fn log(&self) -> PathBuf {
        self.dir.join("log.csv")
    }
    fn plot(&self) -> PathBuf {
        self.dir.join("plot.svg")
    }
    fn last_policy(&self) -> PathBuf {
        self.dir.join("policy-last.bin")
    }
    fn eval_log(&self) -> PathBuf {
        self.dir.join("eval.csv")
    }
}

/// The held-out evaluation of a run: its rows so far and the best
/// policy's bytes.
#[derive(Default)]
struct HeldOutRuns {
    every: u64,
    seeds: Vec<u64>,
    rows: Vec<HeldOut>,
    best_policy: Option<Vec<u8>>,
}

/// A training settings file, read and checked; errors name the file.
pub fn load_config(path: &Path) -> anyhow::Result<TrainConfig> {
    let cfg: TrainConfig = common::config::read_toml(path).context("training config")?;
    cfg.validate()
        .with_context(|| format!("{}", path.display()))?;
    Ok(cfg)
}

/// The scenarios the command line asks for: `--scenario`, or the
/// training file's `[[scenario]]` entries, each with the training file's
/// `[reward]` if it has one; `None` when it names neither.
fn requested_mixture(args: &Args, cfg: &TrainConfig) -> anyhow::Result<Option<Mixture>> {
    named_mixture(args, cfg)?
        .map(|m| with_reward(m, args, cfg))
        .transpose()
}

/// `mixture` with the training file's `[reward]` in every entry, checked.
fn with_reward(mixture: Mixture, args: &Args, cfg: &TrainConfig) -> anyhow::Result<Mixture> {
    let Some(r) = &cfg.reward else {
        return Ok(mixture);
    };
    let m = mixture.map(|c| ScenarioConfig {
        reward: r.clone(),
        ..c.clone()
    });
    let origin = args
        .config
        .as_deref()
        .map_or("the training settings".into(), |p| p.display().to_string());
    m.validate(&origin)
        .with_context(|| format!("{origin}: [reward]"))?;
    Ok(m)
}

/// The default training scenario, room-10x15, with the training file's
/// `[reward]`.
fn default_mixture(args: &Args, cfg: &TrainConfig) -> anyhow::Result<Mixture> {
    with_reward(Mixture::single(ScenarioConfig::room_10x15()), args, cfg)
}

fn named_mixture(args: &Args, cfg: &TrainConfig) -> anyhow::Result<Option<Mixture>> {
    match (&args.scenario, cfg.scenario.is_empty()) {
        (Some(name), true) => Ok(Some(Mixture::single(scenario(name)?))),
        (Some(name), false) => bail!(
            "--scenario {name} and the [[scenario]] entries of {}: name the scenarios in one place",
            args.config
                .as_deref()
                .map_or("the training file".into(), |p| p.display().to_string())
        ),
        (None, false) => {
            let origin = args
                .config
                .as_deref()
                .map_or("the training settings".into(), |p| p.display().to_string());
            let base = args.config.as_deref().and_then(Path::parent);
            Ok(Some(
                Mixture::resolve(&cfg.scenario, base, &origin)
                    .with_context(|| format!("{origin}: [[scenario]]"))?,
            ))
        }
        (None, true) => Ok(None),
    }
}

/// A resumed run goes on with its own scenarios: another request is an
/// error naming both, unless `change` (`--change-scenario`) allows it.
/// Returns the mixture to switch to, if any.
fn check_resumed_mixture(
    run: &Mixture,
    requested: Option<Mixture>,
    change: bool,
    dir: &Path,
) -> anyhow::Result<Option<Mixture>> {
    match requested {
        Some(m) if m != *run => {
            if change {
                eprintln!(
                    "--change-scenario: {} trained on {}; from now on {}",
                    dir.display(),
                    run.describe(),
                    m.describe()
                );
                Ok(Some(m))
            } else {
                bail!(
                    "--resume: {} trained on {}, but this command names {}; \
                     pass --change-scenario to train on the new one from here, \
                     or leave --scenario and [[scenario]] out to go on as before",
                    dir.display(),
                    run.describe(),
                    m.describe()
                )
            }
        }
        Some(_) | None if change => bail!(
            "--change-scenario: the command names no other scenario than the run's ({})",
            run.describe()
        ),
        _ => Ok(None),
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.checkpoint_every > 0,
        "--checkpoint-every must be at least 1"
    );
    anyhow::ensure!(args.window > 0, "--window must be at least 1");
    let eval_seeds = common::config::parse_seeds(&args.eval_seeds)
        .map_err(|e| anyhow::anyhow!("--eval-seeds: {e}"))?;
    anyhow::ensure!(
        !eval_seeds.is_empty() && eval_seeds.len() <= 10_000,
        "--eval-seeds {}: 1..=10000 seeds",
        args.eval_seeds
    );
    let algorithm = args.algorithm;
    let mut cfg = match &args.config {
        Some(p) => load_config(p)?,
        None => TrainConfig::default(),
    };
    if let Some(a) = algorithm {
        cfg.algorithm = a;
    }
    let name = args
        .run
        .clone()
        .unwrap_or_else(|| cfg.algorithm.as_str().to_string());
    // The name also prefixes the graph's iceoryx2 services.
    common::graph::check_run_name(&name)?;
    let files = RunFiles {
        dir: args.runs.join(&name),
    };
    let requested = requested_mixture(&args, &cfg)?;
    if let Some(actors) = args.actors {
        // As in one process: an earlier graph run continues only with
        // --resume (the learner from learner.bin, the log after its rows)
        // and on its own scenarios (`mixture.toml`) unless told otherwise.
        let learner = files.dir.join("learner.bin");
        let mixture_file = files.dir.join("mixture.toml");
        let mut mixture = match &requested {
            Some(m) => m.clone(),
            None => default_mixture(&args, &cfg)?,
        };
        let log = if args.resume {
            if mixture_file.exists() {
                let run = Mixture::from_toml_file(&mixture_file)?;
                mixture = check_resumed_mixture(&run, requested, args.change_scenario, &files.dir)?
                    .unwrap_or(run);
            }
            read_log(&files.log(), u64::MAX)?
        } else {
            if learner.exists() || files.log().exists() {
                bail!(
                    "{} holds a run: pass --resume to continue it, or --run NAME to start another",
                    files.dir.display()
                );
            }
            Vec::new()
        };
        anyhow::ensure!(
            mixture.len() == 1 || args.listen.is_none(),
            "--listen: joining hosts train on one scenario; a mixture ({}) is not served to them yet",
            mixture.describe()
        );
        if let Some(e) = &args.listen {
            let endpoint = bridge_proc::session::with_scheme(e);
            let t =
                bridge_proc::session::transport(&endpoint, args.insecure).context("--listen")?;
            if t == bridge_proc::session::Transport::Insecure {
                eprintln!("{}", bridge_proc::session::INSECURE_WARNING);
            }
        }
        std::fs::create_dir_all(&files.dir)
            .with_context(|| format!("creating {}", files.dir.display()))?;
        write_atomic(
            &mixture_file,
            mixture
                .to_toml()
                .context("the run's scenarios as TOML")?
                .as_bytes(),
        )?;
        // The actors (and `launch attach`) need the robot, the control
        // period and the episode length: the first entry's, by its preset
        // name when it is one unchanged, else as a file in the run folder.
        let first = mixture.first();
        let actors_scenario = if ScenarioConfig::preset(&first.name).is_ok_and(|p| p == *first) {
            first.name.clone()
        } else {
            let path = files.dir.join("scenario.toml");
            write_atomic(&path, first.to_toml().as_bytes())?;
            path.display().to_string()
        };
        // The launcher scores the learner's weights (`held_out`).
        let eval = match args.eval_every {
            0 => None,
            every => Some(super::held_out::GraphEval {
                every,
                seeds: eval_seeds,
                mixture: mixture.clone(),
                rows: if args.resume {
                    read_eval_log(&files.eval_log(), u64::MAX)?
                } else {
                    Vec::new()
                },
            }),
        };
        return super::graph::run(super::graph::GraphRun {
            run: &name,
            dir: &files.dir,
            scenario: &actors_scenario,
            mixture: Some(&mixture_file),
            actors,
            train: cfg.clone(),
            config: args.config.as_deref(),
            episodes: args.episodes.unwrap_or(cfg.episodes),
            checkpoint_secs: args.checkpoint_secs,
            epsilon: args.epsilon,
            window: args.window,
            duration: None,
            progress: Some("train"),
            record_every: args.record_every,
            log,
            pin: !args.no_pin,
            listen: args.listen.as_ref().map(|e| super::graph::Listen {
                endpoint: bridge_proc::session::with_scheme(e),
                hosts: args.hosts.clone(),
                insecure: args.insecure,
                tls_names: args.tls_name.clone(),
                host_rate: args.host_rate,
            }),
            max_actors: args.max_actors,
            keep_replay: args.keep_replay,
            eval,
        })
        .map(|_| ());
    }
    // As the graph's learner does (see `flush_denormals`).
    learner_proc::train::flush_denormals();
    let ck = files.checkpoint();
    let (mut trainer, mut rows) = if args.resume {
        let bytes =
            std::fs::read(&ck).with_context(|| format!("--resume: reading {}", ck.display()))?;
        let mut t = Trainer::resume(&bytes).with_context(|| format!("{}", ck.display()))?;
        if let Some(a) = algorithm {
            anyhow::ensure!(
                a == t.cfg.algorithm,
                "--algorithm {} but {} holds a {} run",
                a.as_str(),
                ck.display(),
                t.cfg.algorithm.as_str()
            );
        }
        if let Some(n) = args.episodes {
            t.cfg.episodes = n;
        }
        if let Some(m) =
            check_resumed_mixture(t.mixture(), requested, args.change_scenario, &files.dir)?
        {
            t.cfg.scenario = cfg.scenario.clone();
            t.change_mixture(m)
                .with_context(|| format!("run {}", files.dir.display()))?;
        }
        let rows = read_log(&files.log(), t.episodes_done())?;
        eprintln!(
            "resuming {} at episode {} of {} (the replay memory refills first)",
            ck.display(),
            t.episodes_done(),
            t.cfg.episodes
        );
        (t, rows)
    } else {
        if ck.exists() {
            bail!(
                "{} exists: pass --resume to continue that run, or --run NAME to start another",
                ck.display()
            );
        }
        if let Some(n) = args.episodes {
            cfg.episodes = n;
        }
        let mixture = requested.unwrap_or_else(|| Mixture::single(ScenarioConfig::room_10x15()));
        let t = Trainer::on_mixture(mixture, cfg).context("starting training")?;
        (t, Vec::new())
    };

    let mut held_out = HeldOutRuns {
        every: args.eval_every,
        seeds: eval_seeds,
        ..Default::default()
    };
    if args.eval_every > 0 {
        held_out.rows = read_eval_log(&files.eval_log(), trainer.episodes_done())?;
        if trainer.best.is_some() {
            // The best policy of the run so far is its policy.bin.
            held_out.best_policy = Some(std::fs::read(files.policy()).with_context(|| {
                format!(
                    "--resume: the best policy so far, {}",
                    files.policy().display()
                )
            })?);
        }
    }
    let mut next_eval = match args.eval_every {
        0 => u64::MAX,
        k => (trainer.agent.updates() / k + 1) * k,
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    let total = trainer.cfg.episodes;
    let scenario_name = trainer.mixture().describe();
    eprintln!(
        "training {} on {} for {} episodes into {}",
        trainer.cfg.algorithm.as_str(),
        scenario_name,
        total,
        files.dir.display()
    );
    let started = Instant::now();
    let mut schedule = learner_proc::checkpoint::Schedule::new(
        args.checkpoint_every,
        (args.checkpoint_secs > 0).then(|| std::time::Duration::from_secs(args.checkpoint_secs)),
        trainer.episodes_done(),
        started,
    );
    let progress = crate::progress::Progress::new(
        &format!(
            "{} {}",
            trainer.cfg.algorithm.as_str(),
            trainer.mixture().label()
        ),
        total,
        "episodes",
    );
    let mut steps_since = 0u64;
    let mut updates_then = trainer.agent.updates();
    let mut since = Instant::now();
    let mut shown = String::new();
    let budget = args.seconds.map(std::time::Duration::from_secs_f64);
    let mut out_of_time = false;
    while trainer.episodes_done() < total && !stop.load(Ordering::SeqCst) {
        if budget.is_some_and(|b| started.elapsed() >= b) {
            out_of_time = true;
            break;
        }
        let t0 = Instant::now();
        let record = args
            .record_every
            .is_some_and(|n| trainer.episodes_done().is_multiple_of(n));
        let (log, rec) = trainer
            .episode(record)
            .with_context(|| format!("run {}", files.dir.display()))?;
        if let Some(rec) = rec {
            let path = files.dir.join("recordings").join(format!(
                "episode{:06}-{}.mcap",
                log.episode, rec.info.planner
            ));
            let bytes = rec
                .to_mcap()
                .with_context(|| format!("encoding {}", path.display()))?;
            super::write_atomic(&path, &bytes)?;
        }
        let secs = t0.elapsed().as_secs_f64();
        steps_since += log.steps as u64;
        rows.push(Row {
            updates_per_s: if secs > 0.0 {
                log.updates as f64 / secs
            } else {
                0.0
            },
            log,
        });
        if trainer.agent.updates() >= next_eval {
            let h = trainer
                .held_out(&held_out.seeds)
                .with_context(|| format!("run {}", files.dir.display()))?;
            if h.beats(trainer.best.as_ref()) {
                trainer.best = Some(h);
                held_out.best_policy = Some(trainer.agent.policy_bytes(
                    &trainer.cfg,
                    format!(
                        "{}; best held-out score {:.3}",
                        provenance(&trainer),
                        h.score()
                    ),
                )?);
            }
            progress.println(h.line(trainer.best.as_ref()));
            held_out.rows.push(h);
            next_eval = (trainer.agent.updates() / held_out.every + 1) * held_out.every;
        }
        let done = trainer.episodes_done();
        if schedule.due(done, Instant::now()) || done == total {
            save(&trainer, &files, &rows, &held_out, args.window)?;
            schedule.saved(done, Instant::now());
        }
        // The rates over the last second or more.
        if since.elapsed().as_secs_f64() >= 1.0 || shown.is_empty() {
            let secs = since.elapsed().as_secs_f64();
            let updates = trainer.agent.updates();
            shown = format!(
                "{:.0} env steps/s  {:.0} updates/s",
                steps_since as f64 / secs,
                (updates - updates_then) as f64 / secs
            );
            steps_since = 0;
            updates_then = updates;
            since = Instant::now();
        }
        let (success, collision) = rates(&rows, args.window);
        progress.set(
            done,
            format!(
                "success {success:.2}  collision {collision:.2}  epsilon {:.3}  memory {}  updates {}  {shown}",
                trainer.epsilon,
                trainer.memory.len(),
                trainer.agent.updates(),
            ),
        );
    }
    progress.finish(format!(
        "{} episodes, {} updates",
        trainer.episodes_done(),
        trainer.agent.updates()
    ));
    save(&trainer, &files, &rows, &held_out, args.window)?;
    if stop.load(Ordering::SeqCst) || out_of_time {
        eprintln!(
            "stopped at episode {}{}; `launch train --run {name} --resume` continues",
            trainer.episodes_done(),
            if out_of_time {
                format!(
                    " after the {} s of --seconds",
                    args.seconds.unwrap_or_default()
                )
            } else {
                String::new()
            }
        );
    }
    eprintln!(
        "wrote {} and {} ({:.0} s)",
        files.policy().display(),
        files.checkpoint().display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// How a run's policy files say where they came from.
fn provenance(trainer: &Trainer) -> String {
    format!(
        "launch train: {} on {}, {} episodes, {} updates",
        trainer.cfg.algorithm.as_str(),
        trainer.mixture().describe(),
        trainer.episodes_done(),
        trainer.agent.updates()
    )
}

fn save(
    trainer: &Trainer,
    files: &RunFiles,
    rows: &[Row],
    held_out: &HeldOutRuns,
    window: usize,
) -> anyhow::Result<()> {
    let policy = trainer
        .agent
        .policy_bytes(&trainer.cfg, provenance(trainer))?;
    let ck = trainer.checkpoint()?;
    // The best policy first, then the checkpoint that names its score: a
    // crash between the two leaves a best policy the checkpoint does not
    // know yet, never the other way round.
    match &held_out.best_policy {
        Some(best) => {
            common::container::write_durable(&files.policy(), best)?;
            common::container::write_durable(&files.last_policy(), &policy)?;
        }
        None => common::container::write_durable(&files.policy(), &policy)?,
    }
    if held_out.every > 0 {
        write_atomic(&files.eval_log(), &eval_csv(&held_out.rows)?)?;
    }
    common::container::write_durable(&files.checkpoint(), &ck)?;
    write_atomic(&files.log(), &log_csv(rows)?)?;
    write_atomic(&files.plot(), plot(rows, &held_out.rows, window).as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A resumed run keeps its scenarios; another one named is an error
    /// naming both, unless `--change-scenario`, which needs another one.
    #[test]
    fn a_resumed_run_changes_its_scenarios_only_when_told() {
        let run = Mixture::single(ScenarioConfig::room_10x15());
        let other = Mixture::single(scenario("room-25x25-actors").unwrap());
        let dir = Path::new("runs/x");
        assert_eq!(check_resumed_mixture(&run, None, false, dir).unwrap(), None);
        assert_eq!(
            check_resumed_mixture(&run, Some(run.clone()), false, dir).unwrap(),
            None
        );
        let err = check_resumed_mixture(&run, Some(other.clone()), false, dir)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("room-10x15")
                && err.contains("room-25x25-actors")
                && err.contains("--change-scenario"),
            "{err}"
        );
        assert_eq!(
            check_resumed_mixture(&run, Some(other.clone()), true, dir).unwrap(),
            Some(other)
        );
        for same in [None, Some(run.clone())] {
            let err = check_resumed_mixture(&run, same, true, dir)
                .unwrap_err()
                .to_string();
            assert!(err.contains("no other scenario"), "{err}");
        }
    }

    /// `--scenario` and a training file's `[[scenario]]` entries do not
    /// mix; the entries' files are read from the training file's folder.
    #[test]
    fn the_scenarios_come_from_one_place() {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            args: Args,
        }
        let dir = std::env::temp_dir().join(format!("td3dwa-train-mix-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        let mut corridor = ScenarioConfig::room_10x15();
        corridor.name = "narrow".into();
        corridor.room.width = 4.0;
        corridor.obstacles.count = 2;
        std::fs::write(dir.join("sub/narrow.toml"), corridor.to_toml()).unwrap();
        let file = dir.join("mix.toml");
        std::fs::write(
            &file,
            "[[scenario]]\nname = \"room-10x15\"\nweight = 3\n\
             [[scenario]]\nname = \"sub/narrow.toml\"\n",
        )
        .unwrap();
        let cfg = load_config(&file).unwrap();
        let parse = |extra: &[&str]| {
            let mut argv = vec!["train", "--config", file.to_str().unwrap()];
            argv.extend(extra);
            Cli::parse_from(argv).args
        };
        let m = requested_mixture(&parse(&[]), &cfg).unwrap().unwrap();
        assert_eq!(
            m.signature(),
            [("room-10x15".to_string(), 3.0), ("narrow".to_string(), 1.0)]
        );
        let err = requested_mixture(&parse(&["--scenario", "room-25x25"]), &cfg)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("one place") && err.contains("mix.toml"),
            "{err}"
        );
        // A missing entry names the training file and the entry.
        std::fs::write(&file, "[[scenario]]\nname = \"sub/none.toml\"\n").unwrap();
        let cfg = load_config(&file).unwrap();
        let err = format!("{:#}", requested_mixture(&parse(&[]), &cfg).unwrap_err());
        assert!(err.contains("mix.toml") && err.contains("none"), "{err}");
        // Without either: none requested (room-10x15 or the run's own).
        assert!(
            requested_mixture(&parse(&[]), &TrainConfig::default())
                .unwrap()
                .is_none()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Every configuration file the repository ships reads and validates:
    /// the training settings of the shipped weights, the scenarios off the
    /// benchmark and the planner settings the benchmark's tables use.
    #[test]
    fn the_shipped_configuration_files_read() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let files = |dir: &str| -> Vec<PathBuf> {
            let mut v: Vec<PathBuf> = std::fs::read_dir(root.join(dir))
                .unwrap()
                .map(|e| e.unwrap().path())
                .filter(|p| p.extension().is_some_and(|e| e == "toml"))
                .collect();
            v.sort();
            v
        };
        let train = files("train");
        assert!(train.len() >= 2, "{train:?}");
        for f in &train {
            let cfg = load_config(f).unwrap_or_else(|e| panic!("{}: {e:#}", f.display()));
            // A mixture's entries resolve, from the file's folder.
            if !cfg.scenario.is_empty() {
                let m = Mixture::resolve(&cfg.scenario, f.parent(), &f.display().to_string())
                    .unwrap_or_else(|e| panic!("{}: {e:#}", f.display()));
                assert_eq!(m.len(), cfg.scenario.len());
            }
            let name = f.file_stem().and_then(|n| n.to_str()).unwrap_or_default();
            match name {
                // The paper's protocol on one room, 4 nearest pedestrians.
                "td3" | "dqn" => assert_eq!(cfg.encoding.pedestrians, 4, "{name}"),
                // The paper's protocol through the graph, rate limited.
                "graph2" => assert_eq!(cfg.transitions_per_update, Some(3.5)),
                // The mixtures cover both sizes, visible and actors.
                "mixture-td3" | "mixture-dqn" | "mixture-td3-ttc" => {
                    let names: Vec<&str> = cfg.scenario.iter().map(|e| e.name.as_str()).collect();
                    for preset in [
                        "room-10x15",
                        "room-25x25",
                        "room-10x15-actors",
                        "room-25x25-actors",
                    ] {
                        assert!(names.contains(&preset), "{name}: {names:?}");
                    }
                    assert!(cfg.reward.as_ref().is_some_and(|r| r.ttc < 0.0), "{name}");
                    assert_eq!(cfg.transitions_per_update, Some(8.0), "{name}");
                    let ttc = cfg.encoding.order == common::encoding::PedestrianOrder::Ttc;
                    let distance_order = name == "mixture-td3";
                    assert_eq!(ttc && cfg.encoding.relative, !distance_order, "{name}");
                }
                _ => {}
            }
        }
        let scenarios = files("scenarios");
        assert!(scenarios.len() >= 6, "{scenarios:?}");
        for f in &scenarios {
            let s = common::config::ScenarioConfig::from_file(f)
                .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            assert_eq!(
                Some(s.name.as_str()),
                f.file_stem().and_then(|n| n.to_str()),
                "a scenario file is named after its scenario"
            );
        }
        for f in files("planners") {
            common::planner_config::PlannerConfig::from_file(&f)
                .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        }
    }

    /// The weights in `weights/` are what their recipes train: the
    /// network and the observation of `launch/train/mixture-td3-ttc.toml`
    /// and `mixture-dqn.toml`, and a provenance that names a mixture run.
    #[test]
    fn the_shipped_weights_come_from_their_recipes() {
        use common::nets::{PolicyKind, policy_from_bytes};
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("train");
        for (kind, file) in [
            (PolicyKind::Td3, "mixture-td3-ttc.toml"),
            (PolicyKind::Dqn, "mixture-dqn.toml"),
        ] {
            let cfg = load_config(&root.join(file)).unwrap();
            let (header, _) = policy_from_bytes(super::super::bench::shipped(kind)).unwrap();
            assert_eq!(header.kind, kind, "{file}");
            assert_eq!(header.encoding, cfg.encoding, "{file}");
            let hidden = match kind {
                PolicyKind::Td3 => cfg.td3.hidden,
                PolicyKind::Dqn => cfg.dqn.hidden,
            };
            assert_eq!(header.hidden, hidden, "{file}");
            assert!(
                header.provenance.contains("mixture"),
                "{file}: {}",
                header.provenance
            );
        }
    }
}
