//! A joining host's end (`bridge-proc join`): a zenoh client of the
//! learner's endpoint. It fetches the run's settings into the local run
//! folder (for `launch join` to start the simulator and actors with),
//! sends the local actors' batches and episodes, reports once a second,
//! and publishes the learner's weights into the local graph.

use crate::keys;
use crate::serve::RunSettings;
use crate::session::{self, Credentials};
use crate::wire;
use anyhow::Context;
use common::graph::{
    EpisodeReport, GRAPH_VERSION, Graph, TICK, Topic, TransitionHeader, Waiter, WeightsHeader,
};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc;
use iceoryx2::service::port_factory::PortFactory as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// A joining host's end: `bridge-proc join`'s flags (see [`crate::cli`]).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct Join {
    /// The learner's run.
    #[arg(long)]
    pub run: String,
    /// This host's graph (its services' prefix here).
    #[arg(long)]
    pub local: String,
    /// This host's name in the learner's graph: the one its credentials
    /// carry.
    #[arg(long)]
    pub host: String,
    /// The learner's endpoint, e.g. tls/10.0.0.5:7447.
    #[arg(long)]
    pub connect: String,
    /// This host's credentials file (runs/RUN/join/HOST.toml on the
    /// learner's host).
    #[arg(long)]
    pub credentials: PathBuf,
    /// Take plain TCP to an address that is not loopback.
    #[arg(long)]
    pub insecure: bool,
    /// Where the run's settings are written (as the learner's end sent
    /// them: `launch join` derives this host's own from them).
    #[arg(long)]
    pub dir: PathBuf,
    /// This host's actors, for its reports.
    #[arg(long, default_value_t = 1)]
    pub actors: u32,
    /// Seconds to keep trying to reach the learner at the start.
    #[arg(long, value_name = "SECONDS", default_value = "60", value_parser = seconds)]
    pub patience: Duration,
}

/// Whole seconds, as `--patience` takes them.
fn seconds(text: &str) -> Result<Duration, String> {
    text.parse()
        .map(Duration::from_secs)
        .map_err(|_| format!("{text:?}: not a whole number of seconds"))
}

/// Transitions sent and dropped, for the reports.
#[derive(Debug, Default)]
struct Counts {
    sent: u64,
    dropped: u64,
    /// Of the dropped, those that found the window full (the link
    /// behind).
    behind: u64,
}

/// A host that hears nothing from the learner's end for this long
/// (its acknowledgements come ten times a second) takes it for out of
/// reach, and the learner's end shows a host it has not heard from for
/// as long gone.
pub const SILENCE: Duration = Duration::from_secs(5);

/// The least window, in transitions.
pub const LEAST_WINDOW: u64 = 1024;

/// A window whose acknowledgement has not moved for this long is
/// written off: what was in it is lost or stuck, and the learner's end
/// counts it when it sees the gap. So the window never closes for good.
pub const STALL: Duration = Duration::from_secs(1);

/// How many unacknowledged transitions a host may have in flight: twice
/// what the learner's end acknowledged over the last second, and at
/// least [`LEAST_WINDOW`]. On a fast link the window grows with what the
/// link carries; on a slow one it bounds what waits in the link's
/// buffers to about two seconds of what the link delivers, or the least
/// window where that is more (1,024 transitions of the default
/// observation are a few hundred KB: about two seconds at the test
/// link's 145 KB/s), not the minutes that a kernel's megabytes of socket
/// buffer hold at a lossy link's rate. A window written off ([`STALL`])
/// lets another in, so batches stuck behind a dead link while acks still
/// come add a window a second.
#[derive(Debug)]
pub struct Window {
    /// Everything the host sent before this was acknowledged (arrived or
    /// counted lost) or written off.
    acked: u64,
    /// When `acked` last moved.
    moved: Instant,
    /// When the learner's end was last heard; since the start before.
    heard: Instant,
    /// The highest acknowledgement (what was written off left out).
    confirmed: u64,
    /// `(when, confirmed)` over the last second.
    history: std::collections::VecDeque<(Instant, u64)>,
}

impl Window {
    pub fn new(now: Instant) -> Self {
        Self {
            acked: 0,
            moved: now,
            heard: now,
            confirmed: 0,
            history: std::collections::VecDeque::new(),
        }
    }

