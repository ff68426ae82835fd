//! `sim-proc`: the simulator process. It serves `--slots` environment
//! slots of one scenario over iceoryx2 (see `common::graph`), and in
//! training up to `--max-slots` in all: a slot beyond the first ones is
//! created when an actor asks for one (`Graph::request_slot`) and freed
//! when that actor leaves (its command publisher gone, a dead one's
//! reclaimed), so its number can be given again; a number comes back
//! with episodes of its own, not the last holder's again. Each slot
//! writes its observation straight into a loaned shared-memory sample,
//! rings the slot's doorbell, and steps when the command answering it
//! arrives. Between commands it sleeps on the commands' doorbells. Stale,
//! foreign-version and non-finite commands are dropped and counted. Stops
//! on SIGINT or SIGTERM.

use anyhow::Context;
use clap::Parser;
use common::graph::{
    Bell, EpisodeSummary, GRAPH_VERSION, Graph, SlotGrant, SlotMode, TICK, Topic, Waiter,
};
use common::mixture::Mixture;
use common::msg::{Command, MapHeader, Observation, WireObstacle};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use sim_proc::book::Book;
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
    /// train: a mixture of scenarios instead (a file `launch train`
    /// writes from a training file's `[[scenario]]` entries; see
    /// `common::mixture`).
    #[arg(long, conflicts_with_all = ["scenario", "seeds"])]
    mixture: Option<std::path::PathBuf>,
    /// Environment slots to serve (one per actor).
    #[arg(long, default_value_t = 1)]
    slots: usize,
    /// train: the most slots in all, counting those created on request.
    /// Default: --slots.
    #[arg(long)]
    max_slots: Option<usize>,
    /// train (training seeds) or eval (evaluation seeds, each run once).
    #[arg(long, value_enum, default_value_t = SlotMode::Train)]
    mode: SlotMode,
    /// eval: the seeds, e.g. `0..100` or `3,7,1000..1010`, dealt to the
    /// slots in turn (slot i of K runs the i-th, (i+K)-th, ...). Default:
    /// the scenario's evaluation seeds.
    #[arg(long)]
    seeds: Option<String>,
    /// train: keep the slot book in FILE (see `sim_proc::book`), written
    /// after each episode start. A simulator that finds it at its start
    /// goes on where the last one stood: each slot at the episode after
    /// the one it was running, and a slot made on request served again
    /// while its actor is there. A damaged book is reported and set
    /// aside: a slot whose actor outlived the last simulator then starts
    /// far ahead, the others at 0.
    #[arg(long, value_name = "FILE")]
    state: Option<std::path::PathBuf>,
    /// This simulator replaces one that died (the launcher says so): a
    /// missing book is then a lost one, not a first start, and a slot
    /// whose actor outlived the dead simulator starts far ahead.
    #[arg(long, requires = "state")]
    restarted: bool,
}

/// A driven slot without commands this long has its episode restarted
/// (and, made on request, is freed if its actor is gone).
const SILENT: Duration = Duration::from_secs(10);

/// How long the actor of a slot made on request has to connect.
const GRACE: Duration = Duration::from_secs(30);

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
    /// Rung after each observation (and map).
    obs_bell: Bell,
    /// Kept so the services live as long as their ports (and to see
    /// whether the slot's actor is still there).
    services: Services,
}

