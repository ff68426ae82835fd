//! `learner-proc`: the learner of the process graph. It takes transition
//! batches from any number of actors (over iceoryx2, see `common::graph`)
//! into the prioritized replay, trains TD3 (or the DQN) continuously, and
//! publishes the policy every `--publish-every` updates as one blob with a
//! version header (a late actor gets the latest at once). It checkpoints
//! every `--checkpoint-every` updates, every `--checkpoint-secs` seconds
//! and on SIGINT/SIGTERM, resumes from its checkpoint, and publishes its
//! figures about once a second. Its weights versions only grow within a
//! run, across restarts too (`--version-file`), since actors take only a
//! version newer than the one they hold. Malformed batches are dropped and
//! counted.

use anyhow::Context;
use clap::Parser;
use common::graph::{
    GRAPH_VERSION, Graph, LearnerStats, TICK, Topic, Waiter, WeightsHeader, WireTransition,
};
use iceoryx2::port::update_connections::UpdateConnections;
use learner_proc::replay::TransitionReplay;
use learner_proc::train::{Agent, TrainConfig, learn};
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, Parser)]
#[command(
    name = "learner-proc",
    about = "The td3-dwa learner: replay and TD3/DQN over iceoryx2"
)]
struct Args {
    #[arg(long)]
    run: String,
    /// Training settings (TOML, as `launch train --config`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Overrides the config's `algorithm`.
    #[arg(long, value_enum)]
    algorithm: Option<learner_proc::train::Algorithm>,
    /// Updates between weight publications.
    #[arg(long, default_value_t = 100)]
    publish_every: u64,
    /// The checkpoint file: resumed from when it exists, written every
    /// `--checkpoint-every` updates, every `--checkpoint-secs` seconds and
    /// on stop.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    #[arg(long, default_value_t = 5000)]
    checkpoint_every: u64,
    /// Seconds between checkpoints, whatever the count (0: by count only).
    #[arg(long, default_value_t = 30)]
    checkpoint_secs: u64,
    /// A file that holds the latest published weights version, written
    /// before each publication. A restarted learner, with a checkpoint or
    /// without one, continues above it.
    #[arg(long)]
    version_file: Option<PathBuf>,
    /// Where the final policy goes on stop (as `launch train`'s
    /// `policy.bin`).
    #[arg(long)]
    policy: Option<PathBuf>,
    /// Stop after this many updates (0: run until stopped).
    #[arg(long, default_value_t = 0)]
    max_updates: u64,
    /// The scenario the actors' transitions come from (as sim-proc's
    /// `--scenario`): it bounds the observations and rewards the learner
    /// accepts (`common::graph::TransitionBounds`).
    #[arg(long, default_value = "room-10x15")]
    scenario: String,
    /// A mixture of scenarios instead (as sim-proc's `--mixture`).
    #[arg(long, conflicts_with = "scenario")]
    mixture: Option<PathBuf>,
    /// Keep the replay memory in each checkpoint too, so a learner
    /// started again resumes with its memory instead of an empty one. A
    /// full memory of the default 1,000,000 transitions of 41 numbers
    /// adds about 350 MB to each checkpoint.
    #[arg(long)]
    keep_replay: bool,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    updates: u64,
    weights_version: u64,
    transitions: u64,
    train: TrainConfig,
    /// With `--keep-replay`: the memory saved in the sections named
    /// `replay.*`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    replay: Option<learner_proc::replay::ReplayHeader>,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("learner-proc: error: {e:#}");
        std::process::exit(1);
    }
}

/// Writes a checkpoint: the newest of two (see
/// [`learner_proc::checkpoint::Generations`]).
fn save(
    generations: &learner_proc::checkpoint::Generations,
    agent: &Agent,
    header: &Header,
    memory: Option<&TransitionReplay>,
) -> anyhow::Result<()> {
    let bytes = match memory {
        None => agent.to_container("learner", header)?,
        Some(m) => {
            let header = Header {
                replay: Some(m.header()),
                ..header.clone()
            };
            let sections = m.sections();
            let extra: Vec<(&str, &[u8])> =
                sections.iter().map(|(n, b)| (*n, b.as_slice())).collect();
            agent.to_container_with("learner", &header, &extra)?
        }
    };
    Ok(generations.save(&bytes)?)
}

/// Whether the files the learner writes can be written, and what it says
/// when they cannot: a full disk (or a folder gone read-only) pauses
/// checkpoints and publications with one message, and the learner trains
/// on and tries again at the next one, instead of ending the run.
#[derive(Debug, Default)]
struct Disk {
    /// Writes that failed since the start.
    errors: u64,
    failing: bool,
}

