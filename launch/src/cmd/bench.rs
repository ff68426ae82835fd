//! `launch bench`: the paper's Table I/II, measured.
//!
//! ```text
//! launch bench                                    # all five planners on both rooms, 100 test episodes each, on every CPU
//! launch bench --jobs 1                           # one episode at a time: planning times of a quiet machine
//! launch bench --planners dwa,td3-dwa --weights runs/td3   # a freshly trained policy
//! launch bench --planners dwa --episodes 20 --json out/bench.json
//! launch bench --scenario my-room.toml --seed-start 5000
//! launch bench --episodes 1000                    # 1000 distinct test seeds per room
//! launch bench --report out/bench.md              # the Markdown tables, with this command
//! launch bench --report docs/benchmark.md#paper    # in place, between the file's markers
//! ```
//!
//! Rates come with 95% Wilson intervals; every planner but DWA is
//! compared with DWA on the same seeds by an exact McNemar test, for
//! collisions and for successes. Episodes run on `--jobs` threads
//! ([`crate::eval::evaluate_parallel`]); the figures do not depend on
//! how many. Each scenario's table is printed as soon as its episodes are
//! done; progress goes to stderr.

use crate::eval::{EpisodeResult, EvalOutcome, Label, Summary, summarize};
use anyhow::Context;
use common::config::ScenarioConfig;
use common::nets::PolicyKind;
use common::planner_config::{PedestrianSource, PlannerConfig};
use planner_proc::learned::Policy;
use planner_proc::record::Recording;
use planner_proc::{Planner, PlannerName};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The policies shipped in `weights/`, built into the binary, so that a
/// copied `launch` finds them wherever it runs.
pub fn shipped(kind: PolicyKind) -> &'static [u8] {
    match kind {
        PolicyKind::Td3 => include_bytes!("../../../weights/td3.policy"),
        PolicyKind::Dqn => include_bytes!("../../../weights/dqn.policy"),
    }
}

/// Where the planners that need a trained policy find it.
#[derive(Debug, Clone, clap::Args)]
pub struct WeightsArgs {
    /// Folder with `td3.policy` (TD3-DWA, TD3) and `dqn.policy` (DQN-DWA),
    /// or a `launch train` run folder (its `policy.bin`). Default: the
    /// weights shipped in the repository's `weights/`, built into this
    /// binary.
    #[arg(long)]
    pub weights: Option<PathBuf>,
}

impl WeightsArgs {
    /// The policy file for `kind` under `--weights`; `None` for the
    /// shipped one.
    fn file(&self, kind: PolicyKind) -> Option<PathBuf> {
        let algorithm = kind.as_str();
        let dir = self.weights.as_ref()?;
        let run = dir.join("policy.bin");
        Some(if run.exists() {
            run
        } else {
            dir.join(format!("{algorithm}.policy"))
        })
    }

    /// The policy file for `kind`: under `--weights`, or the shipped one
    /// written into `dir` (for processes that read a file).
    pub fn file_in(&self, kind: PolicyKind, dir: &Path) -> anyhow::Result<PathBuf> {
        match self.file(kind) {
            Some(path) => Ok(path),
            None => {
                let path = dir.join(format!("shipped-{}.policy", kind.as_str()));
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
                common::container::write_atomic(&path, shipped(kind))?;
                Ok(path)
            }
        }
    }

    /// The policy for `kind`: under `--weights`, or the shipped one.
    pub fn load(&self, kind: PolicyKind) -> anyhow::Result<Policy> {
        let algorithm = kind.as_str();
        let (policy, from) = match self.file(kind) {
            Some(path) => {
                let policy = Policy::from_file(&path).with_context(|| {
                    format!("loading the {algorithm} policy (train one with `launch train --algorithm {algorithm}`)")
                })?;
                (policy, path.display().to_string())
            }
            None => (
                Policy::from_bytes(shipped(kind))
                    .with_context(|| format!("the shipped {algorithm} policy"))?,
                format!("the shipped {algorithm} policy"),
            ),
        };
        anyhow::ensure!(
            policy.kind() == kind,
            "{from} holds a {} policy, a {algorithm} one is needed here",
            policy.kind().as_str()
        );
        Ok(policy)
    }
}