/// Writes the slot's current observation into a loaned sample (zeroed
/// first: a plain-data struct, and all-zero bytes are a valid one), sends
/// it and rings the slot's doorbell.
fn send_observation(slot: &Slot, ports: &Ports) -> anyhow::Result<()> {
    let mut sample = ports
        .obs
        .loan_uninit()
        .map_err(|e| anyhow::anyhow!("observation loan: {e:?}"))?;
    // SAFETY: `Observation` is `#[repr(C)]` plain data (integers and
    // floats), for which all-zero bytes are a valid value.
    let mut sample = unsafe {
        sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
        sample.assume_init()
    };
    slot.observe(sample.payload_mut());
    sample
        .send()
        .map_err(|e| anyhow::anyhow!("observation send: {e:?}"))?;
    ports.obs_bell.ring();
    Ok(())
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

/// A slot being served: the environment, its ports, and when its actor
/// last commanded it.
struct Served {
    slot: Slot,
    ports: Ports,
    last: Option<Instant>,
    /// Created on request (when): freed when its actor leaves.
    requested: Option<Instant>,
    /// Its actor has sent a command.
    driven: bool,
}

/// Puts slot `i`, made on request (or served again for its actor), into
/// the table: freed when its actor leaves.
fn serve_requested(slots: &mut Vec<Option<Served>>, i: usize, slot: Slot, ports: Ports) {
    if slots.len() <= i {
        slots.resize_with(i + 1, || None);
    }
    slots[i] = Some(Served {
        slot,
        ports,
        last: None,
        requested: Some(Instant::now()),
        driven: false,
    });
}

/// Opens slot `i`'s services and sends its first map and observation:
/// episode `episode` of the training seeds of `seeds`, or the first of
/// `mode`'s evaluation seeds.
fn open_slot(
    graph: &Graph,
    mixture: &Mixture,
    i: usize,
    seeds: usize,
    mode: Mode,
    episode: u64,
) -> anyhow::Result<(Slot, Ports)> {
    let slot = match mode {
        Mode::Train => Slot::mixed(mixture, seeds, episode)?,
        Mode::Eval(_) => Slot::new(slot_config(mixture.first(), seeds), mode)?,
    };
    let most_obstacles = mixture
        .scenarios()
        .map(|c| c.obstacles.count)
        .max()
        .unwrap_or(0);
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
        .initial_max_slice_len(most_obstacles.max(1))
        .create()
        .map_err(|e| anyhow::anyhow!("slot {i} map publisher: {e:?}"))?;
    send_map(&slot, &map_publisher)?;
    let ports = Ports {
        obs: publisher,
        map: map_publisher,
        cmd: subscriber,
        obs_bell: graph.bell(Topic::Obs(i))?,
        services: (obs, map, cmd),
    };
    send_observation(&slot, &ports)?;
    Ok((slot, ports))
}

fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=common::graph::MAX_ACTORS).contains(&args.slots),
        "--slots {}: must lie in 1..={}",
        args.slots,
        common::graph::MAX_ACTORS
    );
    let mixture = match &args.mixture {
        Some(path) => {
            anyhow::ensure!(
                args.mode == SlotMode::Train,
                "--mixture: only with --mode train"
            );
            Mixture::from_toml_file(path)?
        }
        None => Mixture::single(
            common::config::ScenarioConfig::resolve(&args.scenario)
                .with_context(|| format!("scenario `{}`", args.scenario))?,
        ),
    };
    let cfg = mixture.first();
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
    anyhow::ensure!(
        args.state.is_none() || args.mode == SlotMode::Train,
        "--state: only with --mode train"
    );
    // A book that cannot be read is said and set aside, and the book is
    // written anew.
    // A first start without a book starts every slot at 0, even where
    // an actor is already waiting on it.
    let (book, trusted) = match &args.state {
        Some(path) if path.exists() => match std::fs::read_to_string(path)
            .map_err(|e| e.to_string())
            .and_then(|text| Book::from_toml(&text).map_err(|e| e.to_string()))
        {
            Ok(book) => (book, true),
            Err(e) => {
                eprintln!("sim-proc: slot book {}: {e}; set aside", path.display());
                (Book::default(), false)
            }
        },
        _ => (Book::default(), !args.restarted),
    };
    let resumed = book.open().count() > 0;
    let mut keeper = Keeper::new(args.state.as_deref(), book);
    let graph = Graph::new(&args.run, "sim")?;
    // Without a book to trust, a slot whose actor outlived the last
    // simulator starts far past any episode that actor can have answered
    // (it skips what it has answered, so a lower number would never be
    // driven): at the clock's seconds times 2^16, which no run reaches
    // by counting and a later start exceeds.
    let far = || {
        let secs = common::graph::unix_ns() / 1_000_000_000;
        (secs << 16).min(sim_proc::book::MAX_EPISODE / 2)
    };
    let first_episode = |keeper: &Keeper, i: usize| {
        let outlived = !trusted
            && args.state.is_some()
            && graph
                .cmd(i)
                .is_ok_and(|c| c.dynamic_config().number_of_publishers() > 0);
        if outlived {
            far()
        } else {
            keeper.book.resume_episode(i)
        }
    };
    let results_service = graph.results()?;
    let results = results_service
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("results publisher: {e:?}"))?;
    let max_slots = args.max_slots.unwrap_or(args.slots);
    anyhow::ensure!(
        (args.slots..=common::graph::MAX_SLOTS).contains(&max_slots),
        "--max-slots {max_slots}: must lie in {}..={}",
        args.slots,
        common::graph::MAX_SLOTS
    );
    anyhow::ensure!(
        max_slots == args.slots || args.mode == SlotMode::Train,
        "--max-slots: only with --mode train"
    );
    // Indexed by slot number; a freed requested slot leaves a hole.
    let mut slots: Vec<Option<Served>> = Vec::with_capacity(max_slots);
    for i in 0..args.slots {
        let mode = match &eval_seeds {
            None => Mode::Train,
            Some(seeds) => Mode::Eval(seeds.iter().copied().skip(i).step_by(args.slots).collect()),
        };
        let episode = match mode {
            Mode::Train => first_episode(&keeper, i),
            Mode::Eval(_) => 0,
        };
        // Written before the episode's first observation goes out.
        keeper.running(i, episode);
        let (slot, ports) = open_slot(&graph, &mixture, i, i, mode, episode)?;
        slots.push(Some(Served {
            slot,
            ports,
            last: None,
            requested: None,
            driven: false,
        }));
    }
    // Resuming: a slot made on request is served again while an actor
    // still commands it (it has the grace to drive it), with the seeds it
    // had; one whose actor is gone is free.
    let held: Vec<(usize, u32)> = keeper
        .book
        .open()
        .filter(|(i, e)| e.requested && *i >= args.slots)
        .map(|(i, e)| (i, e.created))
        .collect();
    for (i, created) in held {
        let commanded = i < max_slots
            && graph
                .cmd(i)
                .is_ok_and(|c| c.dynamic_config().number_of_publishers() > 0);
        if !commanded {
            keeper.freed(i);
            continue;
        }
        let seeds = i + common::graph::MAX_SLOTS * (created as usize - 1);
        let episode = keeper.book.resume_episode(i);
        keeper.running(i, episode);
        let (slot, ports) = open_slot(&graph, &mixture, i, seeds, Mode::Train, episode)?;
        serve_requested(&mut slots, i, slot, ports);
        eprintln!("sim-proc: slot {i} served again for its actor");
    }
    // Actors ring one doorbell after each command; requesters another.
    let commands = graph.inbox(Topic::Cmd)?;
    let requests = graph.inbox(Topic::Slots)?;
    let slots_service = graph.slots()?;
    let server = slots_service
        .server_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("slots server: {e:?}"))?;
    let waiter = Waiter::new()?;
    let _attached = [waiter.attach(&commands)?, waiter.attach(&requests)?];
    eprintln!(
        "sim-proc: run {} serving {} slot(s) of {} (at most {max_slots}){}",
        args.run,
        args.slots,
        mixture.describe(),
        if resumed {
            ", going on from its slot book"
        } else {
            ""
        }
    );
    let (mut steps, mut dropped, mut episodes) = (0u64, 0u64, 0u64);
    let mut report = Instant::now();
    // Sleeps until an actor's command (or its arrival) or a request
    // rings, or a tick passes for the checks below.
    let commands_waiting = |slots: &[Option<Served>]| {
        slots
            .iter()
            .flatten()
            .any(|s| s.ports.cmd.has_samples().unwrap_or(true))
    };
    while waiter.wait_for(|| commands_waiting(&slots), TICK)? {
        let rang = commands.drain();
        requests.drain();
        // A slot for each requester, while there is room: the lowest
        // number free.
        while let Some(request) = server
            .receive()
            .map_err(|e| anyhow::anyhow!("slot requests: {e:?}"))?
        {
            // A number is free when no slot holds it and no actor still
            // commands it (one that outlived its slot).
            let unused = |i: usize| {
                slots.get(i).is_none_or(|s| s.is_none())
                    && graph
                        .cmd(i)
                        .is_ok_and(|c| c.dynamic_config().number_of_publishers() == 0)
            };
            let free = (0..max_slots).find(|&i| unused(i));
            let mut grant = SlotGrant {
                version: GRAPH_VERSION,
                granted: 0,
                slot: 0,
                max_slots: max_slots as u32,
            };
            let opened = match free {
                _ if request.version != GRAPH_VERSION => Err(format!(
                    "it speaks graph version {}, this {GRAPH_VERSION}",
                    request.version
                )),
                None => Err(format!("all {max_slots} slots are taken")),
                Some(i) => {
                    // Each creation of a number has training seeds of its
                    // own. Booked before its first observation goes out.
                    let seeds = i + common::graph::MAX_SLOTS * keeper.book.get(i).created as usize;
                    keeper.created(i);
                    keeper.running(i, 0);
                    open_slot(&graph, &mixture, i, seeds, Mode::Train, 0)
                        .map(|opened| (i, opened))
                        .map_err(|e| {
                            keeper.freed(i);
                            format!("slot {i}: {e:#}")
                        })
                }
            };
            match opened {
                Ok((i, (slot, ports))) => {
                    serve_requested(&mut slots, i, slot, ports);
                    grant.granted = 1;
                    grant.slot = i as u32;
                    eprintln!("sim-proc: slot {i} created for process {}", request.pid);
                }
                Err(why) => eprintln!(
                    "sim-proc: a slot request from process {} refused: {why}",
                    request.pid
                ),
            }
            let _ = request.send_copy(grant);
        }
        for (i, served) in slots.iter_mut().enumerate() {
            let Some(Served {
                slot,
                ports,
                last,
                driven,
                ..
            }) = served
            else {
                continue;
            };
            // Delivers the current map and observation (history 1) to an
            // actor that has just attached, and wakes it.
            let _ = ports.map.update_connections();
            let _ = ports.obs.update_connections();
            if rang.attached {
                ports.obs_bell.ring();
            }
            while let Some(sample) = ports
                .cmd
                .receive()
                .map_err(|e| anyhow::anyhow!("slot {i} receive: {e:?}"))?
            {
                match slot.apply(&sample)? {
                    Ok(applied) => {
                        steps += 1;
                        *last = Some(Instant::now());
                        *driven = true;
                        if applied.ended {
                            episodes += 1;
                            if let Some(m) = slot.take_metrics() {
                                let _ = results.send_copy(summary(i, &m));
                            }
                            if let Some(end) = slot.take_terminal() {
                                ports
                                    .obs
                                    .send_copy(end)
                                    .map_err(|e| anyhow::anyhow!("slot {i} send: {e:?}"))?;
                                ports.obs_bell.ring();
                            }
                            if slot.finished() {
                                *last = None;
                                continue;
                            }
                            keeper.running(i, slot.observation().episode);
                            send_map(slot, &ports.map)?;
                        }
                        send_observation(slot, ports)
                            .map_err(|e| e.context(format!("slot {i}")))?;
                    }
                    Err(_) => dropped += 1,
                }
            }
        }
        // A silent actor may have died without a word: its publisher is
        // counted until its node is reclaimed.
        if slots
            .iter()
            .flatten()
            .any(|s| s.last.is_some_and(|t| t.elapsed() >= SILENT))
        {
            common::graph::reclaim_dead_nodes();
        }
        // A requested slot whose actor left (its command publisher is
        // gone, after it drove the slot or past the grace to connect) is
        // freed; one whose actor is there but silent keeps it.
        for (i, served) in slots.iter_mut().enumerate() {
            let leave = served.as_ref().is_some_and(|s| {
                s.requested.is_some_and(|at| {
                    (s.driven || at.elapsed() >= GRACE)
                        && s.ports.services.2.dynamic_config().number_of_publishers() == 0
                })
            });
            if leave {
                *served = None;
                keeper.freed(i);
                eprintln!("sim-proc: slot {i}: its actor left; freed");
            }
        }
        // A slot whose actor died or went silent: logged, and its episode
        // restarted for whoever attaches next.
        for (i, served) in slots.iter_mut().enumerate() {
            let Some(Served {
                slot, ports, last, ..
            }) = served
            else {
                continue;
            };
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
                keeper.running(i, slot.observation().episode);
                send_map(slot, &ports.map)?;
                send_observation(slot, ports)?;
                eprintln!(
                    "sim-proc: slot {i}: no command for {} s; episode restarted",
                    SILENT.as_secs()
                );
            }
        }
        if report.elapsed() >= Duration::from_secs(10) {
            eprintln!("sim-proc: {steps} steps, {episodes} episodes, {dropped} commands dropped");
            report = Instant::now();
        }
    }
    eprintln!(
        "sim-proc: stopped after {steps} steps, {episodes} episodes, {dropped} commands dropped"
    );
    Ok(())
}

