//! A joining host's end (`bridge-proc join`): a zenoh client of the
//! learner's endpoint. It fetches the run's settings into the local run
//! folder (for `launch join` to start the simulator and actors with),
//! sends the local actors' batches and episodes, reports once a second,
//! and publishes the learner's weights into the local graph.

use crate::keys;
use crate::serve::RunSettings;
use crate::session::{self, Credentials};
use crate::wire;
use common::graph::{GRAPH_VERSION, Graph, TICK, Topic, Waiter, WeightsHeader};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc;
use iceoryx2::service::port_factory::PortFactory as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

#[derive(Debug, Clone)]
pub struct Join {
    /// The learner's run.
    pub run: String,
    /// This host's graph (its services' prefix here).
    pub local: String,
    /// This host's name in the learner's graph: the one its credentials
    /// carry.
    pub host: String,
    /// The learner's endpoint, e.g. `tls/10.0.0.5:7447`.
    pub connect: String,
    /// This host's credentials file.
    pub credentials: PathBuf,
    /// Plain TCP to an address that is not loopback is taken.
    pub insecure: bool,
    /// Where the run's settings are written (as the learner's end sent
    /// them: `launch join` derives this host's own from them).
    pub dir: PathBuf,
    /// This host's actors, for its reports.
    pub actors: u32,
    /// How long to keep trying to reach the learner at the start.
    pub patience: Duration,
}

/// Transitions sent and dropped, for the reports.
#[derive(Debug, Default)]
struct Counts {
    sent: u64,
    dropped: u64,
}

/// Runs until SIGINT or SIGTERM.
pub fn run(j: Join) -> anyhow::Result<()> {
    common::graph::check_run_name(&j.run)?;
    common::graph::check_run_name(&j.local)?;
    crate::check_host_name(&j.host)?;
    let cred = Credentials::read(&j.credentials)?;
    anyhow::ensure!(
        cred.run == j.run && cred.host == j.host,
        "{}: credentials of host `{}` in run `{}`, not of `{}` in `{}`",
        j.credentials.display(),
        cred.host,
        cred.run,
        j.host,
        j.run
    );
    if session::transport(&j.connect, j.insecure)? == session::Transport::Insecure {
        eprintln!("bridge-proc: {}", session::INSECURE_WARNING);
    }
    let z = session::connect(&j.connect, &cred, j.patience)?;
    let settings = fetch_settings(&z, &j.run, j.patience)
        .map_err(|e| e.context(format!("the settings of run `{}` at {}", j.run, j.connect)))?;
    // One name, one host: a second host that takes a name in use would
    // merge with the first (its actor ids, its exploration, its going).
    let taken = z
        .liveliness()
        .get(keys::host(&j.run, &j.host))
        .timeout(Duration::from_secs(2))
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh liveliness query: {e}"))?;
    anyhow::ensure!(
        taken.recv().is_err(),
        "host name `{}` is in use in run `{}`: another session holds it (this host's own, if it was just stopped: try again once the 3-s lease has passed), or join with another host's credentials file",
        j.host,
        j.run
    );
    // Only then the settings, which `launch join` waits for.
    std::fs::create_dir_all(&j.dir)?;
    settings.write(&j.dir)?;
    eprintln!(
        "bridge-proc: host {} joined run {} at {}; settings in {}",
        j.host,
        j.run,
        j.connect,
        j.dir.display()
    );

    // Weights first, then the token: the learner's end publishes the
    // latest weights when it sees the token, and this host must hear them.
    let weights_in = z
        .declare_subscriber(keys::weights(&j.run))
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let held = Arc::new(AtomicU64::new(0));
    let weights_thread = {
        let (local, stop, held) = (j.local.clone(), stop.clone(), held.clone());
        std::thread::Builder::new()
            .name("weights".into())
            .spawn(move || {
                if let Err(e) = local_weights(weights_in, &local, &stop, &held) {
                    eprintln!("bridge-proc: weights: {e:#}");
                }
            })?
    };
    let _token = z
        .liveliness()
        .declare_token(keys::host(&j.run, &j.host))
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh liveliness token: {e}"))?;
    let publisher = |what: &str| {
        z.declare_publisher(keys::from_host(&j.run, &j.host, what))
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))
    };
    let (transitions_out, episodes_out, report_out) = (
        publisher("transitions")?,
        publisher("episodes")?,
        publisher("report")?,
    );

    let outcome = (|| -> anyhow::Result<()> {
        let graph = Graph::new(&j.local, "join")?;
        let transitions_service = graph.transitions()?;
        let transitions = transitions_service
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("transitions subscriber: {e:?}"))?;
        let inbox = graph.inbox(Topic::Transitions)?;
        let waiter = Waiter::new()?;
        let _attached = waiter.attach(&inbox)?;
        let episodes_service = graph.episodes()?;
        let episodes = episodes_service
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("episodes subscriber: {e:?}"))?;
        let mut counts = Counts::default();
        let (mut report, mut shown) = (Instant::now(), Instant::now());
        while waiter.wait_for(|| transitions.has_samples().unwrap_or(true), TICK / 4)? {
            inbox.drain();
            anyhow::ensure!(
                !weights_thread.is_finished(),
                "the weights' forwarding stopped"
            );
            // No learner subscribed (the network is down, or its end is):
            // batches are dropped and counted, never queued.
            let reachable = transitions_out
                .matching_status()
                .wait()
                .is_ok_and(|m| m.matching());
            while let Some(sample) = transitions
                .receive()
                .map_err(|e| anyhow::anyhow!("transitions: {e:?}"))?
            {
                let h = *sample.user_header();
                if !h.valid(sample.payload().len()) {
                    continue;
                }
                if !reachable {
                    counts.dropped += h.count as u64;
                    continue;
                }
                let bytes = wire::encode_transitions(counts.sent, &h, sample.payload());
                match transitions_out.put(bytes).wait() {
                    Ok(()) => counts.sent += h.count as u64,
                    Err(_) => counts.dropped += h.count as u64,
                }
            }
            while let Some(e) = episodes
                .receive()
                .map_err(|e| anyhow::anyhow!("episodes: {e:?}"))?
            {
                if e.version == GRAPH_VERSION && reachable {
                    let _ = episodes_out.put(wire::encode_episode(&e)).wait();
                }
            }
            if report.elapsed() >= TICK {
                let r = wire::HostReport {
                    version: GRAPH_VERSION,
                    actors: j.actors,
                    sent: counts.sent,
                    dropped: counts.dropped,
                    weights_version: held.load(Ordering::Relaxed),
                };
                let _ = report_out.put(wire::encode_report(&r)).wait();
                report = Instant::now();
            }
            if shown.elapsed() >= Duration::from_secs(10) {
                eprintln!(
                    "bridge-proc: {} transitions sent, {} dropped, weights v{}{}",
                    counts.sent,
                    counts.dropped,
                    held.load(Ordering::Relaxed),
                    if reachable {
                        ""
                    } else {
                        " (no learner reachable)"
                    }
                );
                shown = Instant::now();
            }
        }
        eprintln!(
            "bridge-proc: stopped after {} transitions sent, {} dropped",
            counts.sent, counts.dropped
        );
        Ok(())
    })();
    stop.store(true, Ordering::Relaxed);
    let _ = weights_thread.join();
    outcome
}