/// Benchmark planners on the test episodes of each scenario and print the
/// paper's table; also written to CSV and JSON.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Preset name or TOML file; repeat for several. Default: the paper's
    /// rooms on Gazebo-like actors (`room-10x15-actors`,
    /// `room-25x25-actors`: Tables I and II), then `room-10x15` (visible
    /// pedestrians, for success and time).
    #[arg(long = "scenario")]
    pub scenarios: Vec<String>,
    /// Test episodes per scenario and planner, each on its own seed.
    /// Default: all of the scenario's evaluation seeds (`[seeds]`: 100
    /// unless it says otherwise); more continue its range of seeds.
    #[arg(long)]
    pub episodes: Option<u64>,
    /// First test seed; the episodes then use consecutive seeds. Default:
    /// the scenario's own evaluation seeds. (Evaluation seeds live in their
    /// own domain: no training episode ever uses one.)
    #[arg(long)]
    pub seed_start: Option<u64>,
    /// Comma-separated planners (td3 and dqn: the policy's command
    /// executed; gap: a reactive gap follower).
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_values_t = [
            PlannerName::Dwa,
            PlannerName::Teb,
            PlannerName::DqnDwa,
            PlannerName::Td3Dwa,
            PlannerName::Td3,
            PlannerName::Search,
        ]
    )]
    pub planners: Vec<PlannerName>,
    /// Where the planners' pedestrians come from: the simulator's list of
    /// those in sight (oracle), or the planners' tracker on the scans
    /// (tracked). Several: each planner runs with each, its rows labelled
    /// by source. Default: the planner settings' `pedestrians`.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub pedestrians: Vec<PedestrianSource>,
    /// The planners every other one is compared with, seed by seed (the
    /// exact McNemar test on collisions and on successes): each baseline's
    /// first row in a scenario. Several give a column pair each.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "dwa")]
    pub against: Vec<PlannerName>,
    /// Leave out the clairvoyant bound that runs beside the planners where
    /// the pedestrians do not see the robot (the floor under each table).
    #[arg(long)]
    pub no_floor: bool,
    /// The bounds of limited foresight run beside the full bound: each
    /// knows the crowd's true future this many seconds ahead and predicts
    /// it at constant velocity beyond, a row `bound (tau = X s)` each,
    /// and the floor line sums them up as a curve (collisions against
    /// foresight). At most 4 s, the bound's horizon.
    #[arg(
        long,
        value_delimiter = ',',
        default_values_t = [0.0, 0.5, 1.0, 2.0],
        value_parser = foresight_seconds,
        allow_negative_numbers = true,
        conflicts_with = "no_foresight",
    )]
    pub foresight: Vec<f32>,
    /// Leave out the bounds of limited foresight (the full bound stays).
    #[arg(long)]
    pub no_foresight: bool,
    #[command(flatten)]
    pub weights: WeightsArgs,
    /// Planner settings (TOML: [path], [dwa], [teb], [tracker], [search]).
    /// Default: built in.
    #[arg(long)]
    pub planner_config: Option<PathBuf>,
    /// Episodes run at the same time, each on a thread of its own.
    /// The results are the same for any count; planning times measured
    /// with more than one job say so in the table's header (`--jobs 1`
    /// for planning times on a quiet machine). Default: the CPUs this
    /// process may use.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run the episodes through the process graph (one `sim-proc`,
    /// `--actors` eval actors over iceoryx2) instead of in this process.
    /// The results are the same for the same seeds; only planning times
    /// differ.
    #[arg(long)]
    pub graph: bool,
    /// Eval actors with `--graph`; the seeds are dealt to them in turn.
    /// Default: `--jobs` (at most the graph's limit of actors).
    #[arg(long, value_parser = super::actor_count)]
    pub actors: Option<usize>,
    /// Record every episode into DIR as MCAP
    /// (`<scenario>-seed<N>-<planner>.mcap`; see `launch view`). Planning
    /// times then include listing the candidates. One process only.
    #[arg(long, value_name = "DIR", conflicts_with = "graph")]
    pub record: Option<PathBuf>,
    /// Write the results as JSON to FILE. With neither `--json` nor
    /// `--csv`, both go to `out/bench.json` and `out/bench.csv`.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Write the results as CSV to FILE (one line per scenario and
    /// planner).
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Also write the tables as Markdown, with the command that produced
    /// them. `FILE.md#NAME` replaces only what lies between the lines
    /// `<!-- bench-report:NAME -->` and `<!-- /bench-report:NAME -->` of
    /// an existing file (how the tables of README.md and docs/benchmark.md
    /// are regenerated).
    #[arg(long, value_name = "FILE.md[#NAME]")]
    pub report: Option<String>,
}

/// A `--foresight` value: seconds within 0..=the bound's horizon.
fn foresight_seconds(s: &str) -> Result<f32, String> {
    let tau: f32 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number of seconds"))?;
    let horizon = planner_proc::clairvoyant::HORIZON_S;
    if !(0.0..=horizon).contains(&tau) {
        return Err(format!(
            "{tau} s: the foresight lies within 0 and the bound's horizon, {horizon} s"
        ));
    }
    Ok(tau)
}

pub fn make(
    name: PlannerName,
    cfg: &ScenarioConfig,
    pcfg: &PlannerConfig,
    weights: &WeightsArgs,
) -> anyhow::Result<Box<dyn Planner>> {
    let policy = match name.policy_kind() {
        Some(kind) => Some(weights.load(kind)?),
        None => None,
    };
    Ok(planner_proc::by_name(
        name,
        &cfg.robot,
        cfg.episode.dt,
        pcfg,
        policy,
    )?)
}

fn fmt(x: f32, digits: usize) -> String {
    if x.is_finite() {
        format!("{x:.digits$}")
    } else {
        "-".into()
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut printed = String::new();
    // Each scenario's table as soon as its episodes are done.
    let summaries = summaries_each(&args, |scenario| {
        let table = tables(scenario, &args.against);
        print!("{table}");
        let _ = std::io::stdout().flush();
        printed += &table;
    })?;
    for path in write_outputs(&args, &summaries)? {
        eprintln!("wrote {}", path.display());
    }
    if let Some(spec) = &args.report {
        write_report(spec, &printed)?;
        eprintln!("wrote the report to {spec}");
    }
    if let Some(dir) = &args.record {
        // Beside the recordings, for the viewer's plots.
        let json = serde_json::to_string_pretty(&summaries)?;
        super::write_atomic(&dir.join("bench.json"), json.as_bytes())?;
        eprintln!(
            "wrote the recordings and bench.json to {} (launch view {0})",
            dir.display()
        );
    }
    Ok(())
}

/// The benchmark's figures, one [`Summary`] per scenario and planner
/// (what `launch bench` prints as tables and writes to JSON and CSV),
/// with the recordings of `--record` written; nothing else is written.
pub fn summaries(args: &Args) -> anyhow::Result<Vec<Summary>> {
    summaries_each(args, |_| {})
}

/// One planner with one pedestrian source: a row of a scenario's table.
#[derive(Clone)]
struct Row {
    name: PlannerName,
    pcfg: PlannerConfig,
    /// The row's name: the planner's, with its source where several ran
    /// or it is not the simulator's list.
    label: Label,
    /// What the row is: a planner, the full bound or a bound of limited
    /// foresight.
    role: Role,
}

impl Row {
    /// The row's planner for `cfg`.
    fn planner(
        &self,
        cfg: &ScenarioConfig,
        weights: &WeightsArgs,
    ) -> anyhow::Result<Box<dyn Planner>> {
        match self.role {
            Role::Foresight(tau) => Ok(Box::new(
                planner_proc::clairvoyant::Clairvoyant::with_foresight(
                    &cfg.robot,
                    cfg.episode.dt,
                    tau,
                ),
            )),
            Role::Planner | Role::Bound => make(self.name, cfg, &self.pcfg, weights),
        }
    }
}

/// What a row of a table is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Role {
    /// A planner.
    Planner,
    /// The clairvoyant bound: the floor.
    Bound,
    /// The bound knowing the crowd's true future this many seconds ahead.
    Foresight(f32),
}

