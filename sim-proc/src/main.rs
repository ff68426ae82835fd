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
    Bell, Command, EpisodeSummary, GRAPH_VERSION, Graph, MapHeader, Observation, SlotGrant,
    SlotRequest, TICK, Topic, Waiter, WireObstacle,
};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use sim_proc::book::Book;
use sim_proc::cli::SimArgs;
use sim_proc::slot::Slot;
use sim_proc::table::{Out, SILENT, Setup, Silence, Table};
use std::time::{Duration, Instant};

fn main() {
    if let Err(e) = run(SimArgs::parse()) {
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

/// A served slot's ports, and the services they belong to.
struct Ports {
    obs: Publisher<ipc::Service, Observation, ()>,
    map: MapPublisher,
    cmd: Subscriber<ipc::Service, Command, ()>,
    /// Rung after each observation (and map).
    obs_bell: Bell,
    /// Kept so that the service lives as long as its ports, and to see
    /// whether the slot's actor is still there.
    cmd_service: Factory<Command, ()>,
    _services: (Factory<Observation, ()>, Factory<[WireObstacle], MapHeader>),
}

impl Ports {
    /// Opens slot `i`'s services and ports; its map publisher takes
    /// `most_obstacles`.
    fn open(graph: &Graph, i: usize, most_obstacles: usize) -> anyhow::Result<Self> {
        let obs = graph.obs(i)?;
        let publisher = obs
            .publisher_builder()
            .create()
            .with_context(|| format!("slot {i} obs publisher"))?;
        let cmd = graph.cmd(i)?;
        let subscriber = cmd
            .subscriber_builder()
            .create()
            .with_context(|| format!("slot {i} cmd subscriber"))?;
        let map = graph.map(i)?;
        let map_publisher = map
            .publisher_builder()
            .initial_max_slice_len(most_obstacles.max(1))
            .create()
            .with_context(|| format!("slot {i} map publisher"))?;
        Ok(Self {
            obs: publisher,
            map: map_publisher,
            cmd: subscriber,
            obs_bell: graph.bell(Topic::Obs(i))?,
            cmd_service: cmd,
            _services: (obs, map),
        })
    }

    /// Whether an actor commands the slot.
    fn commanded(&self) -> bool {
        self.cmd_service.dynamic_config().number_of_publishers() > 0
    }

    /// Writes the slot's current observation into a loaned sample (zeroed
    /// first: a plain-data struct, and all-zero bytes are a valid one),
    /// sends it and rings the slot's doorbell.
    fn send_observation(&self, slot: &Slot) -> anyhow::Result<()> {
        let mut sample = self.obs.loan_uninit().context("observation loan")?;
        // SAFETY: `Observation` is `#[repr(C)]` plain data (integers and
        // floats), for which all-zero bytes are a valid value.
        let mut sample = unsafe {
            sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
            sample.assume_init()
        };
        slot.observe(sample.payload_mut());
        sample.send().context("observation send")?;
        self.obs_bell.ring();
        Ok(())
    }

    /// Sends the slot's current map, before its episode's first
    /// observation.
    fn send_map(&self, slot: &Slot) -> anyhow::Result<()> {
        let (header, obstacles) = slot.map_message()?;
        let mut sample = self
            .map
            .loan_slice_uninit(obstacles.len())
            .context("map loan")?;
        *sample.user_header_mut() = header;
        sample
            .write_from_slice(&obstacles)
            .send()
            .context("map send")?;
        Ok(())
    }
}

/// The process around the table: the served slots' ports, where the
/// results go, and the book's file.
struct Process<'a> {
    graph: &'a Graph,
    ports: Vec<Option<Ports>>,
    results: Publisher<ipc::Service, EpisodeSummary, ()>,
    keeper: Keeper,
    most_obstacles: usize,
}

impl Process<'_> {
    /// Whether an actor commands slot number `i`: by the slot's own port
    /// where it is served, by the graph's service elsewhere.
    fn commanded(&self, i: usize) -> bool {
        match self.ports.get(i).and_then(|p| p.as_ref()) {
            Some(p) => p.commanded(),
            None => {
                i < common::graph::MAX_SLOTS
                    && self
                        .graph
                        .cmd(i)
                        .is_ok_and(|c| c.dynamic_config().number_of_publishers() > 0)
            }
        }
    }

    /// Whether a served slot has a command waiting.
    fn commands_waiting(&self) -> bool {
        self.ports
            .iter()
            .flatten()
            .any(|s| s.cmd.has_samples().unwrap_or(true))
    }

    /// Opens slot `i`'s ports.
    fn open(&mut self, i: usize) -> anyhow::Result<()> {
        if self.ports.len() <= i {
            self.ports.resize_with(i + 1, || None);
        }
        self.ports[i] = Some(Ports::open(self.graph, i, self.most_obstacles)?);
        Ok(())
    }

    /// Sends what the table said, the book written first where it changed.
    fn send(&mut self, table: &mut Table, outs: Vec<Out>) -> anyhow::Result<()> {
        if table.take_changed() {
            self.keeper.save(table.book());
        }
        for out in outs {
            let i = match &out {
                Out::Map(i) | Out::Observation(i) | Out::Terminal(i, _) | Out::Ended(i, _) => *i,
            };
            let (Some(Some(ports)), Some(slot)) = (self.ports.get(i), table.slot(i)) else {
                continue;
            };
            match out {
                Out::Map(_) => ports.send_map(slot).with_context(|| format!("slot {i}"))?,
                Out::Observation(_) => ports
                    .send_observation(slot)
                    .with_context(|| format!("slot {i}"))?,
                Out::Terminal(_, end) => {
                    ports
                        .obs
                        .send_copy(*end)
                        .with_context(|| format!("slot {i} send"))?;
                    ports.obs_bell.ring();
                }
                Out::Ended(_, m) => {
                    let _ = self.results.send_copy(summary(i, &m));
                }
            }
        }
        Ok(())
    }
}

