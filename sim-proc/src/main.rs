//! `sim-proc`: the simulator process. It serves `--slots` environment
//! slots of one scenario over iceoryx2 (see `common::graph`): each slot
//! publishes its observation and steps when the command answering it
//! arrives. Stale, foreign-version and non-finite commands are dropped and
//! counted. Stops on SIGINT or SIGTERM.

use anyhow::Context;
use clap::Parser;
use common::graph::Graph;
use iceoryx2::port::update_connections::UpdateConnections;
use sim_proc::env::Mode;
use sim_proc::slot::{Slot, slot_config};
use std::time::{Duration, Instant};

#[derive(Debug, Parser)]
#[command(
    name = "sim-proc",
    about = "The td3-dwa simulator process: environment slots over iceoryx2"
)]
struct Args {
    /// The graph's run name (the services' prefix).
    #[arg(long)]
    run: String,
    /// Preset name or TOML file.
    #[arg(long, default_value = "room-10x15")]
    scenario: String,
    /// Environment slots to serve (one per actor).
    #[arg(long, default_value_t = 1)]
    slots: usize,
    /// train (training seeds) or eval (the scenario's evaluation seeds).
    #[arg(long, default_value = "train")]
    mode: String,
}

/// A driven slot without commands this long is freed.
const SILENT: Duration = Duration::from_secs(10);

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("sim-proc: error: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=common::graph::MAX_ACTORS).contains(&args.slots),
        "--slots {}: must lie in 1..={}",
        args.slots,
        common::graph::MAX_ACTORS
    );
    let cfg = common::config::ScenarioConfig::resolve(&args.scenario)
        .with_context(|| format!("scenario `{}`", args.scenario))?;
    let mode = match args.mode.as_str() {
        "train" => Mode::Train,
        "eval" => Mode::Eval(cfg.seeds.eval_seeds()),
        other => anyhow::bail!("--mode {other:?}: expected train or eval"),
    };
    let graph = Graph::new(&args.run, "sim")?;
    let mut slots = Vec::with_capacity(args.slots);
    for i in 0..args.slots {
        let slot = Slot::new(slot_config(&cfg, i), mode.clone())?;
        let obs = graph.obs(i)?;
        let publisher = obs
            .publisher_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("slot {i} obs publisher: {e:?}"))?;
        let cmd = graph.cmd(i)?;
        let subscriber = cmd
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("slot {i} cmd subscriber: {e:?}"))?;
        publisher
            .send_copy(*slot.observation())
            .map_err(|e| anyhow::anyhow!("slot {i}: {e:?}"))?;
        slots.push((slot, publisher, subscriber, obs, cmd, None::<Instant>));
    }
    eprintln!(
        "sim-proc: run {} serving {} slot(s) of {}",
        args.run, args.slots, cfg.name
    );
    let (mut steps, mut dropped, mut episodes) = (0u64, 0u64, 0u64);
    let mut report = Instant::now();
    let mut idle = 0u32;
    loop {
        let mut progressed = false;
        for (i, (slot, publisher, subscriber, _, _, last)) in slots.iter_mut().enumerate() {
            // Delivers the current observation (history 1) to an actor that
            // has just attached.
            let _ = publisher.update_connections();
            while let Some(sample) = subscriber
                .receive()
                .map_err(|e| anyhow::anyhow!("slot {i} receive: {e:?}"))?
            {
                match slot.apply(&sample)? {
                    Ok(applied) => {
                        steps += 1;
                        progressed = true;
                        *last = Some(Instant::now());
                        if applied.ended {
                            episodes += 1;
                            if let Some(end) = slot.take_terminal() {
                                let _ = publisher.send_copy(end);
                            }
                        }
                        publisher
                            .send_copy(*slot.observation())
                            .map_err(|e| anyhow::anyhow!("slot {i} send: {e:?}"))?;
                    }
                    Err(_) => dropped += 1,
                }
            }
        }
        // A slot whose actor died or went silent: logged, and its episode
        // restarted for whoever attaches next.
        for (i, (slot, publisher, _, _, _, last)) in slots.iter_mut().enumerate() {
            if last.is_some_and(|t| t.elapsed() >= SILENT) {
                *last = None;
                slot.restart()?;
                let _ = publisher.send_copy(*slot.observation());
                eprintln!(
                    "sim-proc: slot {i}: no command for {} s; freed, episode restarted",
                    SILENT.as_secs()
                );
            }
        }
        if report.elapsed() >= Duration::from_secs(10) {
            eprintln!("sim-proc: {steps} steps, {episodes} episodes, {dropped} commands dropped");
            report = Instant::now();
        }
        // Spin briefly while commands flow, then sleep in short naps.
        idle = if progressed { 0 } else { idle + 1 };
        let nap = if idle < 100 {
            Duration::ZERO
        } else {
            Duration::from_micros(200)
        };
        if !graph.wait(nap) {
            break;
        }
    }
    eprintln!(
        "sim-proc: stopped after {steps} steps, {episodes} episodes, {dropped} commands dropped"
    );
    Ok(())
}