/// [`summaries`], handing each scenario's summaries to `scenario` as soon
/// as its episodes are done.
pub fn summaries_each(
    args: &Args,
    mut scenario: impl FnMut(&[Summary]),
) -> anyhow::Result<Vec<Summary>> {
    anyhow::ensure!(args.episodes != Some(0), "--episodes must be at least 1");
    let jobs = args.jobs.unwrap_or_else(crate::eval::available_jobs);
    anyhow::ensure!(jobs >= 1, "--jobs must be at least 1");
    // The graph's actors: as many as jobs, within what a graph serves.
    let actors = args.actors.unwrap_or(jobs.min(common::graph::MAX_ACTORS));
    let pcfg = match &args.planner_config {
        Some(p) => PlannerConfig::from_file(p)?,
        None => PlannerConfig::default(),
    };
    let names = super::scenario_names(&args.scenarios, &common::config::BENCH_PRESETS);
    let scenarios: Vec<ScenarioConfig> = names
        .iter()
        .map(|n| super::scenario(n))
        .collect::<Result<_, _>>()?;
    // Check every planner name before any work.
    for &p in &args.planners {
        make(p, &scenarios[0], &pcfg, &args.weights)?;
    }
    let sources = match args.pedestrians.as_slice() {
        [] => vec![pcfg.pedestrians],
        s => s.to_vec(),
    };
    let rows: Vec<Row> = args
        .planners
        .iter()
        .flat_map(|&name| sources.iter().map(move |&s| (name, s)))
        .map(|(name, source)| Row {
            name,
            pcfg: PlannerConfig {
                pedestrians: source,
                ..pcfg.clone()
            },
            label: match source {
                PedestrianSource::Oracle if sources.len() == 1 => name.as_str().into(),
                s => Label::noted(name.as_str(), s.as_str()),
            },
            role: if name == PlannerName::Clairvoyant {
                Role::Bound
            } else {
                Role::Planner
            },
        })
        .collect();
    // The clairvoyant bound needs the crowd's future: a crowd blind to the
    // robot, replayed in this process.
    if args.planners.contains(&PlannerName::Clairvoyant) {
        anyhow::ensure!(
            !args.graph,
            "planner clairvoyant: the bound runs in one process only (leave out --graph)"
        );
        if let Some(c) = scenarios.iter().find(|c| c.pedestrians.robot_visible) {
            anyhow::bail!(
                "planner clairvoyant: scenario `{}`'s pedestrians see the robot, so their future \
                 depends on it and there is no bound to give (robot_visible = false has one)",
                c.name
            );
        }
    }
    let mut summaries: Vec<Summary> = Vec::new();
    let mut graphs = 0;
    for (k, cfg) in scenarios.iter().enumerate() {
        let seeds = test_seeds(cfg, args.seed_start, args.episodes)?;
        // The floor: the bound beside the planners, where there is one.
        let floor = !args.no_floor
            && !args.graph
            && !cfg.pedestrians.robot_visible
            && !args.planners.contains(&PlannerName::Clairvoyant);
        let mut rows_here = rows.clone();
        if floor {
            rows_here.push(Row {
                name: PlannerName::Clairvoyant,
                pcfg: pcfg.clone(),
                label: Label::noted(PlannerName::Clairvoyant.as_str(), "bound"),
                role: Role::Bound,
            });
        }
        // The bounds of limited foresight, wherever a full bound runs.
        if !args.no_foresight && rows_here.iter().any(|r| r.role == Role::Bound) {
            for (i, &tau) in args.foresight.iter().enumerate() {
                if args.foresight[..i].contains(&tau) {
                    continue; // `--foresight 1,1`: one row
                }
                rows_here.push(Row {
                    name: PlannerName::Clairvoyant,
                    pcfg: pcfg.clone(),
                    label: Label::noted("bound", format!("tau = {tau} s")),
                    role: Role::Foresight(tau),
                });
            }
        }
        let rows = &rows_here;
        let first = summaries.len();
        let mut tally = Tally::new(&cfg.name, rows, seeds.len());
        let (results, plan_jobs) = if args.graph {
            let mut results = Vec::new();
            for (r, row) in rows.iter().enumerate() {
                let run = format!("bench-{}-{graphs}", std::process::id());
                graphs += 1;
                results.push(graph_run(
                    args,
                    &names[k],
                    &run,
                    row,
                    &seeds,
                    actors,
                    |e| tally.episode(r, e),
                )?);
            }
            (results, actors.min(seeds.len()))
        } else {
            let batch = crate::eval::Batch {
                cfg,
                seeds: &seeds,
                runs: rows.len(),
                map_resolution: pcfg.path.resolution,
                record: args.record.is_some(),
                jobs,
            };
            let results = crate::eval::evaluate_parallel(
                &batch,
                |r| rows[r].planner(cfg, &args.weights),
                |r, e, rec| {
                    tally.episode(r, e);
                    if let (Some(dir), Some(rec)) = (&args.record, rec) {
                        save_recording(dir, &rec)?;
                    }
                    Ok(())
                },
            )?;
            (results, batch.threads())
        };
        tally.finish();
        let labels: Vec<(Label, Role)> = rows
            .iter()
            .map(|row| (row.label.clone(), row.role))
            .collect();
        // Each planner against each baseline (its first row).
        let against: Vec<(usize, PlannerName)> = args
            .against
            .iter()
            .filter_map(|&base| {
                rows.iter()
                    .position(|row| row.name == base)
                    .map(|b| (b, base))
            })
            .collect();
        summaries.extend(table_rows(
            &cfg.name, &labels, &results, plan_jobs, &against,
        ));
        scenario(&summaries[first..]);
    }
    Ok(summaries)
}

