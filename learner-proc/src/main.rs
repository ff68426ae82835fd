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
    Bell, GRAPH_VERSION, Graph, Inbox, LearnerStats, Topic, TransitionHeader, Waiter, WeightsHeader,
};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::service::ipc;
use learner_proc::checkpoint::Generations;
use learner_proc::node::{Learner, Resumed, Setup, decode_checkpoint, first_version};
use learner_proc::train::TrainConfig;
use std::path::Path;
use std::time::{Duration, Instant};

use learner_proc::cli::LearnerArgs as Args;

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("learner-proc: error: {e:#}");
        std::process::exit(1);
    }
}

/// The version in `--version-file`, or 0 where there is none yet.
fn published_version(path: Option<&Path>) -> anyhow::Result<u64> {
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

fn say(line: Option<String>) {
    if let Some(line) = line {
        eprintln!("learner-proc: {line}");
    }
}

/// The learner's ports on the graph.
struct Ports<'g> {
    graph: &'g Graph,
    /// Rung by actors that send or attach; `waiter` wakes on it.
    inbox: &'g Inbox,
    waiter: &'g Waiter,
    transitions: Subscriber<ipc::Service, [f32], TransitionHeader>,
    weights: Publisher<ipc::Service, [u8], WeightsHeader>,
    weights_bell: Bell,
    stats: Publisher<ipc::Service, LearnerStats, ()>,
}

impl<'g> Ports<'g> {
    /// `first` sizes the weights' publications (one provenance for every
    /// publication keeps the blob's size fixed).
    fn open(
        graph: &'g Graph,
        inbox: &'g Inbox,
        waiter: &'g Waiter,
        first: &[u8],
    ) -> anyhow::Result<Self> {
        let transitions = graph
            .transitions()?
            .subscriber_builder()
            .create()
            .context("transitions subscriber")?;
        let weights = graph
            .weights()?
            .publisher_builder()
            .initial_max_slice_len(first.len())
            .create()
            .context("weights publisher")?;
        let stats = graph
            .stats()?
            .publisher_builder()
            .create()
            .context("stats publisher")?;
        Ok(Self {
            weights_bell: graph.bell(Topic::Weights)?,
            graph,
            inbox,
            waiter,
            transitions,
            weights,
            stats,
        })
    }

    /// Delivers the latest weights (history 1) to actors that have just
    /// attached, and wakes them.
    fn welcome(&self) {
        let rang = self.inbox.drain();
        let _ = self.weights.update_connections();
        if rang.attached {
            self.weights_bell.ring();
        }
    }

    fn send_weights(&self, version: u64, updates: u64, bytes: &[u8]) -> anyhow::Result<()> {
        let mut sample = self
            .weights
            .loan_slice_uninit(bytes.len())
            .context("weights loan")?;
        *sample.user_header_mut() = WeightsHeader {
            version: GRAPH_VERSION,
            weights_version: version,
            updates,
            published_ns: common::graph::unix_ns(),
        };
        sample
            .write_from_slice(bytes)
            .send()
            .context("weights send")?;
        self.weights_bell.ring();
        Ok(())
    }
}

/// The loop's phases, over the learner and its ports.
struct Process<'a> {
    args: &'a Args,
    learner: Learner,
    ports: Ports<'a>,
    generations: Option<Generations>,
    /// One provenance for every publication keeps the blob's size fixed.
    provenance: String,
}

impl Process<'_> {
    /// Each batch is read in place in shared memory into the replay's
    /// flat arrays.
    fn ingest(&mut self) -> anyhow::Result<()> {
        while let Some(sample) = self.ports.transitions.receive().context("transitions")? {
            let h = *sample.user_header();
            if let Err(why) = self.learner.ingest(&h, sample.payload()) {
                let dropped = self.learner.counts().dropped;
                if dropped.is_power_of_two() {
                    let (host, slot) = common::graph::actor_origin(h.actor);
                    eprintln!(
                        "learner-proc: dropped a batch from actor {slot} of host {host} ({dropped} so far): {why}"
                    );
                }
            }
        }
        Ok(())
    }

    fn learn(&mut self) {
        let now = Instant::now();
        if self.learner.learn(now)
            && let Some(g) = &self.generations
        {
            let saved = self.save(g);
            let what = format!("the checkpoint {}", g.newest().display());
            say(self.learner.saved(&what, saved, now));
        }
    }

    fn save(&self, g: &Generations) -> anyhow::Result<()> {
        let bytes = self.learner.checkpoint(self.args.keep_replay)?;
        Ok(g.save(&bytes)?)
    }

    /// The version on disk first: whatever an actor may hold, a restart
    /// goes above it. Nothing is published where it cannot be written.
    fn publish(&mut self) -> anyhow::Result<()> {
        let Some(version) = self.learner.publication(Instant::now()) else {
            return Ok(());
        };
        if let Some(path) = &self.args.version_file {
            let written = common::container::write_atomic(path, format!("{version}\n").as_bytes());
            let ok = written.is_ok();
            say(self.learner.wrote("the weights version file", written));
            if !ok {
                return Ok(());
            }
        }
        let bytes = self.learner.agent().policy_bytes_with(
            self.learner.cfg(),
            self.provenance.clone(),
            true,
        )?;
        self.ports
            .send_weights(version, self.learner.updates(), &bytes)?;
        self.learner.published();
        Ok(())
    }

    fn report(&mut self) {
        if let Some(stats) = self.learner.report(Instant::now()) {
            let _ = self.ports.stats.send_copy(stats);
        }
    }

    /// Training goes on while there is enough to learn from (checking for
    /// a stop request only); before that the learner sleeps until a batch
    /// rings, or a tick for its figures. False on a stop request.
    fn wait(&self) -> anyhow::Result<bool> {
        Ok(if self.learner.ready() {
            self.ports.graph.wait(Duration::ZERO)
        } else {
            self.ports.waiter.wait(common::graph::TICK)?
        })
    }
}

