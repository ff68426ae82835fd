//! `launch attach`: adds an actor to a running graph, on the simulator's
//! first slot that no actor drives (a training graph keeps spare ones).
//! It runs in the foreground until Ctrl-C; an eval actor prints each
//! episode it drives, so it can watch the policy improve.
//!
//! ```text
//! launch attach --run td3                       # a greedy TD3-DWA actor on the latest weights
//! launch attach --run td3 --planner dwa
//! launch attach --run td3 --mode train          # one more exploring actor
//! launch attach --run td3 --record-every 1      # ... recording each episode for launch view
//! ```

use anyhow::Context;
use common::graph::SlotMode;
use planner_proc::PlannerName;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The running graph's name.
    #[arg(long)]
    pub run: String,
    /// Where runs live (the graph's `graph.toml` names its scenario).
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Any planner with `--mode eval`; td3 or dqn with `--mode train`.
    #[arg(long, value_enum, default_value_t = PlannerName::Td3Dwa)]
    pub planner: PlannerName,
    /// eval: greedy, reports its episodes; train: explores and sends
    /// transitions.
    #[arg(long, value_enum, default_value_t = SlotMode::Eval)]
    pub mode: SlotMode,
    /// Record every Nth episode of this actor into the run's
    /// `recordings/` folder (`launch view runs/NAME` follows them).
    #[arg(long, value_name = "N")]
    pub record_every: Option<u64>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    common::graph::check_run_name(&args.run)?;
    let meta = args.runs.join(&args.run).join("graph.toml");
    let text = std::fs::read_to_string(&meta).with_context(|| {
        format!(
            "reading {} (is `{}` a graph started by launch train --actors?)",
            meta.display(),
            args.run
        )
    })?;
    let table: toml::Table = text
        .parse()
        .with_context(|| format!("{}: not valid TOML", meta.display()))?;
    let scenario = table
        .get("scenario")
        .and_then(|v| v.as_str())
        .with_context(|| format!("{}: no `scenario`", meta.display()))?
        .to_string();
    let graph = common::graph::Graph::new(&args.run, "attach")?;
    anyhow::ensure!(
        graph.slot_exists(0),
        "no simulator of run `{}` is running",
        args.run
    );
    let slot = graph
        .free_slot()?
        .with_context(|| format!("every slot of run `{}` has an actor", args.run))?;
    drop(graph);
    let exe = std::env::current_exe()?.with_file_name("planner-proc");
    // An actor's index is its slot: unique within the graph.
    let actor = slot;
    eprintln!(
        "attaching an actor ({}, {:?}) to slot {slot} of run {}",
        args.planner, args.mode, args.run
    );
    let mut record = Vec::new();
    if let Some(n) = args.record_every {
        let dir = args.runs.join(&args.run).join("recordings");
        record = vec![
            "--record".to_string(),
            dir.display().to_string(),
            "--record-every".to_string(),
            n.to_string(),
        ];
    }
    let status = std::process::Command::new(&exe)
        .args(record)
        .args([
            "--run",
            &args.run,
            "--scenario",
            &scenario,
            "--slot",
            &slot.to_string(),
            "--actor",
            &actor.to_string(),
            "--planner",
            args.planner.as_str(),
            "--mode",
            args.mode.as_str(),
        ])
        .status()
        .with_context(|| format!("starting {}", exe.display()))?;
    anyhow::ensure!(status.success(), "the actor exited with {status}");
    Ok(())
}
