//! `planner-proc`: one actor of the process graph. It drives one
//! environment slot of `sim-proc` over iceoryx2 (see `common::graph`); what
//! it does with each message is `planner_proc::actor::Actor`.
//!
//! - `--mode train`: the latest published policy acts with exploration
//!   (the paper's epsilon schedule over this actor's episodes, or Ape-X's
//!   constant epsilon for actor i of N); n-step transitions go to the
//!   learner in batches; new weights are loaded when their version changes.
//!   With `--planner td3-dwa` (or `dqn-dwa`) the fused planner on that
//!   policy acts instead, and its commands are stored as the actions.
//! - `--mode eval`: any planner drives the slot greedily (the learned ones
//!   on the latest published weights, or `--weights FILE`).
//!
//! Every finished episode is reported on the run's `episodes` service.
//! Stops on SIGINT or SIGTERM.

use anyhow::Context;
use clap::Parser;
use common::graph::{
    Bell, Command, EpisodeReport, EpisodeSummary, GRAPH_VERSION, Graph, Inbox, MapHeader,
    Observation, PlanHeader, SlotMode, TICK, Topic, TransitionHeader, Waiter, WeightsHeader,
    WireObstacle,
};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSub;
use planner_proc::actor::{Actor, EpisodeEnd, Step};
use planner_proc::record::ResultRecord;
use std::path::Path;

use planner_proc::cli::ActorArgs as Args;

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("planner-proc: error: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let (settings, policy) = args.settings()?;
    let max_steps = settings.scenario.episode.max_steps as usize;
    let mut actor = Actor::new(settings, policy)?;
    let graph = Graph::new(&args.run, &format!("actor{}", args.actor))?;
    let inbound = In::open(&graph, args.slot)?;
    let mut out = Out::open(&graph, &args, max_steps)?;
    eprintln!(
        "planner-proc: actor {} on slot {} of run {} ({}, {:?})",
        args.actor, args.slot, args.run, args.planner, args.mode
    );
    // Sleeps until the simulator's observation or the learner's weights
    // ring, handles what came, sends what it owes, and sleeps again.
    let waiter = Waiter::new()?;
    let _attached = [
        waiter.attach(&inbound.obs_inbox)?,
        waiter.attach(&inbound.weights_inbox)?,
    ];
    let mut waiting: Option<Observation> = None;
    let mut delays = Delays::default();
    while waiter.wait_for(|| inbound.arrived(), TICK)? {
        // The inboxes before the messages they announce.
        inbound.obs_inbox.drain();
        inbound.weights_inbox.drain();
        inbound.weights(&mut actor, &mut delays)?;
        inbound.maps(&mut actor, args.slot)?;
        // The observation that waited for weights or its map, then the new
        // ones, read in place in shared memory.
        if let Some(obs) = waiting.take() {
            waiting = handle(&mut actor, &out, &args, &obs)?;
        }
        while let Some(sample) = inbound.obs.receive().context("obs")? {
            if let Some(w) = handle(&mut actor, &out, &args, &sample)? {
                waiting = Some(w);
            }
        }
        out.batches(&mut actor)?;
    }
    eprintln!(
        "planner-proc: actor {} stopped after {} episodes (weights version {}, {} messages dropped)",
        args.actor,
        actor.episodes_done(),
        actor.weights_version(),
        actor.dropped()
    );
    delays.report();
    Ok(())
}

/// What an actor hears: its slot's observations and maps, the learner's
/// weights, and the doorbells that announce them.
struct In {
    obs: Subscriber<ipc::Service, Observation, ()>,
    map: Subscriber<ipc::Service, [WireObstacle], MapHeader>,
    weights: Subscriber<ipc::Service, [u8], WeightsHeader>,
    obs_inbox: Inbox,
    weights_inbox: Inbox,
}

impl In {
    fn open(graph: &Graph, slot: usize) -> anyhow::Result<Self> {
        Ok(Self {
            obs: graph
                .obs(slot)?
                .subscriber_builder()
                .create()
                .context("obs subscriber")?,
            map: graph
                .map(slot)?
                .subscriber_builder()
                .create()
                .context("map subscriber")?,
            weights: graph
                .weights()?
                .subscriber_builder()
                .create()
                .context("weights subscriber")?,
            obs_inbox: graph.inbox(Topic::Obs(slot))?,
            weights_inbox: graph.inbox(Topic::Weights)?,
        })
    }

