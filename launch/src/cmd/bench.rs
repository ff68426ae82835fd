//! `launch bench`: the paper's Table I/II, measured.
//!
//! ```text
//! launch bench                                    # all five planners on both rooms, 100 test episodes each
//! launch bench --planners dwa,td3-dwa --weights runs/td3   # a freshly trained policy
//! launch bench --planners dwa --episodes 20 --json out/bench.json
//! launch bench --scenario my-room.toml --seed-start 5000
//! ```

use anyhow::Context;
use common::config::ScenarioConfig;
use common::nets::PolicyKind;
use common::planner_config::PlannerConfig;
use planner_proc::Planner;
use planner_proc::eval::{EpisodeResult, EvalOutcome, Summary, evaluate_recorded, summarize};
use planner_proc::learned::Policy;
use planner_proc::record::Recording;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The shipped weights: `td3.policy` and `dqn.policy` (see README).
pub fn default_weights() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights")
}

/// Where the planners that need a trained policy find it.
#[derive(Debug, Clone, clap::Args)]
pub struct WeightsArgs {
    /// Folder with `td3.policy` (TD3-DWA, TD3) and `dqn.policy` (DQN-DWA),
    /// or a `launch train` run folder (its `policy.bin`). Default: the
    /// weights shipped in the repository.
    #[arg(long)]
    pub weights: Option<PathBuf>,
}

impl WeightsArgs {
    /// The policy file for `algorithm` ("td3" or "dqn").
    fn file(&self, algorithm: &str) -> PathBuf {
        match &self.weights {
            None => default_weights().join(format!("{algorithm}.policy")),
            Some(dir) => {
                let run = dir.join("policy.bin");
                if run.exists() {
                    run
                } else {
                    dir.join(format!("{algorithm}.policy"))
                }
            }
        }
    }

    fn load(&self, algorithm: &str) -> anyhow::Result<Policy> {
        let path = self.file(algorithm);
        let policy = Policy::from_file(&path).with_context(|| {
            format!("loading the {algorithm} policy (train one with `launch train --algorithm {algorithm}`)")
        })?;
        let kind = match policy.kind() {
            PolicyKind::Td3 => "td3",
            PolicyKind::Dqn => "dqn",
        };
        anyhow::ensure!(
            kind == algorithm,
            "{} holds a {kind} policy, a {algorithm} one is needed here",
            path.display()
        );
        Ok(policy)
    }
}

/// Benchmark planners on the test episodes of each scenario and print the
/// paper's table; also written to CSV and JSON.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Preset name or TOML file; repeat for several. Default: both presets.
    #[arg(long = "scenario")]
    pub scenarios: Vec<String>,
    /// Test episodes per scenario and planner. Default: all of the
    /// scenario's evaluation seeds (`[seeds]`: 100 unless it says otherwise).
    #[arg(long)]
    pub episodes: Option<u64>,
    /// First test seed; the episodes then use consecutive seeds. Default:
    /// the scenario's own evaluation seeds. (Evaluation seeds live in their
    /// own domain: no training episode ever uses one.)
    #[arg(long)]
    pub seed_start: Option<u64>,
    /// Comma-separated planners: dwa, teb, dqn-dwa, td3-dwa, td3 (pure
    /// TD3: the actor's command executed), dqn (likewise), gap.
    #[arg(
        long,
        default_value = "dwa,teb,dqn-dwa,td3-dwa,td3",
        value_delimiter = ','
    )]
    pub planners: Vec<String>,
    #[command(flatten)]
    pub weights: WeightsArgs,
    /// Planner settings (TOML: [path], [dwa], [teb]). Default: built in.
    #[arg(long)]
    pub planner_config: Option<PathBuf>,
    /// Run the episodes through the process graph (one `sim-proc`,
    /// `--actors` eval actors over iceoryx2) instead of in this process.
    /// The results are the same for the same seeds; only planning times
    /// differ.
    #[arg(long)]
    pub graph: bool,
    /// Eval actors with `--graph`; the seeds are dealt to them in turn.
    #[arg(long, default_value_t = 2)]
    pub actors: usize,
    /// Record every episode into DIR as MCAP
    /// (`<scenario>-seed<N>-<planner>.mcap`; see `launch view`). Planning
    /// times then include listing the candidates. One process only.
    #[arg(long, value_name = "DIR", conflicts_with = "graph")]
    pub record: Option<PathBuf>,
    /// Where the JSON results go.
    #[arg(long, default_value = "out/bench.json")]
    pub json: PathBuf,
    /// Where the CSV results go.
    #[arg(long, default_value = "out/bench.csv")]
    pub csv: PathBuf,
}