/// The slot book, written to its file (`--state`) at each change, before
/// the observation that the change announces goes out: a simulator
/// killed at any point leaves a book no older than what its actors saw.
/// A temporary file renamed: a crash leaves the old book or the new one.
/// A write that fails (a full disk) is reported, and the old file
/// removed if it can be, so that a later simulator does not trust a
/// stale book (it then starts the slots whose actors remain far ahead);
/// the slots go on meanwhile, and each change tries again.
struct Keeper {
    book: Book,
    path: Option<std::path::PathBuf>,
    failing: bool,
}

impl Keeper {
    fn new(path: Option<&std::path::Path>, book: Book) -> Self {
        Self {
            book,
            path: path.map(|p| p.to_path_buf()),
            failing: false,
        }
    }

    fn running(&mut self, slot: usize, episode: u64) {
        if self.book.running(slot, episode) {
            self.save();
        }
    }

    fn created(&mut self, slot: usize) {
        self.book.created(slot);
        self.save();
    }

    fn freed(&mut self, slot: usize) {
        self.book.freed(slot);
        self.save();
    }

    fn save(&mut self) {
        let Some(path) = &self.path else {
            return;
        };
        match common::container::write_atomic(path, self.book.to_toml().as_bytes()) {
            Ok(()) => {
                if std::mem::take(&mut self.failing) {
                    eprintln!("sim-proc: slot book {} written again", path.display());
                }
            }
            Err(e) => {
                let _ = std::fs::remove_file(path);
                if !self.failing {
                    self.failing = true;
                    eprintln!(
                        "sim-proc: {e}; the slots go on, the book is removed and tried again at each change"
                    );
                }
            }
        }
    }
}