    /// Whether an observation or weights wait.
    fn arrived(&self) -> bool {
        self.obs.has_samples().unwrap_or(true) || self.weights.has_samples().unwrap_or(true)
    }

    /// The learner's weights of this graph's version, handed to the
    /// actor (which keeps the newest), their delays measured.
    fn weights(&self, actor: &mut Actor, delays: &mut Delays) -> anyhow::Result<()> {
        while let Some(sample) = self.weights.receive().context("weights")? {
            let h = *sample.user_header();
            if h.version == GRAPH_VERSION {
                let held = actor.weights_version();
                actor.on_weights(h.weights_version, sample.payload());
                // Weights it took, but not its first: that one may be an
                // old publication kept for newcomers (history), not one
                // in flight.
                if actor.weights_version() > held && held > 0 && h.published_ns > 0 {
                    delays
                        .0
                        .push(common::graph::unix_ns().saturating_sub(h.published_ns));
                }
                actor.on_learner_updates(h.updates);
            }
        }
        Ok(())
    }

    /// The slot's maps, handed to the actor; a bad one is said and
    /// dropped.
    fn maps(&self, actor: &mut Actor, slot: usize) -> anyhow::Result<()> {
        while let Some(sample) = self.map.receive().context("map")? {
            if let Err(e) = actor.on_map(sample.user_header(), sample.payload()) {
                eprintln!("planner-proc: slot {slot}: {e}; map dropped");
            }
        }
        Ok(())
    }
}

/// From each publication of weights to its arrival here, ns, after the
/// first (the same clock as the learner's on one machine; across
/// machines, as good as their sync).
#[derive(Default)]
struct Delays(Vec<u64>);

impl Delays {
    fn report(mut self) {
        let delays = &mut self.0;
        if delays.is_empty() {
            return;
        }
        delays.sort_unstable();
        let q = |q| common::stats::nearest_rank(delays, q).map_or(f64::NAN, |d| d as f64 / 1e6);
        eprintln!(
            "planner-proc: weights delay ms median {:.3} p99 {:.3} over {} publications",
            q(0.5),
            q(0.99),
            delays.len()
        );
    }
}

/// Where an actor sends what its observations ask of it, and its batches.
struct Out {
    cmd: Publisher<ipc::Service, Command, ()>,
    cmd_bell: Bell,
    episodes: Publisher<ipc::Service, EpisodeReport, ()>,
    /// An evaluation actor's planning times of each episode.
    plans: Option<Publisher<ipc::Service, [f32], PlanHeader>>,
    /// Recording: the simulator's metrics of each episode, for its result.
    results: Option<Subscriber<ipc::Service, EpisodeSummary, ()>>,
    transitions_service: PubSub<ipc::Service, [f32], TransitionHeader>,
    /// Created with the first batch's size.
    transitions: Option<Publisher<ipc::Service, [f32], TransitionHeader>>,
    transitions_bell: Bell,
}

impl Out {
    fn open(graph: &Graph, args: &Args, max_steps: usize) -> anyhow::Result<Self> {
        let plans = match args.mode {
            SlotMode::Train => None,
            SlotMode::Eval => Some(
                graph
                    .plans()?
                    .publisher_builder()
                    .initial_max_slice_len(max_steps + 1)
                    .create()
                    .context("plans publisher")?,
            ),
        };
        let results = match &args.record {
            Some(_) => Some(
                graph
                    .results()?
                    .subscriber_builder()
                    .create()
                    .context("results subscriber")?,
            ),
            None => None,
        };
        let cmd = graph
            .cmd(args.slot)?
            .publisher_builder()
            .create()
            .context("cmd publisher")?;
        let episodes = graph
            .episodes()?
            .publisher_builder()
            .create()
            .context("episodes publisher")?;
        Ok(Self {
            cmd,
            episodes,
            plans,
            results,
            transitions_service: graph.transitions()?,
            transitions: None,
            // Created last: their arrival wakes the simulator and the
            // learner, which deliver the current observation and weights
            // (history 1) to the subscribers, opened before, and ring.
            cmd_bell: graph.bell(Topic::Cmd)?,
            transitions_bell: graph.bell(Topic::Transitions)?,
        })
    }