pub fn make(
    name: &str,
    cfg: &ScenarioConfig,
    pcfg: &PlannerConfig,
    weights: &WeightsArgs,
) -> anyhow::Result<Box<dyn Planner>> {
    let policy = match planner_proc::policy_kind(name) {
        Some(PolicyKind::Td3) => Some(weights.load("td3")?),
        Some(PolicyKind::Dqn) => Some(weights.load("dqn")?),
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
    anyhow::ensure!(args.episodes != Some(0), "--episodes must be at least 1");
    let pcfg = match &args.planner_config {
        Some(p) => PlannerConfig::from_file(p)?,
        None => PlannerConfig::default(),
    };
    let names = super::scenario_names(&args.scenarios);
    let scenarios: Vec<ScenarioConfig> = names
        .iter()
        .map(|n| super::scenario(n))
        .collect::<Result<_, _>>()?;
    // Check every planner name before any work.
    for p in &args.planners {
        make(p, &scenarios[0], &pcfg, &args.weights)?;
    }
    let mut summaries: Vec<Summary> = Vec::new();
    let t0 = Instant::now();
    anyhow::ensure!(
        (1..=common::graph::MAX_ACTORS).contains(&args.actors),
        "--actors {}: must lie in 1..={}",
        args.actors,
        common::graph::MAX_ACTORS
    );
    // The graph's logs, beside the results.
    let logs = args
        .json
        .parent()
        .unwrap_or(Path::new("."))
        .join("bench-graph");
    let mut graphs = 0;
    for (k, cfg) in scenarios.iter().enumerate() {
        let seeds: Vec<u64> = match args.seed_start {
            Some(start) => {
                let end = start
                    .checked_add(args.episodes.unwrap_or(100))
                    .context("--seed-start + --episodes overflows")?;
                (start..end).collect()
            }
            None => {
                let mut seeds = cfg.seeds.eval_seeds();
                if let Some(n) = args.episodes {
                    anyhow::ensure!(
                        n as usize <= seeds.len(),
                        "--episodes {n}: scenario `{}` has {} evaluation seeds; use --seed-start for more",
                        cfg.name,
                        seeds.len()
                    );
                    seeds.truncate(n as usize);
                }
                seeds
            }
        };
        for name in &args.planners {
            let mut planner = make(name, cfg, &pcfg, &args.weights)?;
            let mut done = 0;
            let (mut goals, mut hits) = (0, 0);
            let live = std::io::stderr().is_terminal();
            let progress = |r: &EpisodeResult| {
                done += 1;
                goals += (r.outcome == EvalOutcome::Goal) as usize;
                hits += (r.outcome == EvalOutcome::Collision) as usize;
                // On a terminal, a line that counts up; elsewhere one
                // line per run.
                if !live && done < seeds.len() {
                    return;
                }
                eprint!(
                    "\r{:<12} {:<8} {done:>4}/{} episodes  goal {goals}  collision {hits}  ({:.0} s)",
                    cfg.name,
                    name,
                    seeds.len(),
                    t0.elapsed().as_secs_f32()
                );
                let _ = std::io::stderr().flush();
            };
            let summary = if args.graph {
                let weights = planner_proc::policy_kind(name).map(|kind| {
                    args.weights.file(match kind {
                        PolicyKind::Td3 => "td3",
                        PolicyKind::Dqn => "dqn",
                    })
                });
                let run = format!("bench-{}-{graphs}", std::process::id());
                graphs += 1;
                let dir = logs.join(&run);
                let results = super::graph::evaluate(
                    &super::graph::EvalRun {
                        run: &run,
                        dir: &dir,
                        scenario: &names[k],
                        planner: name,
                        weights: weights.as_deref(),
                        planner_config: args.planner_config.as_deref(),
                        seeds: &seeds,
                        actors: args.actors,
                    },
                    progress,
                )?;
                // The children's logs are kept only when something failed.
                let _ = std::fs::remove_dir_all(&dir);
                summarize(&cfg.name, planner.name(), &results)
            } else {
                let mut progress = progress;
                let mut failed = None;
                let (summary, _) = evaluate_recorded(
                    cfg,
                    &seeds,
                    planner.as_mut(),
                    pcfg.path.resolution,
                    args.record.is_some(),
                    |r, rec| {
                        progress(r);
                        if let (Some(dir), Some(rec), None) = (&args.record, rec, &failed) {
                            failed = save_recording(dir, &rec).err();
                        }
                    },
                )?;
                if let Some(e) = failed {
                    return Err(e);
                }
                summary
            };
            eprintln!();
            summaries.push(summary);
        }
    }
    print_tables(&summaries);
    write_outputs(&args, &summaries)?;
    if let Some(dir) = &args.record {
        // Beside the recordings, for the viewer's plots.
        let json = serde_json::to_string_pretty(&summaries)?;
        super::write_atomic(&dir.join("bench.json"), json.as_bytes())?;
        eprintln!("recordings in {} (launch view {0})", dir.display());
    }
    Ok(())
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

fn print_tables(summaries: &[Summary]) {
    let mut scenario = "";
    for s in summaries {
        if s.scenario != scenario {
            scenario = &s.scenario;
            println!("\n{scenario}");
            println!(
                "| Method | Collision | Avg. Time (s) | Avg. Path Length (m) | Success | Timeout | No path | Min clearance (m) | Jerk (m/s^3) | Plan mean (ms) | Plan p99 (ms) |"
            );
            println!("|---|---|---|---|---|---|---|---|---|---|---|");
        }
        println!(
            "| {} | {}/{} | {} | {} | {}/{} | {} | {} | {} | {} | {} | {} |",
            s.planner.to_uppercase(),
            s.collisions,
            s.episodes,
            fmt(s.avg_time_s, 1),
            fmt(s.avg_path_m, 1),
            s.successes,
            s.episodes,
            s.timeouts,
            s.no_path,
            fmt(s.min_clearance_m, 3),
            fmt(s.jerk, 1),
            fmt(s.plan_ms_mean, 3),
            fmt(s.plan_ms_p99, 3),
        );
    }
}

fn write_outputs(args: &Args, summaries: &[Summary]) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(summaries).context("encoding the results as JSON")?;
    super::write_atomic(&args.json, json.as_bytes())?;
    let mut csv = String::from(
        "scenario,planner,episodes,collisions,successes,timeouts,no_path,avg_time_s,avg_path_m,min_clearance_m,worst_clearance_m,jerk,plan_ms_mean,plan_ms_p99\n",
    );
    // Names are quoted (a scenario file may be called anything).
    let quote = |t: &str| format!("\"{}\"", t.replace('"', "\"\""));
    for s in summaries {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            quote(&s.scenario),
            quote(&s.planner),
            s.episodes,
            s.collisions,
            s.successes,
            s.timeouts,
            s.no_path,
            s.avg_time_s,
            s.avg_path_m,
            s.min_clearance_m,
            s.worst_clearance_m,
            s.jerk,
            s.plan_ms_mean,
            s.plan_ms_p99
        ));
    }
    super::write_atomic(&args.csv, csv.as_bytes())?;
    eprintln!("wrote {} and {}", args.json.display(), args.csv.display());
    Ok(())
}