fn run(args: SimArgs) -> anyhow::Result<()> {
    let mixture = args.scenarios()?;
    let plan = args.plan(&mixture)?;
    let (book, trusted) = open_book(&args);
    let resumed = book.open().count() > 0;
    let graph = Graph::new(&args.run, "sim")?;
    let results_service = graph.results()?;
    let results = results_service
        .publisher_builder()
        .create()
        .context("results publisher")?;
    let describe = mixture.describe();
    let most_obstacles = mixture
        .scenarios()
        .map(|c| c.obstacles.count)
        .max()
        .unwrap_or(0);
    // Without a book to trust, a slot whose actor outlived the last
    // simulator starts far past any episode that actor can have answered:
    // at the clock's seconds times 2^16, which no run reaches by counting
    // and a later start exceeds.
    let far =
        ((common::graph::unix_ns() / 1_000_000_000) << 16).min(sim_proc::book::MAX_EPISODE / 2);
    let mut p = Process {
        graph: &graph,
        ports: Vec::with_capacity(plan.max_slots),
        results,
        keeper: Keeper::new(args.state.as_deref()),
        most_obstacles,
    };
    let setup = Setup {
        mixture,
        slots: plan.slots,
        max_slots: plan.max_slots,
        eval_seeds: plan.eval_seeds,
        book,
        untrusted: !trusted,
        far,
    };
    let (mut table, outs) = Table::start(setup, &|i| p.commanded(i), Instant::now())?;
    for i in table.served().collect::<Vec<_>>() {
        p.open(i)?;
        if table.requested(i) {
            eprintln!("sim-proc: slot {i} served again for its actor");
        }
    }
    p.send(&mut table, outs)?;
    // Actors ring one doorbell after each command; requesters another.
    let commands = graph.inbox(Topic::Cmd)?;
    let requests = graph.inbox(Topic::Slots)?;
    let slots_service = graph.slots()?;
    let server = slots_service
        .server_builder()
        .create()
        .context("slots server")?;
    let waiter = Waiter::new()?;
    let _attached = [waiter.attach(&commands)?, waiter.attach(&requests)?];
    eprintln!(
        "sim-proc: run {} serving {} slot(s) of {describe} (at most {}){}",
        args.run,
        plan.slots,
        plan.max_slots,
        if resumed {
            ", going on from its slot book"
        } else {
            ""
        }
    );
    let mut report = Instant::now();
    // Sleeps until an actor's command (or its arrival) or a request
    // rings, or a tick passes for the checks below.
    while waiter.wait_for(|| p.commands_waiting(), TICK)? {
        let rang = commands.drain();
        requests.drain();
        grant(&mut p, &mut table, &server)?;
        serve_commands(&mut p, &mut table, rang.attached)?;
        // A silent actor may have died without a word: its publisher is
        // counted until its node is reclaimed.
        if table.any_silent(Instant::now()) {
            common::graph::reclaim_dead_nodes();
        }
        free_departed(&mut p, &mut table);
        restart_silent(&mut p, &mut table)?;
        if report.elapsed() >= Duration::from_secs(10) {
            eprintln!("sim-proc: {}", counts(&table));
            report = Instant::now();
        }
    }
    eprintln!("sim-proc: stopped after {}", counts(&table));
    Ok(())
}

/// What the table did so far, for the log.
fn counts(table: &Table) -> String {
    format!(
        "{} steps, {} episodes, {} commands dropped",
        table.steps, table.episodes, table.dropped
    )
}