    /// Full batches to the learner, written straight into loaned shared
    /// memory.
    fn batches(&mut self, actor: &mut Actor) -> anyhow::Result<()> {
        while let Some(n) = actor.batch_len() {
            if self.transitions.is_none() {
                self.transitions = Some(
                    self.transitions_service
                        .publisher_builder()
                        .initial_max_slice_len(n)
                        .create()
                        .context("transitions publisher")?,
                );
            }
            let publisher = self.transitions.as_ref().expect("created above");
            let mut sample = publisher.loan_slice_uninit(n).context("transitions loan")?;
            let header = actor.write_batch(sample.payload_mut());
            *sample.user_header_mut() = header;
            // SAFETY: `write_batch` wrote every float of the slice.
            let sample = unsafe { sample.assume_init() };
            sample.send().context("transitions send")?;
            self.transitions_bell.ring();
        }
        Ok(())
    }
}

/// Handles one observation: its command goes out at once (and rings the
/// simulator), an episode's end is reported (and recorded). Returns the
/// observation back when it must wait for weights or its map.
fn handle(
    actor: &mut Actor,
    out: &Out,
    args: &Args,
    obs: &Observation,
) -> anyhow::Result<Option<Observation>> {
    match actor.on_observation(obs)? {
        Step::Wait => return Ok(Some(*obs)),
        Step::Skip => {}
        Step::Command(c) => {
            out.cmd
                .loan_uninit()
                .context("cmd loan")?
                .write_payload(c)
                .send()
                .context("cmd")?;
            out.cmd_bell.ring();
        }
        Step::Ended(end) => {
            let EpisodeEnd {
                report,
                plans,
                recorder,
                no_path,
            } = *end;
            let _ = out.episodes.send_copy(report);
            if let (Some(publisher), Some((header, ms))) = (&out.plans, plans) {
                let mut sample = publisher
                    .loan_slice_uninit(ms.len())
                    .context("plans loan")?;
                *sample.user_header_mut() = header;
                sample.write_from_slice(&ms).send().context("plans send")?;
            }
            if let (Some(rec), Some(dir), Some(sub)) = (recorder, &args.record, &out.results) {
                match latest_summary(sub, args.slot, obs.episode)? {
                    Some(m) => {
                        let mut result = ResultRecord::from_summary(&m);
                        if no_path {
                            result.outcome = "no-path".into();
                        }
                        let rec = rec.finish(obs, result);
                        save(dir, args.actor, obs.episode, &rec)?;
                    }
                    None => eprintln!(
                        "planner-proc: episode {}: the simulator sent no metrics; not recorded",
                        obs.episode
                    ),
                }
            }
            if args.mode == SlotMode::Eval {
                println!(
                    "episode {}: {} after {} steps, return {:.2} (weights v{})",
                    obs.episode,
                    obs.outcome().map_or("unknown", |o| o.as_str()),
                    obs.step,
                    report.return_,
                    report.weights_version
                );
            }
        }
    }
    Ok(None)
}

/// The simulator's metrics of `episode` on `slot`, from what it has sent.
fn latest_summary(
    sub: &iceoryx2::port::subscriber::Subscriber<ipc::Service, EpisodeSummary, ()>,
    slot: usize,
    episode: u64,
) -> anyhow::Result<Option<EpisodeSummary>> {
    let mut summary = None;
    while let Some(r) = sub.receive().context("results")? {
        if r.version == GRAPH_VERSION && r.slot == slot as u32 && r.episode == episode {
            summary = Some(*r);
        }
    }
    Ok(summary)
}

/// Writes a recording into `dir` atomically. A graph started again
/// (--resume) numbers its episodes from 0 again: never overwrite.
fn save(
    dir: &Path,
    actor: usize,
    episode: u64,
    rec: &planner_proc::record::Recording,
) -> anyhow::Result<()> {
    let stem = format!("actor{actor}-episode{episode:06}-{}", rec.info.planner);
    let mut path = dir.join(format!("{stem}.mcap"));
    let mut k = 1;
    while path.exists() {
        k += 1;
        path = dir.join(format!("{stem}-{k}.mcap"));
    }
    common::container::write_atomic(&path, &rec.to_mcap()?)?;
    Ok(())
}