impl Disk {
    /// Notes the result of a write of `what`; true if it succeeded.
    fn wrote(&mut self, what: &str, result: anyhow::Result<()>) -> bool {
        match result {
            Ok(()) => {
                if std::mem::take(&mut self.failing) {
                    eprintln!(
                        "learner-proc: {what} written again; checkpoints and publications go on"
                    );
                }
                true
            }
            Err(e) => {
                self.errors += 1;
                if !std::mem::replace(&mut self.failing, true) {
                    eprintln!(
                        "learner-proc: warning: cannot write {what} ({e:#}); checkpoints and weights publications are paused until it can be written, training goes on"
                    );
                }
                false
            }
        }
    }
}

/// The version in `--version-file`, or 0 where there is none yet.
fn published_version(path: Option<&std::path::Path>) -> anyhow::Result<u64> {
    let Some(path) = path.filter(|p| p.exists()) else {
        return Ok(0);
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.trim().parse().map_err(|_| {
        anyhow::anyhow!(
            "{}: expected a weights version (an integer), found {:?}",
            path.display(),
            text.trim()
        )
    })
}

fn mean(sum: f64, n: u64) -> f32 {
    if n == 0 {
        f32::NAN
    } else {
        (sum / n as f64) as f32
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    learner_proc::train::flush_denormals();
    let mut cfg = match &args.config {
        Some(p) => common::config::read_toml::<TrainConfig>(p).context("training config")?,
        None => TrainConfig::default(),
    };
    if let Some(a) = args.algorithm {
        cfg.algorithm = a;
    }
    cfg.validate()?;
    anyhow::ensure!(
        args.publish_every > 0 && args.checkpoint_every > 0,
        "--publish-every and --checkpoint-every must be at least 1"
    );
    let mut agent = Agent::new(&cfg);
    let (mut weights_version, mut transitions) = (0u64, 0u64);
    let mut kept_memory: Option<TransitionReplay> = None;
    let generations = args
        .checkpoint
        .as_deref()
        .map(learner_proc::checkpoint::Generations::new);
    let loaded = match &generations {
        Some(g) => g.load(
            |_, bytes| -> anyhow::Result<(Header, Agent, Option<TransitionReplay>)> {
                let (h, sections): (Header, _) = common::container::read("learner", bytes)?;
                h.train.validate()?;
                let (blobs, rest): (Vec<_>, Vec<_>) = sections
                    .into_iter()
                    .partition(|(n, _)| n.starts_with("blob"));
                let mut agent = Agent::new(&h.train);
                agent.restore(blobs.into_iter().map(|(_, b)| b).collect(), h.updates)?;
                // A damaged memory fails this checkpoint, like damaged
                // weights: the one before is tried.
                let memory = match &h.replay {
                    Some(r) => Some(TransitionReplay::restore(
                        h.train.capacity,
                        h.train.alpha,
                        h.train.encoding.dims(),
                        r,
                        &rest,
                    )?),
                    None => None,
                };
                Ok((h, agent, memory))
            },
        )?,
        None => None,
    };
    if let Some(loaded) = loaded {
        for why in &loaded.passed_over {
            eprintln!("learner-proc: warning: passed over a checkpoint that does not load: {why}");
        }
        let (h, restored, memory) = loaded.value;
        cfg = h.train;
        agent = restored;
        kept_memory = memory;
        // Versions published after the checkpoint (at most one per
        // `publish_every` updates until the next checkpoint) may already be
        // in the actors' hands: continue above them, so the next
        // publication is newer than anything an actor holds.
        weights_version =
            h.weights_version + args.checkpoint_every.div_ceil(args.publish_every) + 1;
        transitions = h.transitions;
        eprintln!(
            "learner-proc: resumed {} at {} updates, weights version {}, {}",
            loaded.from.display(),
            h.updates,
            weights_version,
            match &kept_memory {
                Some(m) => format!("with {} transitions in its replay memory", m.len()),
                None => "with an empty replay memory".to_string(),
            }
        );
    }
    let published = published_version(args.version_file.as_deref())?;
    if published > weights_version {
        eprintln!(
            "learner-proc: weights versions continue above {published}, the run's latest (from {})",
            args.version_file.as_ref().unwrap().display()
        );
        weights_version = published;
    }
    let obs_dim = cfg.encoding.dims();
    let mixture = match &args.mixture {
        Some(path) => common::mixture::Mixture::from_toml_file(path)?,
        None => common::mixture::Mixture::single(
            common::config::ScenarioConfig::resolve(&args.scenario)
                .with_context(|| format!("scenario `{}`", args.scenario))?,
        ),
    };
    let bounds = common::graph::TransitionBounds::new(
        &cfg.encoding,
        mixture.scenarios(),
        cfg.reward.as_ref(),
        cfg.n_step,
    );
    let mut memory = kept_memory
        .take()
        .unwrap_or_else(|| TransitionReplay::new(cfg.capacity, cfg.alpha, obs_dim));
    // Its own stream, apart from every actor's exploration.
    let mut rng = StdRng::seed_from_u64(
        cfg.seed
            ^ (1u64 << 40)
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .rotate_left(17),
    );

    let graph = Graph::new(&args.run, "learner")?;
    let transitions_service = graph.transitions()?;
    let subscriber = transitions_service
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("transitions subscriber: {e:?}"))?;
    let weights_service = graph.weights()?;
    // One provenance for every publication keeps the blob's size fixed.
    let provenance = format!("learner-proc, run {}", args.run);
    let first = agent.policy_bytes_with(&cfg, provenance.clone(), true)?;
    let publisher = weights_service
        .publisher_builder()
        .initial_max_slice_len(first.len())
        .create()
        .map_err(|e| anyhow::anyhow!("weights publisher: {e:?}"))?;
    let weights_bell = graph.bell(Topic::Weights)?;
    let transitions_inbox = graph.inbox(Topic::Transitions)?;
    let waiter = Waiter::new()?;
    let _attached = waiter.attach(&transitions_inbox)?;
    let stats_service = graph.stats()?;
    let stats_pub = stats_service
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("stats publisher: {e:?}"))?;
    let mut disk = Disk::default();
    // Publishes `bytes` as `version`; false where the version could not be
    // put on disk first (then nothing is published).
    let publish =
        |disk: &mut Disk, version: u64, updates: u64, bytes: &[u8]| -> anyhow::Result<bool> {
            // On disk first: whatever an actor may hold, a restart goes above.
            if let Some(path) = &args.version_file {
                let written =
                    common::container::write_atomic(path, format!("{version}\n").as_bytes());
                if !disk.wrote("the weights version file", written.map_err(Into::into)) {
                    return Ok(false);
                }
            }
            let mut sample = publisher
                .loan_slice_uninit(bytes.len())
                .map_err(|e| anyhow::anyhow!("weights loan: {e:?}"))?;
            *sample.user_header_mut() = WeightsHeader {
                version: GRAPH_VERSION,
                weights_version: version,
                updates,
                published_ns: common::graph::unix_ns(),
            };
            sample
                .write_from_slice(bytes)
                .send()
                .map_err(|e| anyhow::anyhow!("weights send: {e:?}"))?;
            weights_bell.ring();
            Ok(true)
        };
    // A publication that could not be made (its version not on disk) is
    // owed, and tried again every second: actors without weights send
    // nothing to learn from.
    let mut owed = !publish(&mut disk, weights_version + 1, agent.updates(), &first)?;
    if !owed {
        weights_version += 1;
    }
    eprintln!(
        "learner-proc: run {} training {} ({})",
        args.run,
        cfg.algorithm.as_str(),
        if owed {
            "no weights published yet: their version cannot be written".to_string()
        } else {
            format!("published weights version {weights_version}")
        }
    );

    let (mut dropped, mut last_updates, mut last_transitions) =
        (0u64, agent.updates(), transitions);
    let mut tick = Instant::now();
    let mut per_actor = [0u64; common::graph::MAX_SLOTS];
    // Sums and counts of the critic's and the actor's losses.
    let mut losses = (0.0f64, 0u64, 0.0f64, 0u64);
    // Transitions that came with the actor's priority.
    let mut prioritized = 0u64;
    let mut schedule = learner_proc::checkpoint::Schedule::new(
        args.checkpoint_every,
        (args.checkpoint_secs > 0).then(|| Duration::from_secs(args.checkpoint_secs)),
        agent.updates(),
        Instant::now(),
    );
    let header = |agent: &Agent, weights_version, transitions| Header {
        updates: agent.updates(),
        weights_version,
        transitions,
        train: cfg.clone(),
        replay: None,
    };
    loop {
        // Delivers the latest weights (history 1) to actors that have just
        // attached, and wakes them.
        let rang = transitions_inbox.drain();
        let _ = publisher.update_connections();
        if rang.attached {
            weights_bell.ring();
        }
        // Each batch is read in place in shared memory into the replay's
        // flat arrays.
        while let Some(sample) = subscriber
            .receive()
            .map_err(|e| anyhow::anyhow!("transitions: {e:?}"))?
        {
            let h = *sample.user_header();
            let data = sample.payload();
            let refused = if !h.valid(data.len()) || h.obs_dim as usize != obs_dim {
                Err(format!(
                    "a header of {} transitions of {} floats for a payload of {} floats (observations here: {obs_dim})",
                    h.count,
                    h.obs_dim,
                    data.len()
                ))
            } else {
                bounds.check(data).map_err(|e| e.to_string())
            };
            if let Err(why) = refused {
                dropped += 1;
                let (host, slot) = common::graph::actor_origin(h.actor);
                if dropped.is_power_of_two() {
                    eprintln!(
                        "learner-proc: dropped a batch from actor {slot} of host {host} ({dropped} so far): {why}"
                    );
                }
                continue;
            }
            for t in WireTransition::read(&h, data) {
                prioritized += t.priority.is_some() as u64;
                memory.push(&t, t.priority.map(f64::from));
                transitions += 1;
            }
            if let Some(n) = per_actor.get_mut(h.actor as usize) {
                *n += h.count as u64;
            }
        }
        let ready = memory.len() >= cfg.warmup.max(cfg.batch);
        if ready {
            let before = agent.updates();
            let (critic, actor) = learn(&cfg, &mut agent, &mut memory, &mut rng);
            losses.0 += critic as f64;
            losses.1 += 1;
            if let Some(a) = actor {
                losses.2 += a as f64;
                losses.3 += 1;
            }
            let u = agent.updates();
            // A skipped update (not finite) publishes and saves nothing.
            if u > before && u.is_multiple_of(args.publish_every) {
                owed = true;
            }
            if let Some(g) = &generations
                && u > before
                && schedule.due(u, Instant::now())
            {
                let saved = save(
                    g,
                    &agent,
                    &header(&agent, weights_version, transitions),
                    args.keep_replay.then_some(&memory),
                );
                disk.wrote(&format!("the checkpoint {}", g.newest().display()), saved);
                // Tried again at the next interval, not at every update.
                schedule.saved(u, Instant::now());
            }
        }
        // At once; while the disk fails, once a second.
        if owed && (!disk.failing || tick.elapsed() >= Duration::from_secs(1)) {
            let bytes = agent.policy_bytes_with(&cfg, provenance.clone(), true)?;
            if publish(&mut disk, weights_version + 1, agent.updates(), &bytes)? {
                weights_version += 1;
                owed = false;
            }
        }
        if tick.elapsed() >= Duration::from_secs(1) {
            let secs = tick.elapsed().as_secs_f32();
            let mut stats = LearnerStats {
                version: GRAPH_VERSION,
                updates: agent.updates(),
                updates_per_s: (agent.updates() - last_updates) as f32 / secs,
                replay: memory.len() as u64,
                transitions,
                transitions_per_s: (transitions - last_transitions) as f32 / secs,
                dropped,
                weights_version,
                critic_loss: mean(losses.0, losses.1),
                actor_loss: mean(losses.2, losses.3),
                skipped: agent.skipped(),
                disk_errors: disk.errors,
                ..LearnerStats::default()
            };
            losses = (0.0, 0, 0.0, 0);
            for (rate, n) in stats.per_actor.iter_mut().zip(per_actor.iter_mut()) {
                *rate = *n as f32 / secs;
                *n = 0;
            }
            let _ = stats_pub.send_copy(stats);
            (last_updates, last_transitions) = (agent.updates(), transitions);
            tick = Instant::now();
        }
        if args.max_updates > 0 && agent.updates() >= args.max_updates {
            break;
        }
        // Training goes on while there is enough to learn from (checking
        // for a stop request only); before that the learner sleeps until a
        // batch rings, or a tick for its figures.
        let go_on = if ready {
            graph.wait(Duration::ZERO)
        } else {
            waiter.wait(TICK)?
        };
        if !go_on {
            break;
        }
    }
    if let Some(g) = &generations {
        save(
            g,
            &agent,
            &header(&agent, weights_version, transitions),
            args.keep_replay.then_some(&memory),
        )
        .context("the checkpoint on stop (the one before it is kept)")?;
    }
    if let Some(path) = &args.policy {
        let bytes = agent.policy_bytes(
            &cfg,
            format!(
                "learner-proc, run {}, {} updates",
                args.run,
                agent.updates()
            ),
        )?;
        common::container::write_durable(path, &bytes)?;
    }
    eprintln!(
        "learner-proc: stopped at {} updates, {transitions} transitions ({prioritized} with the actor's priority), weights version {weights_version}, {dropped} batches dropped, {} updates skipped as not finite",
        agent.updates(),
        agent.skipped()
    );
    Ok(())
}