/// The rows of one scenario's table, as `launch bench` prints them: one
/// per planner (`labels`: its label, and whether it is a planner, the
/// clairvoyant bound or a bound of limited foresight), each over the same seeds (`results`, in the labels' order),
/// with the averages over the seeds every planner reached the goal on,
/// and each row against each baseline (`against`: the baseline's row),
/// seed by seed, Holm-adjusted over the table. `plan_jobs`: the episodes
/// that ran at once while planning times were measured.
pub fn table_rows(
    scenario: &str,
    labels: &[(Label, Role)],
    results: &[Vec<EpisodeResult>],
    plan_jobs: usize,
    against: &[(usize, PlannerName)],
) -> Vec<Summary> {
    let mut table: Vec<Summary> = labels
        .iter()
        .zip(results)
        .map(|((label, role), episodes)| Summary {
            plan_jobs,
            bound: *role == Role::Bound,
            foresight_s: match role {
                Role::Foresight(tau) => Some(*tau),
                _ => None,
            },
            ..summarize(scenario, label.clone(), episodes)
        })
        .collect();
    compare_within(&mut table, results);
    // The bounds of limited foresight are the floor's curve, not claims:
    // they stay out of the paired tests, so the Holm family (and every
    // adjusted p) is the one the table had without them.
    for &(b, base) in against {
        for (k, s) in table.iter_mut().enumerate() {
            if k != b && b < results.len() && s.foresight_s.is_none() {
                s.vs.extend(crate::eval::paired(&results[k], &results[b], base));
            }
        }
    }
    adjust_holm(&mut table);
    table
}

/// The figures that need every row of a scenario's table: the averages
/// over the seeds that every planner (the bounds aside) reached the goal
/// on, and against the bound, the seeds each planner avoided a collision
/// it did not.
fn compare_within(table: &mut [Summary], results: &[Vec<EpisodeResult>]) {
    let planners: Vec<usize> = (0..table.len())
        .filter(|&k| !table[k].is_reference())
        .collect();
    let seeds = results.first().map_or(0, Vec::len);
    let same = results.iter().all(|r| r.len() == seeds)
        && results
            .iter()
            .all(|r| r.iter().zip(&results[0]).all(|(a, b)| a.seed == b.seed));
    if !same {
        return;
    }
    let common: Vec<usize> = (0..seeds)
        .filter(|&i| {
            planners
                .iter()
                .all(|&k| results[k][i].outcome == EvalOutcome::Goal)
        })
        .collect();
    let bound = (0..table.len()).find(|&k| table[k].bound);
    for (k, s) in table.iter_mut().enumerate() {
        let mean = |f: fn(&EpisodeResult) -> f32| {
            if common.is_empty() {
                return f32::NAN;
            }
            (common
                .iter()
                .map(|&i| f(&results[k][i]) as f64)
                .sum::<f64>()
                / common.len() as f64) as f32
        };
        s.common_seeds = common.len();
        s.avg_time_common_s = mean(|r| r.time_s);
        s.avg_path_common_m = mean(|r| r.path_m);
        // For the bound's own row: the seeds where any planner did.
        let rows: Vec<usize> = if s.bound { planners.clone() } else { vec![k] };
        s.beat_bound = bound.map(|b| {
            (0..seeds)
                .filter(|&i| {
                    results[b][i].outcome == EvalOutcome::Collision
                        && rows
                            .iter()
                            .any(|&j| results[j][i].outcome != EvalOutcome::Collision)
                })
                .count()
        });
    }
}

/// Holm's adjustment over every McNemar test of a scenario's table.
fn adjust_holm(table: &mut [Summary]) {
    let raw: Vec<f64> = table
        .iter()
        .flat_map(|s| s.vs.iter().flat_map(|v| [v.collision_p, v.success_p]))
        .collect();
    let adjusted = common::stats::holm(&raw);
    let mut it = adjusted.into_iter();
    for s in table.iter_mut() {
        for v in &mut s.vs {
            v.collision_p_holm = it.next().unwrap_or(v.collision_p);
            v.success_p_holm = it.next().unwrap_or(v.success_p);
        }
    }
}

/// One row's episodes through the process graph: a `sim-proc` and
/// `actors` eval actors under a run named `run`.
fn graph_run(
    args: &Args,
    scenario: &str,
    run: &str,
    row: &Row,
    seeds: &[u64],
    actors: usize,
    progress: impl FnMut(&EpisodeResult),
) -> anyhow::Result<Vec<EpisodeResult>> {
    // The graph's logs, beside the results; kept only when something
    // failed.
    let logs = args
        .json
        .as_deref()
        .and_then(Path::parent)
        .unwrap_or(Path::new("out"))
        .join("bench-graph");
    let dir = logs.join(run);
    let weights = row
        .name
        .policy_kind()
        .map(|kind| args.weights.file_in(kind, &dir))
        .transpose()?;
    // The actors read the planner settings, with this source.
    let planner_config = dir.join("planner.toml");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    super::write_atomic(&planner_config, toml::to_string(&row.pcfg)?.as_bytes())?;
    let results = super::graph::evaluate(
        &super::graph::EvalRun {
            run,
            dir: &dir,
            scenario,
            planner: row.name,
            weights: weights.as_deref(),
            planner_config: Some(&planner_config),
            seeds,
            actors,
        },
        progress,
    )?;
    let _ = std::fs::remove_dir_all(&dir);
    // The folder of all graphs, if this was the last.
    let _ = std::fs::remove_dir(&logs);
    Ok(results)
}

/// A scenario's progress: a bar over all its rows' episodes, and a line
/// for each row as it finishes.
struct Tally<'a> {
    progress: crate::progress::Progress,
    rows: &'a [Row],
    /// Per row: episodes done, goals, collisions.
    counts: Vec<[usize; 3]>,
    seeds: usize,
}

impl<'a> Tally<'a> {
    fn new(scenario: &str, rows: &'a [Row], seeds: usize) -> Self {
        Self {
            progress: crate::progress::Progress::new(
                scenario,
                (rows.len() * seeds) as u64,
                "episodes",
            ),
            rows,
            counts: vec![[0; 3]; rows.len()],
            seeds,
        }
    }