/// Asks the learner's end for the run's settings until it answers.
fn fetch_settings(
    z: &zenoh::Session,
    run: &str,
    patience: Duration,
) -> anyhow::Result<RunSettings> {
    let start = Instant::now();
    loop {
        let replies = z
            .get(keys::config(run))
            .timeout(Duration::from_secs(3))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh get: {e}"))?;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                let text = String::from_utf8(sample.payload().to_bytes().into_owned())?;
                return toml::from_str(&text)
                    .map_err(|e| anyhow::anyhow!("the settings the learner sent: {e}"));
            }
        }
        anyhow::ensure!(
            start.elapsed() < patience,
            "no answer within {} s",
            patience.as_secs()
        );
        std::thread::sleep(Duration::from_secs(1));
    }
}

/// The learner's weights into this host's graph (history 1: an actor
/// that starts later gets the latest within 200 ms, when this notices
/// it); `held` is the newest version.
fn local_weights(
    from: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    local: &str,
    stop: &AtomicBool,
    held: &AtomicU64,
) -> anyhow::Result<()> {
    let graph = Graph::new(local, "join-weights")?;
    let service = graph.weights()?;
    let bell = graph.bell(Topic::Weights)?;
    let mut publisher: Option<Publisher<ipc::Service, [u8], WeightsHeader>> = None;
    let mut readers = 0;
    while !stop.load(Ordering::Relaxed) && graph.wait(Duration::ZERO) {
        // An actor that subscribed since gets the latest (history 1) when
        // the publisher updates its connections, and a ring.
        if let Some(p) = &publisher {
            let _ = p.update_connections();
            let now = service.dynamic_config().number_of_subscribers();
            if now > readers {
                bell.ring();
            }
            readers = now;
        }
        let Ok(Some(sample)) = from.recv_timeout(Duration::from_millis(200)) else {
            continue;
        };
        let bytes = sample.payload().to_bytes();
        let (h, blob) = match wire::decode_weights(&bytes) {
            Ok(w) => w,
            Err(e) => {
                eprintln!("bridge-proc: weights refused: {e}");
                continue;
            }
        };
        // A repeat (the learner's end publishes again for each host that
        // joins) changes nothing.
        if h.weights_version <= held.load(Ordering::Relaxed) {
            continue;
        }
        if publisher.is_none() {
            publisher = Some(
                service
                    .publisher_builder()
                    .initial_max_slice_len(blob.len())
                    .allocation_strategy(iceoryx2::prelude::AllocationStrategy::PowerOfTwo)
                    .create()
                    .map_err(|e| anyhow::anyhow!("weights publisher: {e:?}"))?,
            );
        }
        let p = publisher.as_ref().expect("created above");
        let sample = p
            .loan_slice_uninit(blob.len())
            .map_err(|e| anyhow::anyhow!("weights loan: {e:?}"))?;
        let mut sample = sample.write_from_slice(blob);
        *sample.user_header_mut() = h;
        sample
            .send()
            .map_err(|e| anyhow::anyhow!("weights send: {e:?}"))?;
        bell.ring();
        if held.swap(h.weights_version, Ordering::Relaxed) == 0 {
            eprintln!("bridge-proc: first weights v{}", h.weights_version);
        }
    }
    Ok(())
}