    /// The learner's end expects batch `expected` next; the host has
    /// sent `sent`. A number beyond `sent` (the learner's end remembers a
    /// numbering this host's bridge restarted from) counts as `sent`; an
    /// older one changes nothing.
    pub fn on_ack(&mut self, expected: u64, sent: u64, now: Instant) {
        self.heard = now;
        let acked = expected.min(sent);
        if acked > self.acked {
            self.acked = acked;
            self.moved = now;
        }
        self.confirmed = self.confirmed.max(acked);
        self.history.push_back((now, self.confirmed));
        while self
            .history
            .front()
            .is_some_and(|(t, _)| now.duration_since(*t) > Duration::from_secs(1))
        {
            self.history.pop_front();
        }
    }

    /// Whether the learner's end was heard within [`SILENCE`].
    pub fn reachable(&self, now: Instant) -> bool {
        now.duration_since(self.heard) < SILENCE
    }

    /// The window now, in transitions.
    pub fn limit(&self) -> u64 {
        let rate = match (self.history.front(), self.history.back()) {
            (Some((_, first)), Some((_, last))) => last - first,
            _ => 0,
        };
        (2 * rate).max(LEAST_WINDOW)
    }

    /// Whether `count` more transitions fit, `sent` having been sent.
    pub fn room(&mut self, sent: u64, count: u32, now: Instant) -> bool {
        if sent > self.acked && now.duration_since(self.moved) >= STALL {
            self.acked = sent;
            self.moved = now;
        }
        sent - self.acked.min(sent) + count as u64 <= self.limit()
    }
}

/// Runs until SIGINT or SIGTERM.
pub fn run(j: Join) -> anyhow::Result<()> {
    let link = Link::open(&j)?;
    let outcome = (|| -> anyhow::Result<()> {
        let graph = Graph::new(&j.local, "join")?;
        let transitions_service = graph.transitions()?;
        let episodes_service = graph.episodes()?;
        let inbox = graph.inbox(Topic::Transitions)?;
        let waiter = Waiter::new()?;
        let _attached = waiter.attach(&inbox)?;
        let mut p = Process {
            link: &link,
            actors: j.actors,
            transitions: transitions_service
                .subscriber_builder()
                .create()
                .context("transitions subscriber")?,
            episodes: episodes_service
                .subscriber_builder()
                .create()
                .context("episodes subscriber")?,
            counts: Counts::default(),
            window: Window::new(Instant::now()),
            reported: Instant::now(),
            shown: Instant::now(),
        };
        while waiter.wait_for(|| p.transitions.has_samples().unwrap_or(true), TICK / 4)? {
            inbox.drain();
            anyhow::ensure!(
                !link.weights_thread.is_finished(),
                "the weights' forwarding stopped"
            );
            p.acks();
            let reachable = p.reachable();
            p.send_transitions(reachable)?;
            p.send_episodes(reachable)?;
            p.report();
            p.show(reachable);
        }
        eprintln!(
            "bridge-proc: stopped after {} transitions sent, {} dropped",
            p.counts.sent, p.counts.dropped
        );
        Ok(())
    })();
    link.close();
    outcome
}

/// The zenoh end of a joining host: a session with the learner's end,
/// this host's token, and what it sends and hears.
struct Link {
    z: zenoh::Session,
    /// Forwards the learner's weights into this host's graph.
    weights_thread: std::thread::JoinHandle<()>,
    stop: Arc<AtomicBool>,
    /// The newest weights version forwarded.
    held: Arc<AtomicU64>,
    transitions: zenoh::pubsub::Publisher<'static>,
    episodes: zenoh::pubsub::Publisher<'static>,
    report: zenoh::pubsub::Publisher<'static>,
    acks: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Link {
    /// Checks `j`'s names and credentials, reaches the learner's end
    /// within `j.patience`, writes the run's settings into `j.dir` once
    /// this host's name is known to be free, and declares what it sends
    /// and hears.
    fn open(j: &Join) -> anyhow::Result<Self> {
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
        // latest weights when it sees the token, and this host must hear
        // them.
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
        let token = z
            .liveliness()
            .declare_token(keys::host(&j.run, &j.host))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh liveliness token: {e}"))?;
        let publisher = |what: &str, priority| {
            z.declare_publisher(keys::from_host(&j.run, &j.host, what))
                .congestion_control(CongestionControl::Drop)
                .priority(priority)
                .wait()
                .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))
        };
        // The report, which keeps this host up at the learner's end, ahead
        // of the batches on a slow link.
        let (transitions, episodes, report) = (
            publisher("transitions", Priority::Data)?,
            publisher("episodes", Priority::Data)?,
            publisher("report", Priority::InteractiveHigh)?,
        );
        let acks = z
            .declare_subscriber(keys::ack(&j.run, &j.host))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?;
        Ok(Self {
            z,
            weights_thread,
            stop,
            held,
            transitions,
            episodes,
            report,
            acks,
            _token: token,
        })
    }

    /// Stops the weights' thread and closes the session, within a bound.
    fn close(self) {
        self.stop.store(true, Ordering::Relaxed);
        let Self {
            z, weights_thread, ..
        } = self;
        session::close_within(move || {
            let _ = weights_thread.join();
            drop(z);
        });
    }
}