    fn episode(&mut self, row: usize, r: &EpisodeResult) {
        let c = &mut self.counts[row];
        c[0] += 1;
        c[1] += (r.outcome == EvalOutcome::Goal) as usize;
        c[2] += (r.outcome == EvalOutcome::Collision) as usize;
        let count = |k: usize, c: &[usize; 3]| {
            format!(
                "{} {}/{}  goal {}  collision {}",
                self.rows[k].label, c[0], self.seeds, c[1], c[2]
            )
        };
        if c[0] == self.seeds {
            self.progress.println(format!(
                "{}  {}",
                self.progress.prefix(),
                count(row, &self.counts[row])
            ));
        }
        // The rows under way.
        let running: Vec<String> = self
            .counts
            .iter()
            .enumerate()
            .filter(|(_, c)| c[0] > 0 && c[0] < self.seeds)
            .map(|(k, c)| count(k, c))
            .collect();
        let done: usize = self.counts.iter().map(|c| c[0]).sum();
        self.progress.set(done as u64, running.join(" | "));
    }

    fn finish(&self) {
        let (goals, hits): (usize, usize) = self
            .counts
            .iter()
            .fold((0, 0), |(g, h), c| (g + c[1], h + c[2]));
        self.progress.finish(format!(
            "{} planners x {} episodes  goal {goals}  collision {hits}",
            self.rows.len(),
            self.seeds
        ));
    }
}

/// Writes `rec` into `dir` (atomically) under its episode's name.
pub fn save_recording(dir: &Path, rec: &Recording) -> anyhow::Result<PathBuf> {
    let i = &rec.info;
    let path = dir.join(format!("{}-seed{}-{}.mcap", i.scenario, i.seed, i.planner));
    let bytes = rec
        .to_mcap()
        .with_context(|| format!("encoding {}", path.display()))?;
    super::write_atomic(&path, &bytes)?;
    Ok(path)
}

/// The test seeds of `cfg`: `episodes` (default 100) from `seed_start`,
/// or the scenario's own evaluation seeds, as many as `episodes` asks (a
/// range of seeds goes on as far as asked). Every seed is distinct.
pub fn test_seeds(
    cfg: &ScenarioConfig,
    seed_start: Option<u64>,
    episodes: Option<u64>,
) -> anyhow::Result<Vec<u64>> {
    let range = |start: u64, n: u64| -> anyhow::Result<Vec<u64>> {
        let end = start
            .checked_add(n)
            .context("--seed-start + --episodes overflows")?;
        Ok((start..end).collect())
    };
    match seed_start {
        Some(start) => range(start, episodes.unwrap_or(100)),
        None if cfg.seeds.eval.is_empty() => range(
            cfg.seeds.eval_start,
            episodes.unwrap_or(cfg.seeds.eval_count),
        ),
        None => {
            let mut seeds = cfg.seeds.eval_seeds();
            if let Some(n) = episodes {
                anyhow::ensure!(
                    n as usize <= seeds.len(),
                    "--episodes {n}: scenario `{}` lists {} evaluation seeds; use --seed-start for more",
                    cfg.name,
                    seeds.len()
                );
                seeds.truncate(n as usize);
            }
            Ok(seeds)
        }
    }
}

/// A rate with its 95% Wilson interval: `20/100 (13-29%)`.
fn rate(k: usize, n: usize, ci: [f64; 2]) -> String {
    format!("{k}/{n} ({:.0}-{:.0}%)", 100.0 * ci[0], 100.0 * ci[1])
}

fn percent(x: f32) -> String {
    if x.is_finite() {
        format!("{:.0}%", 100.0 * x)
    } else {
        "-".into()
    }
}

/// A McNemar p-value against a baseline, its Holm-adjusted value, and the
/// discordant seeds: `0.021 (0.084; 9:1)`.
fn p_value(p: f64, holm: f64, this: usize, other: usize) -> String {
    let f = |p: f64| {
        if p < 0.001 {
            "<0.001".to_string()
        } else {
            format!("{p:.3}")
        }
    };
    format!("{} ({}; {this}:{other})", f(p), f(holm))
}

/// The benchmark's tables, one per scenario, in Markdown, with a column
/// pair for each baseline in `against`.
pub fn tables(summaries: &[Summary], against: &[PlannerName]) -> String {
    summaries
        .chunk_by(|a, b| a.scenario == b.scenario)
        .map(|rows| table(rows, against))
        .collect()
}