/// The newest checkpoint that loads, if any, and the weights version to
/// publish above.
fn resume(
    args: &Args,
    setup: &Setup,
    generations: Option<&Generations>,
    mixture: &common::mixture::Mixture,
) -> anyhow::Result<(Option<Resumed>, u64)> {
    let resumed = match generations {
        Some(g) => g.load(|_, bytes| decode_checkpoint(bytes, mixture.scenarios()))?,
        None => None,
    };
    let resumed = resumed.map(|loaded| {
        for why in &loaded.passed_over {
            eprintln!("learner-proc: warning: passed over a checkpoint that does not load: {why}");
        }
        (loaded.from, loaded.value)
    });
    let checkpointed = resumed.as_ref().map(|(_, r)| r.header.weights_version);
    let on_disk = published_version(args.version_file.as_deref())?;
    let (first, after_checkpoint) = (
        first_version(checkpointed, setup, on_disk),
        first_version(checkpointed, setup, 0),
    );
    if let Some((from, r)) = &resumed {
        eprintln!(
            "learner-proc: resumed {} at {} updates, weights version {after_checkpoint}, {}",
            from.display(),
            r.header.updates,
            match &r.memory {
                Some(m) => format!("with {} transitions in its replay memory", m.len()),
                None => "with an empty replay memory".to_string(),
            }
        );
    }
    if on_disk > after_checkpoint {
        eprintln!(
            "learner-proc: weights versions continue above {on_disk}, the run's latest (from {})",
            args.version_file
                .as_ref()
                .map_or("?".into(), |p| p.display().to_string())
        );
    }
    Ok((resumed.map(|(_, r)| r), first))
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
    let setup = Setup {
        publish_every: args.publish_every,
        checkpoint_every: args.checkpoint_every,
        checkpoint_interval: (args.checkpoint_secs > 0)
            .then(|| Duration::from_secs(args.checkpoint_secs)),
    };
    let mixture = match &args.mixture {
        Some(path) => common::mixture::Mixture::from_toml_file(path)?,
        None => common::mixture::Mixture::single(
            common::config::ScenarioConfig::resolve(&args.scenario)
                .with_context(|| format!("scenario `{}`", args.scenario))?,
        ),
    };
    let generations = args.checkpoint.as_deref().map(Generations::new);
    let (resumed, first) = resume(&args, &setup, generations.as_ref(), &mixture)?;
    let learner = Learner::new(
        cfg,
        mixture.scenarios(),
        setup,
        resumed,
        first,
        Instant::now(),
    );
    let provenance = format!("learner-proc, run {}", args.run);
    let sizing = learner
        .agent()
        .policy_bytes_with(learner.cfg(), provenance.clone(), true)?;
    let graph = Graph::new(&args.run, "learner")?;
    let inbox = graph.inbox(Topic::Transitions)?;
    let waiter = Waiter::new()?;
    let _attached = waiter.attach(&inbox)?;
    let mut p = Process {
        ports: Ports::open(&graph, &inbox, &waiter, &sizing)?,
        learner,
        generations,
        provenance,
        args: &args,
    };
    p.publish()?;
    eprintln!(
        "learner-proc: run {} training {} ({})",
        args.run,
        p.learner.cfg().algorithm.as_str(),
        if p.learner.weights_version() == first {
            "no weights published yet: their version cannot be written".to_string()
        } else {
            format!("published weights version {}", p.learner.weights_version())
        }
    );
    loop {
        p.ports.welcome();
        p.ingest()?;
        p.learn();
        p.publish()?;
        p.report();
        if args.max_updates > 0 && p.learner.updates() >= args.max_updates {
            break;
        }
        if !p.wait()? {
            break;
        }
    }
    if let Some(g) = &p.generations {
        p.save(g)
            .context("the checkpoint on stop (the one before it is kept)")?;
    }
    let (learner, counts) = (&p.learner, p.learner.counts());
    if let Some(path) = &args.policy {
        let bytes = learner.agent().policy_bytes(
            learner.cfg(),
            format!(
                "learner-proc, run {}, {} updates",
                args.run,
                learner.updates()
            ),
        )?;
        common::container::write_durable(path, &bytes)?;
    }
    eprintln!(
        "learner-proc: stopped at {} updates, {} transitions ({} with the actor's priority), weights version {}, {} batches dropped, {} updates skipped as not finite",
        learner.updates(),
        counts.transitions,
        counts.prioritized,
        learner.weights_version(),
        counts.dropped,
        learner.agent().skipped()
    );
    Ok(())
}