/// The slot book of `--state`, and whether it is trusted. A book that
/// cannot be read is said and set aside (it is written anew). A first
/// start without a book trusts its absence: every slot starts at 0, even
/// where an actor is already waiting; a restart does not.
fn open_book(args: &SimArgs) -> (Book, bool) {
    match &args.state {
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
    }
}

type SlotServer = iceoryx2::port::server::Server<ipc::Service, SlotRequest, (), SlotGrant, ()>;

/// A slot for each requester, while there is room (the table's rule),
/// its ports opened before its first map and observation go out.
fn grant(p: &mut Process, table: &mut Table, server: &SlotServer) -> anyhow::Result<()> {
    while let Some(request) = server.receive().context("slot requests")? {
        let mut grant = SlotGrant {
            version: GRAPH_VERSION,
            granted: 0,
            slot: 0,
            max_slots: table.max_slots() as u32,
        };
        let opened = table
            .grant(request.version, &|i| p.commanded(i), Instant::now())
            .and_then(|(i, outs)| match p.open(i) {
                Ok(()) => Ok((i, outs)),
                Err(e) => {
                    table.free(i);
                    Err(format!("slot {i}: {e:#}"))
                }
            });
        match opened {
            Ok((i, outs)) => {
                p.send(table, outs)?;
                grant.granted = 1;
                grant.slot = i as u32;
                eprintln!("sim-proc: slot {i} created for process {}", request.pid);
            }
            Err(why) => {
                // The book may have changed (a number taken and given back).
                p.send(table, Vec::new())?;
                eprintln!(
                    "sim-proc: a slot request from process {} refused: {why}",
                    request.pid
                );
            }
        }
        let _ = request.send_copy(grant);
    }
    Ok(())
}

/// Each served slot's commands, stepped; an actor that has just attached
/// gets the current map and observation (history 1) and is woken.
fn serve_commands(p: &mut Process, table: &mut Table, attached: bool) -> anyhow::Result<()> {
    for i in table.served().collect::<Vec<_>>() {
        let Some(Some(ports)) = p.ports.get(i) else {
            continue;
        };
        let _ = ports.map.update_connections();
        let _ = ports.obs.update_connections();
        if attached {
            ports.obs_bell.ring();
        }
        while let Some(Some(ports)) = p.ports.get(i)
            && let Some(sample) = ports
                .cmd
                .receive()
                .with_context(|| format!("slot {i} receive"))?
        {
            let outs = table.command(i, &sample, Instant::now())?;
            drop(sample);
            p.send(table, outs)?;
        }
    }
    Ok(())
}

/// A requested slot whose actor left is freed, its ports closed.
fn free_departed(p: &mut Process, table: &mut Table) {
    for i in table.free_departed(&|i| p.commanded(i), Instant::now()) {
        if let Some(ports) = p.ports.get_mut(i) {
            *ports = None;
        }
        if table.take_changed() {
            p.keeper.save(table.book());
        }
        eprintln!("sim-proc: slot {i}: its actor left; freed");
    }
}

/// A slot whose actor died or went silent: its episode restarted for
/// whoever attaches next, or (evaluation) waiting for its seed's actor.
fn restart_silent(p: &mut Process, table: &mut Table) -> anyhow::Result<()> {
    let (silences, outs) = table.restart_silent(Instant::now())?;
    p.send(table, outs)?;
    for s in silences {
        match s {
            Silence::Restarted(i) => eprintln!(
                "sim-proc: slot {i}: no command for {} s; episode restarted",
                SILENT.as_secs()
            ),
            Silence::Waits(i) => eprintln!(
                "sim-proc: slot {i}: no command for {} s; the episode waits",
                SILENT.as_secs()
            ),
        }
    }
    Ok(())
}

/// The slot book's file (`--state`), written at each change before the
/// outs that the change announces go out: a simulator killed at any
/// point leaves a book no older than what its actors saw. A temporary
/// file renamed: a crash leaves the old book or the new one. A write
/// that fails (a full disk) is reported, and the old file removed if it
/// can be, so that a later simulator does not trust a stale book (it
/// then starts the slots whose actors remain far ahead); the slots go on
/// meanwhile, and each change tries again.
struct Keeper {
    path: Option<std::path::PathBuf>,
    failing: bool,
}

impl Keeper {
    fn new(path: Option<&std::path::Path>) -> Self {
        Self {
            path: path.map(|p| p.to_path_buf()),
            failing: false,
        }
    }

    fn save(&mut self, book: &Book) {
        let Some(path) = &self.path else {
            return;
        };
        match common::container::write_atomic(path, book.to_toml().as_bytes()) {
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