/// One scenario's table, and under it the floor where the bound ran.
fn table(rows: &[Summary], against: &[PlannerName]) -> String {
    let Some(first) = rows.first() else {
        return String::new();
    };
    let mut out = format!("\n{}\n\n", first.scenario);
    // Planning times measured beside other episodes say so.
    let ms = match first.plan_jobs {
        0 | 1 => "ms".to_string(),
        n => format!("ms, {n} jobs"),
    };
    let common = first.common_seeds;
    out += &format!(
        "| Method | Collision | pedestrian / static | active / passive | per min | Success | Timeout | No path | Avg. Time (s) | on the {common} common seeds | Avg. Path Length (m) | on the common seeds | Min clearance (m) | Min gap to pedestrians (m) | Time in intimate space | Learned chosen | Jerk (m/s^3) | Plan mean ({ms}) | Plan p99 ({ms}) |"
    );
    for b in against {
        let b = b.as_str().to_uppercase();
        out += &format!(" vs {b}: collisions p (Holm) | vs {b}: successes p (Holm) |");
    }
    out += "\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|";
    out += &"---|---|".repeat(against.len());
    out += "\n";
    for s in rows {
        let mut paired = String::new();
        for b in against {
            match s.vs.iter().find(|v| v.against == *b) {
                Some(v) => {
                    paired += &format!(
                        " {} | {} |",
                        p_value(
                            v.collision_p,
                            v.collision_p_holm,
                            v.collisions_only_this,
                            v.collisions_only_other,
                        ),
                        p_value(
                            v.success_p,
                            v.success_p_holm,
                            v.successes_only_this,
                            v.successes_only_other
                        )
                    );
                }
                None => paired += " - | - |",
            }
        }
        out += &format!(
            "| {} | {} | {} / {} | {} / {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |{}\n",
            s.planner.heading(),
            rate(s.collisions, s.episodes, s.collision_ci),
            s.collisions_pedestrian,
            s.collisions_static,
            s.collisions_active,
            s.collisions_passive,
            fmt(s.collisions_per_min, 2),
            rate(s.successes, s.episodes, s.success_ci),
            s.timeouts,
            s.no_path,
            fmt(s.avg_time_s, 1),
            fmt(s.avg_time_common_s, 1),
            fmt(s.avg_path_m, 1),
            fmt(s.avg_path_common_m, 1),
            fmt(s.min_clearance_m, 3),
            fmt(s.min_pedestrian_gap_m, 3),
            percent(s.intimate_share),
            percent(s.learned_share),
            fmt(s.jerk, 1),
            fmt(s.plan_ms_mean, 3),
            fmt(s.plan_ms_p99, 3),
            paired,
        );
    }
    if let Some(b) = rows.iter().find(|s| s.bound) {
        let beaten: Vec<String> = rows
            .iter()
            .filter(|s| !s.is_reference())
            .map(|s| format!("{} {}", s.planner, s.beat_bound.unwrap_or(0)))
            .collect();
        out += &format!(
            "\nFloor: unavoidable at most {} of {} collisions ({:.0}-{:.0}%), by the clairvoyant bound \
             (planned against the crowd's true future; a bound, not a planner). Seeds where a planner \
             avoided a collision the bound did not: {} in all ({}).\n",
            b.collisions,
            b.episodes,
            100.0 * b.collision_ci[0],
            100.0 * b.collision_ci[1],
            b.beat_bound.unwrap_or(0),
            beaten.join(", "),
        );
    }
    let mut curve: Vec<&Summary> = rows.iter().filter(|s| s.foresight_s.is_some()).collect();
    if !curve.is_empty() {
        curve.sort_by(|a, b| {
            a.foresight_s
                .unwrap_or(0.0)
                .total_cmp(&b.foresight_s.unwrap_or(0.0))
        });
        let point = |s: &Summary, tau: String| {
            format!(
                "{tau} {}/{} ({:.0}-{:.0}%)",
                s.collisions,
                s.episodes,
                100.0 * s.collision_ci[0],
                100.0 * s.collision_ci[1]
            )
        };
        let mut points: Vec<String> = curve
            .iter()
            .map(|s| point(s, format!("{} s", s.foresight_s.unwrap_or(0.0))))
            .collect();
        if let Some(b) = rows.iter().find(|s| s.bound) {
            points.push(point(b, "all".into()));
        }
        out += &format!(
            "\nForesight: the bound's collisions knowing the crowd's true future tau ahead \
             (constant velocity beyond; tau = 0 knows the present, as a planner's prediction \
             does): {}.\n",
            points.join(", ")
        );
    }
    out
}

/// The report: the command that produced it, then the tables.
fn report(tables: &str) -> String {
    let args: Vec<String> = std::env::args().skip(1).collect();
    format!(
        "Produced by `launch {}`. Collision and success: count, and 95% Wilson interval. \
         pedestrian / static: collisions with a pedestrian, and with walls or obstacles. \
         active / passive: collisions with the robot moving, and after at least 1 s at rest. \
         per min: collisions per minute of driven time. Avg. time and path: over each planner's \
         own successes, and over the seeds on which every planner of the table reached the \
         goal. Time in intimate space: averaged per episode. vs X: the exact McNemar test's \
         p-value against planner X on the same seeds, Holm-adjusted over every test of the \
         table in brackets, with the seeds where only this planner / only X collided \
         (succeeded). Planning times depend on the machine.\n{tables}",
        args.join(" ")
    )
}

/// Writes the report to `spec` (`FILE` or `FILE#NAME`, see
/// [`Args::report`]).
fn write_report(spec: &str, tables: &str) -> anyhow::Result<()> {
    write_marked(spec, "bench-report", &report(tables))
}

/// Writes `body` to `spec`: the whole of `FILE`, or in `FILE#NAME` what
/// lies between the lines `<!-- PREFIX:NAME -->` and `<!-- /PREFIX:NAME
/// -->` of an existing file.
pub fn write_marked(spec: &str, prefix: &str, body: &str) -> anyhow::Result<()> {
    let (path, name) = match spec.split_once('#') {
        Some((p, n)) => (Path::new(p), Some(n)),
        None => (Path::new(spec), None),
    };
    let text = match name {
        None => body.to_string(),
        Some(name) => {
            let old = std::fs::read_to_string(path)
                .with_context(|| format!("--report {spec}: reading {}", path.display()))?;
            splice_marked(&old, prefix, name, body)
                .with_context(|| format!("--report {spec}: {}", path.display()))?
        }
    };
    super::write_atomic(path, text.as_bytes())?;
    Ok(())
}

/// `text` with what lies between the markers of `name` replaced by
/// `body`.
pub fn splice(text: &str, name: &str, body: &str) -> anyhow::Result<String> {
    splice_marked(text, "bench-report", name, body)
}

/// [`splice`] for markers `<!-- PREFIX:NAME -->`.
pub fn splice_marked(text: &str, prefix: &str, name: &str, body: &str) -> anyhow::Result<String> {
    let (open, close) = (
        format!("<!-- {prefix}:{name} -->"),
        format!("<!-- /{prefix}:{name} -->"),
    );
    let start = text
        .find(&open)
        .with_context(|| format!("no line `{open}`"))?
        + open.len();
    let end = text[start..]
        .find(&close)
        .with_context(|| format!("no line `{close}` after `{open}`"))?
        + start;
    Ok(format!(
        "{}\n{}\n{}",
        &text[..start],
        body.trim(),
        &text[end..]
    ))
}

