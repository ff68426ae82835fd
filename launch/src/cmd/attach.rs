//! `launch attach`: adds actors to a running graph. Each asks the
//! simulator for a slot of its own, which the simulator creates (up to
//! the graph's `--max-actors`) and frees when the actor leaves. It runs
//! in the foreground until Ctrl-C; an eval actor prints each episode it
//! drives, so it can watch the policy improve.
//!
//! ```text
//! launch attach --run td3                       # a greedy TD3-DWA actor on the latest weights
//! launch attach --run td3 --planner dwa
//! launch attach --run td3 --mode train          # one more exploring actor
//! launch attach --run td3 --mode train --actors 8
//! launch attach --run td3 --record-every 1      # ... recording each episode for launch view
//! ```

use anyhow::Context;
use common::graph::{GRAPH_VERSION, SlotMode};
use planner_proc::PlannerName;
use planner_proc::cli::ActorArgs;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};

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
    /// Record every Nth episode of each actor into the run's
    /// `recordings/` folder (`launch view runs/NAME` follows them).
    #[arg(long, value_name = "N")]
    pub record_every: Option<u64>,
    /// Actors to add, each on a slot the simulator creates for it (up to
    /// the graph's `--max-actors`).
    #[arg(long, default_value_t = 1, value_parser = super::actor_count)]
    pub actors: usize,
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
    let exe = std::env::current_exe()?.with_file_name("planner-proc");
    let recordings = args
        .record_every
        .map(|_| args.runs.join(&args.run).join("recordings"));
    // Ctrl-C (or SIGINT to this process alone) stops the actors, each
    // cleanly, and then this; a second one kills them.
    let presses = Arc::new(AtomicU32::new(0));
    let count = presses.clone();
    ctrlc::set_handler(move || {
        count.fetch_add(1, Ordering::Relaxed);
    })
    .context("installing the Ctrl-C handler")?;
    // Each actor asks the simulator for a slot of its own; the simulator
    // frees it when the actor leaves.
    let mut children = Vec::new();
    let started = (|| -> anyhow::Result<()> {
        for _ in 0..args.actors {
            if presses.load(Ordering::Relaxed) > 0 {
                break;
            }
            let grant = graph.request_slot(std::time::Duration::from_secs(30))?;
            anyhow::ensure!(
                grant.version == GRAPH_VERSION,
                "the simulator of run `{}` speaks graph version {}, this build {GRAPH_VERSION}",
                args.run,
                grant.version
            );
            anyhow::ensure!(
                grant.granted == 1,
                "run `{}` refused a slot: it serves at most {} actors (launch train --max-actors sets more; sim.log says why)",
                args.run,
                grant.max_slots
            );
            let slot = grant.slot as usize;
            // An actor's index is its slot: unique within the graph.
            let actor = slot;
            eprintln!(
                "attaching an actor ({}, {:?}) to slot {slot} of run {}",
                args.planner, args.mode, args.run
            );
            let spec = ActorArgs {
                scenario: scenario.clone(),
                actor,
                planner: args.planner,
                mode: args.mode,
                record: recordings.clone(),
                record_every: args.record_every.unwrap_or(1),
                ..ActorArgs::new(&args.run, slot)
            };
            let mut cmd = std::process::Command::new(&exe);
            cmd.args(spec.to_args());
            let parent = std::process::id() as libc::pid_t;
            // SAFETY: prctl and getppid are async-signal-safe; they set
            // the child's parent-death signal before exec (and catch a
            // parent that died before it was set): the actors leave with
            // us.
            unsafe {
                cmd.pre_exec(move || {
                    if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGINT) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    if libc::getppid() != parent {
                        return Err(std::io::Error::other("launch attach has gone"));
                    }
                    Ok(())
                });
            }
            children.push(
                cmd.spawn()
                    .with_context(|| format!("starting {}", exe.display()))?,
            );
        }
        Ok(())
    })();
    drop(graph);
    let (mut failed, mut signalled) = (Vec::new(), 0);
    while !children.is_empty() {
        // A failed start stops the actors already started, as Ctrl-C does.
        let wanted = presses.load(Ordering::Relaxed).max(started.is_err() as u32);
        if wanted > signalled {
            let sig = if wanted >= 2 {
                libc::SIGKILL
            } else {
                libc::SIGINT
            };
            for c in &children {
                // SAFETY: a signal to our own child.
                unsafe { libc::kill(c.id() as libc::pid_t, sig) };
            }
            signalled = wanted;
        }
        // Those that exited are reaped (try_wait) and dropped.
        children.retain_mut(|c| match c.try_wait() {
            Ok(None) => true,
            Ok(Some(status)) => {
                if !status.success() {
                    failed.push(status.to_string());
                }
                false
            }
            Err(e) => {
                failed.push(e.to_string());
                false
            }
        });
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    started?;
    anyhow::ensure!(
        failed.is_empty(),
        "actors exited with {}",
        failed.join(", ")
    );
    Ok(())
}