/// The join loop's state: this graph's ports, what was sent, the window
/// of what may be in flight, and when it last reported.
struct Process<'a> {
    link: &'a Link,
    actors: u32,
    transitions: Subscriber<ipc::Service, [f32], TransitionHeader>,
    episodes: Subscriber<ipc::Service, EpisodeReport, ()>,
    counts: Counts,
    window: Window,
    reported: Instant,
    shown: Instant,
}

impl Process<'_> {
    /// The learner's acknowledgements, into the window.
    fn acks(&mut self) {
        while let Ok(Some(sample)) = self.link.acks.try_recv() {
            if let Ok(a) = wire::decode_ack(&sample.payload().to_bytes()) {
                self.window
                    .on_ack(a.expected, self.counts.sent, Instant::now());
            }
        }
    }

    /// Whether a learner is subscribed and was heard of late. Without
    /// one (the network is down, or its end is), batches are dropped and
    /// counted, never queued.
    fn reachable(&self) -> bool {
        self.window.reachable(Instant::now())
            && self
                .link
                .transitions
                .matching_status()
                .wait()
                .is_ok_and(|m| m.matching())
    }

    /// This graph's batches to the learner, numbered, while the window
    /// has room; the others dropped and counted.
    fn send_transitions(&mut self, reachable: bool) -> anyhow::Result<()> {
        let c = &mut self.counts;
        while let Some(sample) = self.transitions.receive().context("transitions")? {
            let h = *sample.user_header();
            if !h.valid(sample.payload().len()) {
                continue;
            }
            if !reachable {
                c.dropped += h.count as u64;
                continue;
            }
            if !self.window.room(c.sent, h.count, Instant::now()) {
                c.dropped += h.count as u64;
                c.behind += h.count as u64;
                continue;
            }
            let bytes = wire::encode_transitions(c.sent, &h, sample.payload());
            match self.link.transitions.put(bytes).wait() {
                Ok(()) => c.sent += h.count as u64,
                Err(_) => c.dropped += h.count as u64,
            }
        }
        Ok(())
    }

    /// This graph's ended episodes to the learner while it is reachable.
    fn send_episodes(&mut self, reachable: bool) -> anyhow::Result<()> {
        while let Some(e) = self.episodes.receive().context("episodes")? {
            if e.version == GRAPH_VERSION && reachable {
                let _ = self.link.episodes.put(wire::encode_episode(&e)).wait();
            }
        }
        Ok(())
    }

    /// Every tick, this host's figures to the learner's end.
    fn report(&mut self) {
        if self.reported.elapsed() < TICK {
            return;
        }
        let r = wire::HostReport {
            version: GRAPH_VERSION,
            actors: self.actors,
            sent: self.counts.sent,
            dropped: self.counts.dropped,
            weights_version: self.link.held.load(Ordering::Relaxed),
        };
        let _ = self.link.report.put(wire::encode_report(&r)).wait();
        self.reported = Instant::now();
    }

    /// Every 10 s, the figures in the log.
    fn show(&mut self, reachable: bool) {
        if self.shown.elapsed() < Duration::from_secs(10) {
            return;
        }
        let c = &self.counts;
        eprintln!(
            "bridge-proc: {} transitions sent, {} dropped ({} with the link behind), weights v{}{}",
            c.sent,
            c.dropped,
            c.behind,
            self.link.held.load(Ordering::Relaxed),
            if reachable {
                ""
            } else {
                " (no learner reachable)"
            }
        );
        self.shown = Instant::now();
    }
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
                return settings_from(&sample.payload().to_bytes());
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