/// A line of `bench.csv`, one planner on one scenario: the fields in
/// column order, named as the header names them.
#[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct CsvRow {
    scenario: String,
    planner: String,
    episodes: usize,
    collisions: usize,
    collision_ci_lo: f64,
    collision_ci_hi: f64,
    collisions_active: usize,
    collisions_passive: usize,
    collisions_pedestrian: usize,
    collisions_static: usize,
    collisions_per_min: f32,
    bound: bool,
    /// Seconds of the crowd's true future a bound of limited foresight
    /// knows; empty for the other rows.
    foresight_s: Option<f32>,
    beat_bound: Option<usize>,
    successes: usize,
    success_ci_lo: f64,
    success_ci_hi: f64,
    timeouts: usize,
    no_path: usize,
    avg_time_s: f32,
    avg_path_m: f32,
    common_seeds: usize,
    avg_time_common_s: f32,
    avg_path_common_m: f32,
    min_clearance_m: f32,
    worst_clearance_m: f32,
    min_pedestrian_gap_m: f32,
    intimate_share: f32,
    learned_share: f32,
    jerk: f32,
    plan_ms_mean: f32,
    plan_ms_p99: f32,
    /// Episodes run at the same time as the planning times were measured.
    plan_jobs: usize,
    /// McNemar's p-values against DWA on the same seeds; empty for DWA
    /// itself and where DWA did not run.
    vs_dwa_collision_p: Option<f64>,
    vs_dwa_success_p: Option<f64>,
}

impl From<&Summary> for CsvRow {
    fn from(s: &Summary) -> Self {
        let dwa = s.vs.iter().find(|v| v.against == PlannerName::Dwa);
        Self {
            scenario: s.scenario.clone(),
            planner: s.planner.to_string(),
            episodes: s.episodes,
            collisions: s.collisions,
            collision_ci_lo: s.collision_ci[0],
            collision_ci_hi: s.collision_ci[1],
            collisions_active: s.collisions_active,
            collisions_passive: s.collisions_passive,
            collisions_pedestrian: s.collisions_pedestrian,
            collisions_static: s.collisions_static,
            collisions_per_min: s.collisions_per_min,
            bound: s.bound,
            foresight_s: s.foresight_s,
            beat_bound: s.beat_bound,
            successes: s.successes,
            success_ci_lo: s.success_ci[0],
            success_ci_hi: s.success_ci[1],
            timeouts: s.timeouts,
            no_path: s.no_path,
            avg_time_s: s.avg_time_s,
            avg_path_m: s.avg_path_m,
            common_seeds: s.common_seeds,
            avg_time_common_s: s.avg_time_common_s,
            avg_path_common_m: s.avg_path_common_m,
            min_clearance_m: s.min_clearance_m,
            worst_clearance_m: s.worst_clearance_m,
            min_pedestrian_gap_m: s.min_pedestrian_gap_m,
            intimate_share: s.intimate_share,
            learned_share: s.learned_share,
            jerk: s.jerk,
            plan_ms_mean: s.plan_ms_mean,
            plan_ms_p99: s.plan_ms_p99,
            plan_jobs: s.plan_jobs,
            vs_dwa_collision_p: dwa.map(|v| v.collision_p),
            vs_dwa_success_p: dwa.map(|v| v.success_p),
        }
    }
}

/// The text of `bench.csv`: the header, then one line per summary (a
/// name is quoted where it needs it).
fn bench_csv(summaries: &[Summary]) -> anyhow::Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for s in summaries {
        w.serialize(CsvRow::from(s))
            .context("encoding the results as CSV")?;
    }
    w.into_inner().context("encoding the results as CSV")
}

/// Where the results go: what `--json` and `--csv` name, or with
/// neither, both under `out/`.
fn outputs(args: &Args) -> (Option<PathBuf>, Option<PathBuf>) {
    match (&args.json, &args.csv) {
        (None, None) => (
            Some(PathBuf::from("out/bench.json")),
            Some(PathBuf::from("out/bench.csv")),
        ),
        (json, csv) => (json.clone(), csv.clone()),
    }
}

