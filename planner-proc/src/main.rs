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
use common::config::ScenarioConfig;
use common::graph::{
    Bell, EpisodeReport, EpisodeSummary, GRAPH_VERSION, Graph, PlanHeader, SlotMode, TICK, Topic,
    Waiter,
};
use common::graph::{Command, Observation};
use common::planner_config::PlannerConfig;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use planner_proc::actor::{Actor, ActorSettings, EpisodeEnd, Pace, Step};
use planner_proc::learned::Policy;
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
    let scenario = ScenarioConfig::resolve(&args.scenario)
        .with_context(|| format!("scenario `{}`", args.scenario))?;
    let planner_config = match &args.planner_config {
        Some(p) => PlannerConfig::from_file(p)?,
        None => PlannerConfig::default(),
    };
    let policy = match &args.weights {
        Some(p) => Some(Policy::from_file(p)?),
        None => None,
    };
    let max_steps = scenario.episode.max_steps as usize;
    let mut actor = Actor::new(
        ActorSettings {
            actor: args.actor,
            actors: args.actors,
            slot: args.slot,
            mode: args.mode,
            planner: args.planner,
            scenario,
            planner_config,
            epsilon: args.epsilon,
            epsilon_start: args.epsilon_start,
            epsilon_decay: args.epsilon_decay,
            epsilon_min: args.epsilon_min,
            first_episode: args.first_episode,
            batch: args.batch,
            n_step: args.n_step,
            gamma: args.gamma,
            action_noise: args.action_noise,
            seed: args.seed,
            record_every: args.record.as_ref().map(|_| args.record_every),
            pace: args.pace.map(|transitions_per_update| Pace {
                transitions_per_update,
                warmup: args.warmup,
            }),
        },
        policy,
    )?;

    let graph = Graph::new(&args.run, &format!("actor{}", args.actor))?;
    let obs_service = graph.obs(args.slot)?;
    let obs_sub = obs_service
        .subscriber_builder()
        .create()
        .context("obs subscriber")?;
    let map_service = graph.map(args.slot)?;
    let map_sub = map_service
        .subscriber_builder()
        .create()
        .context("map subscriber")?;
    let cmd_service = graph.cmd(args.slot)?;
    let cmd_pub = cmd_service
        .publisher_builder()
        .create()
        .context("cmd publisher")?;
    let obs_inbox = graph.inbox(Topic::Obs(args.slot))?;
    let weights_service = graph.weights()?;
    let weights_sub = weights_service
        .subscriber_builder()
        .create()
        .context("weights subscriber")?;
    let weights_inbox = graph.inbox(Topic::Weights)?;
    let transitions_service = graph.transitions()?;
    let mut transitions_pub = None;
    let episodes_service = graph.episodes()?;
    let episodes_pub = episodes_service
        .publisher_builder()
        .create()
        .context("episodes publisher")?;
    // An eval actor reports each episode's planning times.
    let plans_service = graph.plans()?;
    let plans_pub = match args.mode {
        SlotMode::Train => None,
        SlotMode::Eval => Some(
            plans_service
                .publisher_builder()
                .initial_max_slice_len(max_steps + 1)
                .create()
                .context("plans publisher")?,
        ),
    };
    // Recording: the simulator's metrics of each episode, for its result.
    let results_service = graph.results()?;
    let results_sub = match &args.record {
        Some(_) => Some(
            results_service
                .subscriber_builder()
                .create()
                .context("results subscriber")?,
        ),
        None => None,
    };
    // Created last: their arrival wakes the simulator and the learner,
    // which deliver the current observation and weights (history 1) to the
    // subscribers above and ring.
    let cmd_bell = graph.bell(Topic::Cmd)?;
    let transitions_bell = graph.bell(Topic::Transitions)?;
    eprintln!(
        "planner-proc: actor {} on slot {} of run {} ({}, {:?})",
        args.actor, args.slot, args.run, args.planner, args.mode
    );

    // Sleeps until the simulator's observation or the learner's weights
    // ring, handles what came, sends what it owes, and sleeps again.
    let waiter = Waiter::new()?;
    let _attached = [waiter.attach(&obs_inbox)?, waiter.attach(&weights_inbox)?];
    let ports = Out {
        cmd: cmd_pub,
        cmd_bell,
        episodes: episodes_pub,
        plans: plans_pub,
        results: results_sub,
    };
    let mut waiting: Option<Observation> = None;
    // From each publication to its arrival here, ns, after the first
    // (same clock as the learner's on one machine; across machines, as
    // good as their sync).
    let mut delays = Vec::new();
    let arrived =
        || obs_sub.has_samples().unwrap_or(true) || weights_sub.has_samples().unwrap_or(true);
    while waiter.wait_for(arrived, TICK)? {
        // The inboxes before the messages they announce.
        obs_inbox.drain();
        weights_inbox.drain();
        while let Some(sample) = weights_sub.receive().context("weights")? {
            let h = *sample.user_header();
            if h.version == GRAPH_VERSION {
                let held = actor.weights_version();
                actor.on_weights(h.weights_version, sample.payload());
                // Weights it took, but not its first: that one may be an
                // old publication kept for newcomers (history), not one
                // in flight.
                if actor.weights_version() > held && held > 0 && h.published_ns > 0 {
                    delays.push(common::graph::unix_ns().saturating_sub(h.published_ns));
                }
                actor.on_learner_updates(h.updates);
            }
        }
        while let Some(sample) = map_sub.receive().context("map")? {
            if let Err(e) = actor.on_map(sample.user_header(), sample.payload()) {
                eprintln!("planner-proc: slot {}: {e}; map dropped", args.slot);
            }
        }
        // The observation that waited for weights or its map, then the new
        // ones, read in place in shared memory.
        if let Some(obs) = waiting.take() {
            waiting = handle(&mut actor, &ports, &args, &obs)?;
        }
        while let Some(sample) = obs_sub.receive().context("obs")? {
            if let Some(w) = handle(&mut actor, &ports, &args, &sample)? {
                waiting = Some(w);
            }
        }
        // Full batches go to the learner, written straight into loaned
        // shared memory.
        while let Some(n) = actor.batch_len() {
            if transitions_pub.is_none() {
                transitions_pub = Some(
                    transitions_service
                        .publisher_builder()
                        .initial_max_slice_len(n)
                        .create()
                        .context("transitions publisher")?,
                );
            }
            let publisher = transitions_pub.as_ref().expect("created above");
            let mut sample = publisher.loan_slice_uninit(n).context("transitions loan")?;
            let header = actor.write_batch(sample.payload_mut());
            *sample.user_header_mut() = header;
            // SAFETY: `write_batch` wrote every float of the slice.
            let sample = unsafe { sample.assume_init() };
            sample.send().context("transitions send")?;
            transitions_bell.ring();
        }
    }
    eprintln!(
        "planner-proc: actor {} stopped after {} episodes (weights version {}, {} messages dropped)",
        args.actor,
        actor.episodes_done(),
        actor.weights_version(),
        actor.dropped()
    );
    delays.sort_unstable();
    let q = |q| common::stats::nearest_rank(&delays, q).map_or(f64::NAN, |d| d as f64 / 1e6);
    if !delays.is_empty() {
        eprintln!(
            "planner-proc: weights delay ms median {:.3} p99 {:.3} over {} publications",
            q(0.5),
            q(0.99),
            delays.len()
        );
    }
    Ok(())
}

/// Where an actor sends what its observations ask of it.
struct Out {
    cmd: Publisher<ipc::Service, Command, ()>,
    cmd_bell: Bell,
    episodes: Publisher<ipc::Service, EpisodeReport, ()>,
    plans: Option<Publisher<ipc::Service, [f32], PlanHeader>>,
    results: Option<Subscriber<ipc::Service, EpisodeSummary, ()>>,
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
