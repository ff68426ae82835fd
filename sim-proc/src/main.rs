//! `sim-proc`: the simulator process. It serves `--slots` environment
//! slots of one scenario over iceoryx2 (see `common::graph`): each slot
//! publishes its observation and steps when the command answering it
//! arrives. Stale, foreign-version and non-finite commands are dropped and
//! counted. Stops on SIGINT or SIGTERM.

use anyhow::Context;
use clap::Parser;
use common::graph::{EpisodeSummary, GRAPH_VERSION, Graph, SlotMode};
use common::msg::{Command, MapHeader, Observation, WireObstacle};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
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
    /// train (training seeds) or eval (evaluation seeds, each run once).
    #[arg(long, value_enum, default_value_t = SlotMode::Train)]
    mode: SlotMode,
    /// eval: the seeds, e.g. `0..100` or `3,7,1000..1010`, dealt to the
    /// slots in turn (slot i of K runs the i-th, (i+K)-th, ...). Default:
    /// the scenario's evaluation seeds.
    #[arg(long)]
    seeds: Option<String>,
}

/// A driven slot without commands this long is freed.
const SILENT: Duration = Duration::from_secs(10);

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("sim-proc: error: {e:#}");
        std::process::exit(1);
    }
}

/// An ended episode's metrics on the wire.
fn summary(slot: usize, m: &sim_proc::env::EpisodeMetrics) -> EpisodeSummary {
    EpisodeSummary {
        version: GRAPH_VERSION,
        slot: slot as u32,
        episode: m.episode,
        eval_seed: m.eval_seed.unwrap_or(0),
        eval: m.eval_seed.is_some() as u32,
        outcome: m.outcome.code(),
        steps: m.steps,
        time_s: m.time_s,
        path_m: m.path_length_m,
        min_clearance_m: m.min_clearance_m,
        start_clearance_m: m.start_clearance_m,
        jerk: m.jerk,
        return_: m.return_,
        clamped_commands: m.clamped_commands,
        pedestrian_collision: m.pedestrian_collision as u32,
        passive_collision: m.passive_collision as u32,
        min_pedestrian_gap_m: m.min_pedestrian_gap_m,
        intimate_steps: m.intimate_steps,
    }
}

type Factory<T, H> = PortFactory<ipc::Service, T, H>;
type MapPublisher = Publisher<ipc::Service, [WireObstacle], MapHeader>;

/// A slot's ports, and the services they belong to.
struct Ports {
    obs: Publisher<ipc::Service, Observation, ()>,
    map: MapPublisher,
    cmd: Subscriber<ipc::Service, Command, ()>,
    /// Kept so the services live as long as their ports.
    _services: Services,
}

type Services = (
    Factory<Observation, ()>,
    Factory<[WireObstacle], MapHeader>,
    Factory<Command, ()>,
);

/// Sends the slot's current map, before its episode's first observation.
fn send_map(slot: &Slot, publisher: &MapPublisher) -> anyhow::Result<()> {
    let (header, obstacles) = slot.map_message()?;
    let mut sample = publisher
        .loan_slice_uninit(obstacles.len())
        .map_err(|e| anyhow::anyhow!("map loan: {e:?}"))?;
    *sample.user_header_mut() = header;
    sample
        .write_from_slice(&obstacles)
        .send()
        .map_err(|e| anyhow::anyhow!("map send: {e:?}"))?;
    Ok(())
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
    let eval_seeds = match (args.mode, &args.seeds) {
        (SlotMode::Train, None) => None,
        (SlotMode::Train, Some(_)) => anyhow::bail!("--seeds: only with --mode eval"),
        (SlotMode::Eval, None) => Some(cfg.seeds.eval_seeds()),
        (SlotMode::Eval, Some(spec)) => {
            Some(common::config::parse_seeds(spec).map_err(|e| anyhow::anyhow!("--seeds: {e}"))?)
        }
    };
    if let Some(seeds) = &eval_seeds {
        anyhow::ensure!(
            seeds.len() >= args.slots,
            "--slots {}: more slots than the {} evaluation seeds",
            args.slots,
            seeds.len()
        );
    }
    let graph = Graph::new(&args.run, "sim")?;
    let results_service = graph.results()?;
    let results = results_service
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("results publisher: {e:?}"))?;
    let mut slots = Vec::with_capacity(args.slots);
    for i in 0..args.slots {
        let mode = match &eval_seeds {
            None => Mode::Train,
            Some(seeds) => Mode::Eval(seeds.iter().copied().skip(i).step_by(args.slots).collect()),
        };
        let slot = Slot::new(slot_config(&cfg, i), mode)?;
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
        let map = graph.map(i)?;
        let map_publisher = map
            .publisher_builder()
            .initial_max_slice_len(cfg.obstacles.count.max(1))
            .create()
            .map_err(|e| anyhow::anyhow!("slot {i} map publisher: {e:?}"))?;
        send_map(&slot, &map_publisher)?;
        publisher
            .send_copy(*slot.observation())
            .map_err(|e| anyhow::anyhow!("slot {i}: {e:?}"))?;
        let ports = Ports {
            obs: publisher,
            map: map_publisher,
            cmd: subscriber,
            _services: (obs, map, cmd),
        };
        slots.push((slot, ports, None::<Instant>));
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
        for (i, (slot, ports, last)) in slots.iter_mut().enumerate() {
            // Delivers the current map and observation (history 1) to an
            // actor that has just attached.
            let _ = ports.map.update_connections();
            let _ = ports.obs.update_connections();
            while let Some(sample) = ports
                .cmd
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
                            if let Some(m) = slot.take_metrics() {
                                let _ = results.send_copy(summary(i, &m));
                            }
                            if let Some(end) = slot.take_terminal() {
                                let _ = ports.obs.send_copy(end);
                            }
                            if slot.finished() {
                                *last = None;
                                continue;
                            }
                            send_map(slot, &ports.map)?;
                        }
                        ports
                            .obs
                            .send_copy(*slot.observation())
                            .map_err(|e| anyhow::anyhow!("slot {i} send: {e:?}"))?;
                    }
                    Err(_) => dropped += 1,
                }
            }
        }
        // A slot whose actor died or went silent: logged, and its episode
        // restarted for whoever attaches next.
        for (i, (slot, ports, last)) in slots.iter_mut().enumerate() {
            if last.is_some_and(|t| t.elapsed() >= SILENT) {
                *last = None;
                if eval_seeds.is_some() {
                    // An evaluation episode belongs to its seed: it waits
                    // for its actor (or the next one) to go on.
                    eprintln!(
                        "sim-proc: slot {i}: no command for {} s; the episode waits",
                        SILENT.as_secs()
                    );
                    continue;
                }
                slot.restart()?;
                send_map(slot, &ports.map)?;
                let _ = ports.obs.send_copy(*slot.observation());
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