/// Writes the results where [`outputs`] says; returns the files written.
fn write_outputs(args: &Args, summaries: &[Summary]) -> anyhow::Result<Vec<PathBuf>> {
    let (json, csv) = outputs(args);
    let mut written = Vec::new();
    if let Some(path) = json {
        let text =
            serde_json::to_string_pretty(summaries).context("encoding the results as JSON")?;
        super::write_atomic(&path, text.as_bytes())?;
        written.push(path);
    }
    if let Some(path) = csv {
        super::write_atomic(&path, &bench_csv(summaries)?)?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// bench.csv reads back into the rows it was written from, under its
    /// header; a name with a comma is quoted, and the p-values against
    /// DWA are empty for DWA itself.
    #[test]
    fn the_csv_reads_back_under_its_header() {
        let summary = |scenario: &str, planner: &str| Summary {
            scenario: scenario.into(),
            planner: planner.into(),
            episodes: 4,
            collisions: 1,
            collision_ci: [0.05, 0.7],
            collisions_active: 1,
            collisions_passive: 0,
            collisions_pedestrian: 1,
            collisions_static: 0,
            collisions_per_min: 0.5,
            bound: false,
            foresight_s: None,
            beat_bound: None,
            successes: 3,
            success_ci: [0.3, 0.95],
            timeouts: 0,
            no_path: 0,
            avg_time_s: 12.5,
            avg_path_m: 14.25,
            common_seeds: 2,
            avg_time_common_s: 11.5,
            avg_path_common_m: 13.25,
            min_clearance_m: 0.5,
            worst_clearance_m: 0.125,
            min_pedestrian_gap_m: 0.75,
            intimate_share: 0.0625,
            learned_share: f32::NAN,
            jerk: 1.5,
            plan_ms_mean: 2.0,
            plan_ms_p99: 4.0,
            plan_jobs: 1,
            vs: Vec::new(),
        };
        let mut fused = summary("room, big", "td3-dwa");
        fused.learned_share = 0.75;
        fused.vs.push(crate::eval::Paired {
            against: PlannerName::Dwa,
            collisions_only_this: 0,
            collisions_only_other: 1,
            collision_p: 1.0,
            successes_only_this: 1,
            successes_only_other: 0,
            success_p: 0.5,
            collision_p_holm: 1.0,
            success_p_holm: 0.5,
        });
        let summaries = [summary("room-10x15", "dwa"), fused];
        let bytes = bench_csv(&summaries).unwrap();
        let text = String::from_utf8(bytes.clone()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3, "{text}");
        assert_eq!(
            lines[0],
            "scenario,planner,episodes,collisions,collision_ci_lo,collision_ci_hi,\
             collisions_active,collisions_passive,collisions_pedestrian,collisions_static,\
             collisions_per_min,bound,foresight_s,beat_bound,successes,\
             success_ci_lo,success_ci_hi,timeouts,no_path,avg_time_s,avg_path_m,\
             common_seeds,avg_time_common_s,avg_path_common_m,min_clearance_m,worst_clearance_m,min_pedestrian_gap_m,intimate_share,\
             learned_share,jerk,plan_ms_mean,plan_ms_p99,plan_jobs,vs_dwa_collision_p,vs_dwa_success_p"
        );
        assert!(
            lines[1].starts_with("room-10x15,dwa,4,1,0.05,0.7,"),
            "{text}"
        );
        assert!(lines[1].ends_with(",NaN,1.5,2.0,4.0,1,,"), "{text}");
        assert!(lines[2].starts_with("\"room, big\",td3-dwa,"), "{text}");
        assert!(lines[2].ends_with(",1.0,0.5"), "{text}");

        let mut reader = csv::Reader::from_reader(bytes.as_slice());
        let back: Vec<CsvRow> = reader.deserialize().collect::<Result<_, _>>().unwrap();
        let want: Vec<CsvRow> = summaries.iter().map(CsvRow::from).collect();
        // NaN is not equal to itself: compared as printed.
        assert_eq!(format!("{back:?}"), format!("{want:?}"));
        assert_eq!(back[0].vs_dwa_collision_p, None);
        assert_eq!(back[1].vs_dwa_success_p, Some(0.5));
    }

    #[test]
    fn a_thousand_episodes_are_a_thousand_distinct_seeds() {
        let cfg = ScenarioConfig::room_10x15();
        let seeds = test_seeds(&cfg, None, Some(1000)).unwrap();
        assert_eq!(seeds.len(), 1000);
        let mut unique = seeds.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), 1000);
        assert_eq!(&seeds[..100], &cfg.seeds.eval_seeds()[..]);
        assert_eq!(
            test_seeds(&cfg, None, None).unwrap(),
            cfg.seeds.eval_seeds()
        );
        assert_eq!(test_seeds(&cfg, Some(7), Some(3)).unwrap(), vec![7, 8, 9]);
        // A scenario that lists its seeds has only those.
        let mut listed = cfg.clone();
        listed.seeds.eval = vec![4, 2];
        assert_eq!(test_seeds(&listed, None, Some(1)).unwrap(), vec![4]);
        let e = test_seeds(&listed, None, Some(3)).unwrap_err().to_string();
        assert!(e.contains("lists 2"), "{e}");
        assert!(test_seeds(&cfg, Some(u64::MAX), Some(2)).is_err());
    }

    #[test]
    fn the_shipped_crowd_comparisons_differ_from_their_room_in_the_crowd_only() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
        for room in ["room-10x15", "room-25x25"] {
            let file = dir.join(format!("{room}-sf1995.toml"));
            let mut old = ScenarioConfig::from_file(&file).unwrap();
            assert_eq!(
                old.pedestrians.model,
                common::config::PedestrianModel::SocialForce1995
            );
            assert_eq!(old.name, format!("{room}-sf1995"));
            let new = ScenarioConfig::preset(room).unwrap();
            old.pedestrians.model = new.pedestrians.model;
            old.name = new.name.clone();
            old.preset = None;
            assert_eq!(old, new);
        }
    }

    #[test]
    fn the_shipped_braking_settings_differ_from_the_defaults_in_the_dwa_only() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("planners/dwa-braking.toml");
        let mut cfg = PlannerConfig::from_file(&file).unwrap();
        assert!(cfg.dwa.braking && cfg.dwa.delta > 0.0);
        cfg.dwa = Default::default();
        assert_eq!(cfg, PlannerConfig::default());
    }

    #[test]
    fn the_prediction_ablations_change_only_the_predictors() {
        use common::planner_config::PredictorName;
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("planners");
        for (file, dwa, search) in [
            ("predict-cv.toml", PredictorName::Cv, PredictorName::Cv),
            ("predict-fan.toml", PredictorName::Fan, PredictorName::Fan),
            (
                "predict-learned.toml",
                PredictorName::Learned,
                PredictorName::Learned,
            ),
        ] {
            let mut cfg = PlannerConfig::from_file(&dir.join(file)).unwrap();
            assert_eq!(
                (cfg.dwa.predictor, cfg.search.predictor),
                (dwa, search),
                "{file}"
            );
            cfg.dwa.predictor = PredictorName::Cv;
            cfg.dwa.predictor_min_weight = PlannerConfig::default().dwa.predictor_min_weight;
            cfg.search.predictor = PredictorName::Learned;
            assert_eq!(cfg, PlannerConfig::default(), "{file}");
        }
    }

    #[test]
    fn the_value_ablation_changes_only_the_searchs_value_weight() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("planners/search-value.toml");
        let mut cfg = PlannerConfig::from_file(&file).unwrap();
        assert!(cfg.search.value_weight > 0.0);
        cfg.search.value_weight = 0.0;
        assert_eq!(cfg, PlannerConfig::default());
    }

    #[test]
    fn a_report_replaces_only_its_section() {
        let text =
            "intro\n<!-- bench-report:paper -->\nold table\n<!-- /bench-report:paper -->\nrest\n";
        let out = splice(text, "paper", "new table\n").unwrap();
        assert_eq!(
            out,
            "intro\n<!-- bench-report:paper -->\nnew table\n<!-- /bench-report:paper -->\nrest\n"
        );
        // Again: the same.
        assert_eq!(splice(&out, "paper", "new table").unwrap(), out);
        let e = splice(text, "crowds", "x").unwrap_err().to_string();
        assert!(e.contains("bench-report:crowds"), "{e}");
    }
}