/// The learner's settings reply, checked: at most
/// [`wire::MAX_SETTINGS`] bytes (before it is read as text), UTF-8, the
/// three files' texts.
fn settings_from(bytes: &[u8]) -> anyhow::Result<RunSettings> {
    anyhow::ensure!(
        bytes.len() <= wire::MAX_SETTINGS,
        "the settings the learner sent: {} bytes, over the {} a reply may hold",
        bytes.len(),
        wire::MAX_SETTINGS
    );
    let text = std::str::from_utf8(bytes)
        .map_err(|e| anyhow::anyhow!("the settings the learner sent are not UTF-8: {e}"))?;
    toml::from_str(text).map_err(|e| anyhow::anyhow!("the settings the learner sent: {e}"))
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
                    .context("weights publisher")?,
            );
        }
        let p = publisher.as_ref().expect("created above");
        let sample = p.loan_slice_uninit(blob.len()).context("weights loan")?;
        let mut sample = sample.write_from_slice(blob);
        *sample.user_header_mut() = h;
        sample.send().context("weights send")?;
        bell.ring();
        if held.swap(h.weights_version, Ordering::Relaxed) == 0 {
            eprintln!("bridge-proc: first weights v{}", h.weights_version);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A settings reply over the bound is refused by its size, before it
    /// is read as text or parsed; bytes that are not UTF-8 or not the
    /// settings are refused naming why; a sound one reads back.
    #[test]
    fn a_settings_reply_is_bounded_before_it_is_parsed() {
        let huge = vec![b'a'; wire::MAX_SETTINGS + 1];
        let e = settings_from(&huge).unwrap_err().to_string();
        assert!(e.contains("over the 1048576"), "{e}");
        let e = settings_from(&[0xff, 0xfe]).unwrap_err().to_string();
        assert!(e.contains("not UTF-8"), "{e}");
        let e = settings_from(b"graph = 3").unwrap_err().to_string();
        assert!(e.contains("the settings the learner sent"), "{e}");
        let sound = RunSettings {
            graph: "g".into(),
            train: "t".into(),
            scenario: "s".into(),
        };
        let bytes = toml::to_string(&sound).unwrap();
        assert_eq!(settings_from(bytes.as_bytes()).unwrap(), sound);
        // And zenoh itself takes nothing larger than a weights publication.
        let c = crate::session::join_config("tcp/127.0.0.1:7447", None).unwrap();
        let max = c.get_json("transport/link/rx/max_message_size").unwrap();
        assert_eq!(max, (wire::MAX_LEARNER_MESSAGE + 4096).to_string());
    }

    #[test]
    fn the_window_follows_what_arrives_and_never_closes_for_good() {
        let t0 = Instant::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        let mut w = Window::new(t0);
        // Before any acknowledgement: the least window.
        assert!(w.room(0, 1000, t0));
        assert!(!w.room(1000, 100, t0));
        // 3,000 a second acknowledged: a window of 6,000.
        let mut sent = 0;
        for k in 0..=10 {
            sent = 300 * k;
            w.on_ack(sent, sent, ms(100 * k));
        }
        assert_eq!(w.limit(), 6000);
        assert!(w.room(sent + 5000, 1000, ms(1000)));
        assert!(!w.room(sent + 5001, 1000, ms(1000)));
        // Heard within SILENCE, then not.
        assert!(w.reachable(ms(1000) + SILENCE - Duration::from_millis(1)));
        assert!(!w.reachable(ms(1000) + SILENCE));
        // Nothing acknowledged for STALL: the window is written off and
        // opens again.
        let late = ms(1000) + STALL;
        assert!(w.room(sent + 6001, 1000, late));
        // An acknowledgement past what was sent (a numbering from before
        // this bridge restarted) counts as all of it, and an older one
        // changes nothing.
        let mut w = Window::new(t0);
        w.on_ack(1 << 40, 500, ms(10));
        assert!(w.room(500, 1024, ms(10)));
        w.on_ack(100, 600, ms(20));
        assert!(w.room(600, 924, ms(20)));
        assert!(!w.room(600, 925, ms(20)));
    }
}
